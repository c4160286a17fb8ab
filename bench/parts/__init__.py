"""Independent part labels for real meshes (issue 17): hand-set planes and cylinders per mesh.

The rules are data (``rules.json`` next to this file), one entry per ``<category>/<stem>`` of
``../shared/meshes``, set by hand from each mesh's bounding box and radius profile
(``python -m bench.parts --profile`` prints it) and reviewed in the views
(``python -m bench.parts --views DIR`` writes one PNG per mesh, vertices coloured by part).
Neither the pipeline nor a fixed height fraction is involved: a plane is where the mesh's
radius changes (a bottle's neck, a goblet's stem), a cylinder is the body of a mug, beyond
which (on the handle's side) lies the handle.

A vertex takes the part of the first rule whose conditions all hold, else the entry's
``default``. Conditions: ``z_min``/``z_max`` (height planes, metres in the file's frame),
``r_min``/``r_max`` (distance from the vertical line through ``axis``), ``toward`` ([dx, dy]: the
half-space on that side of the axis).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

RULES = Path(__file__).with_name("rules.json")


@dataclass(frozen=True)
class PartLabels:
    """Per-vertex part index and the part names (default part first, then in rule order)."""

    key: str
    vertex_part: np.ndarray
    part_names: tuple[str, ...]
    note: str


def rules() -> dict[str, dict]:
    return json.loads(RULES.read_text())["meshes"]


def label_points(entry: dict, points: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
    """Part index of each point (n, 3) under one rules.json entry, and the part names."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    names = [entry["default"]] + [r["part"] for r in entry["rules"]
                                  if r["part"] != entry["default"]]
    names = list(dict.fromkeys(names))
    out = np.zeros(len(p), dtype=np.int64)
    done = np.zeros(len(p), dtype=bool)
    d = p[:, :2] - np.asarray(entry["axis"], dtype=np.float64)
    r = np.linalg.norm(d, axis=1)
    for rule in entry["rules"]:
        ok = ~done
        if "z_min" in rule:
            ok &= p[:, 2] >= rule["z_min"]
        if "z_max" in rule:
            ok &= p[:, 2] <= rule["z_max"]
        if "r_min" in rule:
            ok &= r >= rule["r_min"]
        if "r_max" in rule:
            ok &= r <= rule["r_max"]
        if "toward" in rule:
            ok &= d @ np.asarray(rule["toward"], dtype=np.float64) > 0
        out[ok] = names.index(rule["part"])
        done |= ok
    return out, tuple(names)


def labels_for(key: str, vertices: np.ndarray) -> PartLabels | None:
    """Labels of a mesh ``<category>/<stem>`` (its vertices in the file's frame), or None."""
    entry = rules().get(key)
    if entry is None:
        return None
    part, names = label_points(entry, vertices)
    return PartLabels(key, part, names, entry.get("note", ""))


def part_grasps(mesh, labels: PartLabels, *, tries: int = 300, seed: int = 0,
                min_epsilon: float = 0.01) -> list:
    """One demo grasp per part: the best of ``tries`` seeded random vertex triples on the part.

    Contacts at vertices with the mesh's vertex normals; kept when epsilon_L1 > ``min_epsilon``.
    The grasp's label is ``part:<name>`` (``part:handle`` lies on the handle).
    """
    from graspcore.grasp import Grasp
    from graspcore.quality import evaluate_grasp

    rng = np.random.default_rng(seed)
    out = []
    normals = np.asarray(mesh.vertex_normals)
    for k, name in enumerate(labels.part_names):
        idx = np.flatnonzero(labels.vertex_part == k)
        if len(idx) < 3:
            continue
        best, best_eps = None, min_epsilon
        for _ in range(tries):
            tri = rng.choice(idx, 3, replace=False)
            q = evaluate_grasp(mesh, mesh.vertices[tri], normals[tri], linf=False).epsilon_l1
            if q > best_eps:
                best, best_eps = tri, q
        if best is not None:
            out.append(Grasp(np.array(mesh.vertices[best]), np.array(normals[best]),
                             f"part:{name}"))
    return out
