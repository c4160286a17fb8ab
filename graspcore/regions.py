"""Demonstrated regions: where each demo contact may go on the new mesh (thesis ch. 7, goal 1).

The thesis asks that "the adapted grasp should be located around the region of new object that
corresponds to the region of demo object in which the demo grasp is placed". Here that region is
made explicit and kept by construction:

* **On the demo** (:func:`demo_regions`), each contact's region is a set of the demo's
  correspondence samples: where the demo has part labels (``vertex_parts``, e.g. the generated
  families' ``vertex_part``), the samples on the contact's part; otherwise a geodesic patch, the
  samples within ``radius * sqrt(area)`` of the contact's sample (geodesics from the demo's
  cached :class:`~graspcore.features.MeshFeatures`, so nothing beyond the features is needed;
  :data:`REGION_RADIUS` = 0.1 by default, about a tenth of the object's size: on a 22 cm bottle a
  patch of 2 cm radius). The contact's own sample is always in its region.
* **On the new mesh** (:func:`region_image`), every vertex belongs to the demo sample whose
  correspondence image is nearest along the surface (a multi-source Dijkstra on the new mesh's
  vertex graph, parts that intersect joined as for the geodesics); a contact's region image is
  the set of vertices owned by images of its region's samples.

:func:`graspcore.pipeline.adapt` restricts the snapping and the hill climbing of each contact to
its region image and accepts a grasp only when every contact is inside it. Since the image
comes from the correspondence, a contact the correspondence puts on the wrong part is still
"inside"; with ``AdaptParams.part_check`` (the default) the image is intersected with the
vertices matching the demo contact's part descriptor (:mod:`graspcore.parts`), which does not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from graspcore.errors import GraspSpecError, invalid_parameter
from graspcore.features import MeshFeatures, connected_graph
from graspcore.mesh import Mesh
from graspcore.typed import IntArray, readonly

REGION_RADIUS = 0.1
"""Default geodesic patch radius, fraction of the demo's sqrt(surface area)."""


@dataclass(frozen=True, eq=False)
class ContactRegions:
    """The demonstrated region of each contact of one demo grasp.

    Attributes
    ----------
    names : tuple of str
        Region name per contact: the part name, or ``"patch"`` for a geodesic patch.
    samples : tuple of (r_i,) int64
        Indices into the demo features' samples of each contact's region.
    sample_names : tuple of str
        Name of the region each demo sample belongs to (its part name, or ``"patch"`` when it is
        in some contact's patch, else ``"outside"``).
    """

    names: tuple[str, ...]
    samples: tuple[IntArray, ...]
    sample_names: tuple[str, ...]


def demo_regions(
    features: MeshFeatures,
    mesh: Mesh,
    positions: np.ndarray,
    *,
    radius: float = REGION_RADIUS,
    vertex_parts: np.ndarray | None = None,
    part_names: Sequence[str] = (),
) -> ContactRegions:
    """The region of each demo contact (see the module docstring).

    Parameters
    ----------
    features : MeshFeatures
        The demo's correspondence features.
    mesh : Mesh
        The demo mesh.
    positions : (c, 3) float
        The demo grasp's contacts.
    radius : float
        Patch radius, fraction of ``sqrt(area)`` (used without part labels), > 0.
    vertex_parts : (n,) int, optional
        Part index of each demo vertex; regions are then whole parts.
    part_names : sequence of str
        Names of the parts (``str(index)`` when missing).

    Returns
    -------
    ContactRegions
    """
    if not (np.isfinite(radius) and radius > 0):
        raise invalid_parameter("region_radius", "a number > 0 (a fraction of sqrt(area))",
                                radius)
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    sv = np.asarray(features.sample_vertices, dtype=np.int64)
    near = mesh.nearest_vertices(p)
    # each contact's sample: the one at its nearest vertex (the sampling includes it), else the
    # nearest sample in space
    own = np.empty(len(near), dtype=np.int64)
    tree = cKDTree(np.asarray(features.points))
    for i, v in enumerate(near):
        hit = np.flatnonzero(sv == v)
        own[i] = hit[0] if len(hit) else int(tree.query(mesh.vertices[v])[1])
    if vertex_parts is not None:
        parts = np.asarray(vertex_parts, dtype=np.int64).reshape(-1)
        if len(parts) != mesh.n_vertices:
            raise GraspSpecError(f"vertex_parts has {len(parts)} entries for "
                                 f"{mesh.n_vertices} vertices")

        def name(k: int) -> str:
            return str(part_names[k]) if k < len(part_names) else str(k)

        sample_part = parts[sv]
        contact_part = parts[near]
        samples = tuple(readonly(np.flatnonzero(sample_part == cp)) for cp in contact_part)
        return ContactRegions(tuple(name(int(cp)) for cp in contact_part), samples,
                              tuple(name(int(k)) for k in sample_part))
    g = np.asarray(features.geodesic) * features.geodesic_scale
    r = radius * (features.mesh_scale if features.mesh_scale > 0 else np.sqrt(mesh.area))
    samples = tuple(readonly(np.union1d(np.flatnonzero(g[k] <= r), [k])) for k in own)
    inside = np.zeros(len(sv), dtype=bool)
    for s in samples:
        inside[s] = True
    return ContactRegions(tuple("patch" for _ in own), samples,
                          tuple("patch" if x else "outside" for x in inside))


@dataclass(frozen=True, eq=False)
class RegionImage:
    """The regions' images on the new mesh.

    Attributes
    ----------
    allowed : (c, n) bool
        ``allowed[i, u]``: new vertex u is in contact i's region image.
    owner : (n,) int64
        Index of the demo sample whose image is nearest to each new vertex.
    """

    allowed: np.ndarray
    owner: IntArray

    def inside(self, vertices: np.ndarray) -> tuple[bool, ...]:
        """Whether contact i at new vertex ``vertices[i]`` is in its region image."""
        v = np.asarray(vertices, dtype=np.int64)
        return tuple(bool(self.allowed[i, u]) for i, u in enumerate(v))


def region_image(regions: ContactRegions, new_vertices: np.ndarray, new_mesh: Mesh
                 ) -> RegionImage:
    """Each contact's region image on ``new_mesh`` (see the module docstring).

    Parameters
    ----------
    regions : ContactRegions
    new_vertices : (s,) int
        The correspondence: new-mesh vertex assigned to each demo sample.
    new_mesh : Mesh
    """
    nv = np.asarray(new_vertices, dtype=np.int64).reshape(-1)
    sources, first = np.unique(nv, return_index=True)
    _, _, src = dijkstra(connected_graph(new_mesh), directed=False, indices=sources,
                         min_only=True, return_predecessors=True)
    src = np.asarray(src, dtype=np.int64)
    lost = src < 0
    if lost.any():  # a component no image reached: the nearest image in space
        src[lost] = sources[cKDTree(new_mesh.vertices[sources]).query(
            new_mesh.vertices[lost])[1]]
    # a vertex is in region R when any sample of R has the image that owns the vertex
    allowed = np.zeros((len(regions.samples), new_mesh.n_vertices), dtype=bool)
    for i, samples in enumerate(regions.samples):
        allowed[i] = np.isin(src, nv[samples])
    sample_of_source = np.full(new_mesh.n_vertices, -1, dtype=np.int64)
    sample_of_source[sources] = first
    return RegionImage(allowed=allowed, owner=readonly(sample_of_source[src]))
