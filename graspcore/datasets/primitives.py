"""Shape families from trimesh primitives (retrieval test and benchmark data).

Each family varies its shape parameters (proportions, tessellation density) around a type; every
instance is also uniformly scaled and translated, so only the shape tells the families apart.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

from graspcore.mesh import Mesh
from graspcore.mesh_io import mesh_from_arrays


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _box(rng: np.random.Generator) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=[1.0, _u(rng, 0.55, 0.7), _u(rng, 0.25, 0.35)])
    return b.subdivide() if rng.random() < 0.5 else b


def _cylinder(rng: np.random.Generator) -> trimesh.Trimesh:
    r = 0.5
    return trimesh.creation.cylinder(radius=r, height=2 * r * _u(rng, 1.6, 2.2),
                                     sections=int(rng.integers(24, 64)))


def _disc(rng: np.random.Generator) -> trimesh.Trimesh:
    r = 0.5
    return trimesh.creation.cylinder(radius=r, height=2 * r * _u(rng, 0.12, 0.2),
                                     sections=int(rng.integers(24, 64)))


def _cone(rng: np.random.Generator) -> trimesh.Trimesh:
    r = 0.5
    return trimesh.creation.cone(radius=r, height=r * _u(rng, 2.2, 3.0),
                                 sections=int(rng.integers(24, 64)))


def _capsule(rng: np.random.Generator) -> trimesh.Trimesh:
    r = 0.5
    return trimesh.creation.capsule(height=r * _u(rng, 2.5, 3.5), radius=r,
                                    count=[int(rng.integers(16, 40))] * 2)


def _torus(rng: np.random.Generator) -> trimesh.Trimesh:
    return trimesh.creation.torus(major_radius=1.0, minor_radius=_u(rng, 0.2, 0.3),
                                  major_sections=int(rng.integers(32, 64)),
                                  minor_sections=int(rng.integers(12, 32)))


def _ellipsoid(rng: np.random.Generator) -> trimesh.Trimesh:
    s = trimesh.creation.icosphere(subdivisions=int(rng.integers(2, 4)))
    s.apply_scale([1.0, _u(rng, 0.75, 0.85), _u(rng, 0.45, 0.55)])
    return s


def _tube(rng: np.random.Generator) -> trimesh.Trimesh:
    r = 0.5
    return trimesh.creation.annulus(r_min=r * _u(rng, 0.7, 0.8), r_max=r,
                                    height=2 * r * _u(rng, 1.0, 1.4),
                                    sections=int(rng.integers(24, 64)))


FAMILIES: dict[str, Callable[[np.random.Generator], trimesh.Trimesh]] = {
    "box": _box,
    "cylinder": _cylinder,
    "disc": _disc,
    "cone": _cone,
    "capsule": _capsule,
    "torus": _torus,
    "ellipsoid": _ellipsoid,
    "tube": _tube,
}


def family_meshes(per_family: int, *, seed: int = 0,
                  rotate: bool = False) -> list[tuple[str, Mesh]]:
    """``per_family`` instances of every family in :data:`FAMILIES`, as ``(family, mesh)``.

    Parameters
    ----------
    per_family : int
    seed : int
        Seeds every random choice (parameters, scale, translation, rotation).
    rotate : bool
        Also give each instance a uniformly random rotation (default: upright, z up).
    """
    rng = np.random.default_rng(seed)
    out = []
    for name, make in FAMILIES.items():
        for _ in range(per_family):
            tm = make(rng)
            tm.apply_scale(_u(rng, 0.05, 0.3))
            if rotate:
                tm.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
            tm.apply_translation(rng.normal(0, 0.2, 3))
            out.append((name, mesh_from_arrays(tm.vertices, tm.faces)))
    return out
