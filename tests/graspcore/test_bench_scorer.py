"""The correspondence benchmark's scorer snaps true images to a vertex of their own face."""

import numpy as np
import trimesh

from bench.correspondence import Scorer
from graspcore.mesh_io import mesh_from_arrays


def test_snap_stays_on_the_sheet_of_a_thin_wall():
    # a coarse inner sphere just inside a dense outer one: a point on an inner face is nearer to
    # outer vertices than to the inner face's own corners
    inner = trimesh.creation.icosphere(subdivisions=1, radius=0.97)
    outer = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    both = trimesh.util.concatenate([inner, outer])
    m = mesh_from_arrays(np.asarray(both.vertices), np.asarray(both.faces))
    n_inner = int((np.linalg.norm(m.vertices, axis=1) < 0.985).sum())
    assert n_inner == len(inner.vertices)
    tri = np.asarray(inner.triangles)
    centres = tri.mean(axis=1)
    sc = Scorer(m)
    cp, tv = sc.snap(centres)
    assert np.allclose(np.linalg.norm(cp, axis=1), np.linalg.norm(centres, axis=1), atol=1e-6)
    r = np.linalg.norm(m.vertices[tv], axis=1)
    assert (r < 0.985).all()  # on the inner sphere
    r_global = np.linalg.norm(m.vertices[m.nearest_vertices(cp)], axis=1)
    assert (r_global > 0.985).any()  # where the globally nearest vertex is on the outer one
    # the error of the snapped vertex against its own true image is the in-face distance only
    e = sc.errors(tv, cp)
    assert np.allclose(e, np.linalg.norm(m.vertices[tv] - cp, axis=1) / m.scale, atol=1e-9)
