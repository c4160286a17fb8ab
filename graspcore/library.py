"""One call for users of the library without the service: adapt a new mesh against demos.

>>> from graspcore.library import adapt_meshes  # doctest: +SKIP
>>> result = adapt_meshes("new_mug.ply", "seed_data/library", k=5)             # a folder
>>> result = adapt_meshes(mesh, [("mug.ply", "mug.grasp.json", "mug")], k=1)   # or pairs
>>> result.success, result.demo_id, result.grasp.final_epsilon

:func:`adapt_meshes` loads what it is given (paths, bytes-free :class:`~graspcore.mesh.Mesh`
objects, grasp JSON or :class:`~graspcore.grasp.Grasp` lists), ranks the demos by shape
descriptor distance (:func:`rank`), builds the :class:`~graspcore.pipeline.Candidate` objects
and runs :func:`graspcore.pipeline.adapt`. :func:`prepare_demo` does the per-demo work once
(descriptor and correspondence features) for a caller that keeps demos between calls.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graspcore.descriptor import ShapeDescriptor, compute_descriptor
from graspcore.errors import GraspError
from graspcore.features import MeshFeatures, compute_features
from graspcore.grasp import Grasp, parse_grasps
from graspcore.mesh import Mesh
from graspcore.mesh_io import ACCEPTED_FORMATS, load_mesh
from graspcore.pipeline import AdaptationResult, AdaptParams, Candidate, adapt

MeshLike = Mesh | str | Path
GraspsLike = Sequence[Grasp] | dict[str, Any] | list[Any] | str | Path


@dataclass(frozen=True, eq=False)
class LibraryDemo:
    """A demo ready for ranking and adaptation: its mesh, grasps (with mesh normals),
    descriptor and correspondence features (``None``: computed when it is tried)."""

    name: str
    mesh: Mesh
    grasps: tuple[Grasp, ...]
    descriptor: ShapeDescriptor
    features: MeshFeatures | None = None


def read_mesh(mesh: MeshLike) -> Mesh:
    """A :class:`Mesh` as given, or loaded from a file (format from its suffix)."""
    if isinstance(mesh, Mesh):
        return mesh
    path = Path(mesh)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in ACCEPTED_FORMATS:
        raise GraspError(f"{path.name}: mesh format {fmt!r} is not one of "
                         f"{sorted(ACCEPTED_FORMATS)}", reason="unsupported_format")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise GraspError(f"cannot read {path}: {exc.strerror or exc}",
                         reason="unreadable") from None
    return load_mesh(data, fmt)


def read_grasps(grasps: GraspsLike, mesh: Mesh, *, where: str = "grasps") -> tuple[Grasp, ...]:
    """Grasps on ``mesh`` (checked on its surface, missing normals from it) from Grasp objects,
    decoded grasp JSON, or a grasp JSON file."""
    if isinstance(grasps, str | Path):
        path = Path(grasps)
        try:
            obj: Any = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise GraspError(f"cannot read grasp JSON {path}: {exc}", reason="unreadable") \
                from None
        where = path.name
    else:
        obj = grasps
    items = (list(obj) if isinstance(obj, Sequence) and obj and isinstance(obj[0], Grasp)
             else parse_grasps(obj, where=where))
    for g in items:
        g.check_on_surface(mesh)
    return tuple(g.with_mesh_normals(mesh) for g in items)


def demo_samples_of(mesh: Mesh, grasps: Sequence[Grasp], demo_samples: int) -> np.ndarray:
    """The vertices every demo's feature sampling must include: each contact's nearest."""
    positions = np.concatenate([np.asarray(g.positions) for g in grasps])
    return np.unique(mesh.nearest_vertices(positions))


def prepare_demo(mesh: MeshLike, grasps: GraspsLike, name: str = "", *,
                 demo_samples: int = AdaptParams().demo_samples, seed: int = 0,
                 features: bool = True) -> LibraryDemo:
    """Load a demo and compute its descriptor (and, with ``features``, its correspondence
    features with every contact's nearest vertex among the samples)."""
    m = read_mesh(mesh)
    gs = read_grasps(grasps, m, where=name or "grasps")
    if not gs:
        raise GraspError(f"demo {name!r} has no grasps", reason="no_grasps")
    feats = None
    if features:
        include = demo_samples_of(m, gs, demo_samples)
        n = min(max(demo_samples, len(include)), m.n_vertices)
        feats = compute_features(m, n, include_vertices=include, seed=seed)
    return LibraryDemo(name or str(mesh), m, gs, compute_descriptor(m), feats)


def library_entries(directory: str | Path) -> list[tuple[str, Path, Path]]:
    """(``category/name``, mesh path, grasp path) of a library folder: ``DIR/<category>/
    <name>.<mesh>`` with ``<name>.grasp.json`` beside it, sorted."""
    root = Path(directory)
    if not root.is_dir():
        raise GraspError(f"library {root} is not a directory", reason="unreadable")
    out = []
    for sub in sorted(p for p in root.iterdir() if p.is_dir()):
        for mesh in sorted(sub.iterdir()):
            grasp = mesh.with_name(mesh.stem + ".grasp.json")
            if mesh.suffix.lstrip(".").lower() in ACCEPTED_FORMATS and grasp.exists():
                out.append((f"{sub.name}/{mesh.stem}", mesh, grasp))
    if not out:
        raise GraspError(f"library {root} holds no <category>/<name>.<mesh> with a "
                         "<name>.grasp.json beside it", reason="no_demos")
    return out


def rank(new_mesh: Mesh, demos: Iterable[LibraryDemo]) -> list[Candidate]:
    """Candidates for :func:`graspcore.pipeline.adapt`, nearest descriptor first."""
    d_new = compute_descriptor(new_mesh)
    scored = sorted(((d_new.distance(d.descriptor), i, d) for i, d in enumerate(demos)),
                    key=lambda t: (t[0], t[1]))
    return [Candidate(d.name, d.mesh, d.grasps, distance=dist, features=d.features, name=d.name)
            for dist, _, d in scored]


def adapt_meshes(
    new_mesh: MeshLike,
    demos: str | Path | Iterable[LibraryDemo | tuple[MeshLike, GraspsLike, str]],
    *,
    progress: Callable[[str, float], None] | None = None,
    **params: Any,
) -> AdaptationResult:
    """Adapt the nearest demos' grasps to ``new_mesh`` in one call.

    Parameters
    ----------
    new_mesh : Mesh or path
    demos : library folder, or iterable of LibraryDemo or (mesh, grasps, name)
        A mesh is a :class:`Mesh` or a path; grasps are Grasp objects, decoded grasp JSON or a
        grasp JSON file.
    progress : callable(stage, fraction), optional
        Passed to :func:`graspcore.pipeline.adapt`.
    **params
        Fields of :class:`~graspcore.pipeline.AdaptParams` (``k``, ``epsilon``, ``friction``,
        ``upright``, ``label``, ``seed``, ...).
    """
    p = AdaptParams(**params)
    target = read_mesh(new_mesh)
    if isinstance(demos, str | Path):
        demos = [(m, g, name) for name, m, g in library_entries(demos)]
    prepared = [d if isinstance(d, LibraryDemo) else
                prepare_demo(d[0], d[1], d[2], demo_samples=p.demo_samples, seed=p.seed,
                             features=False)
                for d in demos]
    return adapt(target, rank(target, prepared), p, progress=progress)
