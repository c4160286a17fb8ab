"""Ground-truth benchmark of graspcore.correspondence against a rigid-alignment baseline.

Pairs whose true correspondence is known, each new object at a random yaw about z:

(a) ``remesh``  the same surface tessellated differently (another grid resolution, jittered
    parameter lines; real meshes: subdivided to a finer edge length);
(b) ``deform``  anisotropic scaling, tapering or bending applied to the surface, then re-meshed;
    the truth is the deformation of each demo point;
(c) ``family``  two members of a parametric family (same parameterisation, other shape
    parameters: a mug's handle higher and larger, a tapered glass, a longer bottle neck); the truth
    is the point with the same (part, u, v);
(d) ``nonisometric``  stretched 1.5x along z or x, a radial bulge, or one part 40 % longer or
    shorter (a mug's handle span, a bottle's neck); truth by construction.

``--ablation`` adds rows for the thesis (ordered pairs, no re-labelling, no refinement; top-32
labels) and each default component switched on in turn (:func:`ablation_variants`), scored on
the goal column, beside the baselines of the same run (``centroid+v``: centroid and sqrt(area),
nearest vertex; ``rigid+v``: best yaw, nearest vertex).

Error (Blended Intrinsic Maps protocol, Kim et al. 2011): the distance on the new mesh (Dijkstra
along its edges, at least the Euclidean distance) between the assigned point and the true image,
divided by sqrt(area of the new mesh); a true image is snapped to its closest surface point and
the nearest corner of that point's face (not the globally nearest vertex, which can lie across a
wall thinner than an edge). Each pair is scored against the truth ("truth"), at the one
global yaw of the truth about the new object's vertical axis that fits best ("yaw"), and at the
best yaw allowing a mirror image ("mirror"). The floor is the error of the new sample nearest to
each true image on the mesh (graph distance). The baseline ("rigid"): centre, scale-normalise,
search the yaw that best fits the two sample sets (symmetric chamfer), then nearest neighbour in
xyz (new samples; "rigid+v": all new vertices).

Run from the repository root:  /work/venv/bin/python -m bench.correspondence [--quick] [--ablation]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import scipy.sparse.csgraph as csgraph
from scipy.spatial import cKDTree

from graspcore.correspondence import CorrespondenceParams, correspond
from graspcore.features import (
    FeatureParams,
    compute_features,
    connected_graph,
    farthest_point_sampling,
    geodesic_matrix,
)
from graspcore.mesh import Mesh
from graspcore.mesh_io import load_mesh, mesh_from_arrays

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402

SHARED = ROOT.parent / "shared" / "meshes"
if not SHARED.exists():
    SHARED = Path("/work/shared/meshes")


# -- parametric objects with known (part, u, v) ------------------------------------------------
def _smooth_profile(ctrl: np.ndarray, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Dense (r, z) polyline through the control points, with its normalised arc length."""
    ctrl = np.asarray(ctrl, dtype=np.float64)
    seg = np.linalg.norm(np.diff(ctrl, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)]) / seg.sum()
    t = np.linspace(0, 1, n)
    r = np.interp(t, s, ctrl[:, 0])
    z = np.interp(t, s, ctrl[:, 1])
    # light smoothing keeps the ends fixed
    for _ in range(3):
        r[1:-1] = 0.25 * r[:-2] + 0.5 * r[1:-1] + 0.25 * r[2:]
        z[1:-1] = 0.25 * z[:-2] + 0.5 * z[1:-1] + 0.25 * z[2:]
    arc = np.concatenate([[0], np.cumsum(np.hypot(np.diff(r), np.diff(z)))])
    return np.stack([r, z], 1), arc / arc[-1]


@dataclass
class ParamObject:
    """A generated object: revolved body (part 0) and optional tube handle (part 1)."""

    kind: str
    params: dict

    def body_profile(self) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        h, r0, r1 = p["height"], p["r_bottom"], p["r_top"]
        if self.kind == "bottle":
            n0, nh = p["neck_r"], p["neck_h"]
            ctrl = [[0, 0], [r0, 0], [r0, h * 0.55], [r1, h * 0.62], [n0, h * (1 - nh)],
                    [n0, h], [0, h]]
        else:  # glass, mug body: a closed solid tumbler
            ctrl = [[0, 0], [r0, 0], [r1, h], [0, h]]
        return _smooth_profile(np.array(ctrl))

    def body_point(self, t: np.ndarray, th: np.ndarray) -> np.ndarray:
        prof, arc = self.body_profile()
        r = np.interp(t, arc, prof[:, 0])
        z = np.interp(t, arc, prof[:, 1])
        return np.stack([r * np.cos(th), r * np.sin(th), z], -1)

    def handle_centre(self, s: np.ndarray) -> np.ndarray:
        p = self.params
        prof, arc = self.body_profile()
        zl, zh = p["handle_lo"] * p["height"], p["handle_hi"] * p["height"]
        z_wall = prof[:, 1][(arc > 0.05) & (arc < 0.95)]
        r_wall = prof[:, 0][(arc > 0.05) & (arc < 0.95)]
        order = np.argsort(z_wall)
        z = zl + (zh - zl) * (1 - np.cos(np.pi * s)) / 2
        rw = np.interp(z, z_wall[order], r_wall[order])
        x = rw - 0.2 * p["handle_r"] + p["handle_w"] * np.sin(np.pi * s)
        return np.stack([x, np.zeros_like(x), z], -1)

    def handle_point(self, s: np.ndarray, phi: np.ndarray) -> np.ndarray:
        c = self.handle_centre(s)
        eps = 1e-4
        tan = (self.handle_centre(np.clip(s + eps, 0, 1))
               - self.handle_centre(np.clip(s - eps, 0, 1)))
        tan /= np.linalg.norm(tan, axis=-1, keepdims=True)
        y = np.array([0.0, 1.0, 0.0])
        nrm = np.cross(y, tan)
        rr = self.params["handle_r"]
        return c + rr * (np.cos(phi)[..., None] * nrm + np.sin(phi)[..., None] * y)

    def surface(self, part: np.ndarray, uv: np.ndarray) -> np.ndarray:
        out = np.empty((len(part), 3))
        b = part == 0
        out[b] = self.body_point(uv[b, 0], uv[b, 1])
        if (~b).any():
            out[~b] = self.handle_point(uv[~b, 0], uv[~b, 1])
        return out

    def mesh(self, target_vertices: int, seed: int) -> tuple[Mesh, np.ndarray, np.ndarray]:
        """Tessellate with about ``target_vertices`` vertices; jittered grid lines (seeded).

        Returns the mesh, per-vertex part (n,) and per-vertex (u, v) (n, 2).
        """
        rng = np.random.default_rng(seed)
        has_handle = "handle_r" in self.params
        nb = int(target_vertices * (0.8 if has_handle else 1.0))
        prof, arc = self.body_profile()
        length = np.sum(np.hypot(np.diff(prof[:, 0]), np.diff(prof[:, 1])))
        circ = 2 * np.pi * max(self.params["r_bottom"], self.params["r_top"])
        nt = max(int(np.sqrt(nb * length / circ)), 8)
        nth = max(nb // nt, 12)
        verts, faces, parts, uvs = [], [], [], []

        def grid(nu, nv, u_lo, u_hi, closed_v, phase):
            u = np.linspace(u_lo, u_hi, nu)
            if nu > 2:
                u[1:-1] += rng.uniform(-0.3, 0.3, nu - 2) * (u_hi - u_lo) / (nu - 1)
            v = (np.arange(nv) + phase) * (2 * np.pi / nv)
            uu, vv = np.meshgrid(u, v, indexing="ij")
            idx = np.arange(nu * nv).reshape(nu, nv)
            a, b = idx[:-1, :], idx[1:, :]
            c, d = np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)
            if not closed_v:
                a, b, c, d = a[:, :-1], b[:, :-1], c[:, :-1], d[:, :-1]
            f = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                                np.stack([a, d, c], -1).reshape(-1, 3)])
            return np.stack([uu.ravel(), vv.ravel()], 1), f

        # body: rings between the poles, plus the two pole vertices
        uv, f = grid(nt, nth, 1.0 / nt, 1 - 1.0 / nt, True, rng.uniform())
        n_ring = nt * nth
        poles = np.array([[0.0, 0.0], [1.0, 0.0]])
        uv = np.concatenate([uv, poles])
        first = np.arange(nth)
        last = np.arange((nt - 1) * nth, nt * nth)
        cap0 = np.stack([np.full(nth, n_ring), np.roll(first, -1), first], 1)
        cap1 = np.stack([np.full(nth, n_ring + 1), last, np.roll(last, -1)], 1)
        f = np.concatenate([f, cap0, cap1])
        verts.append(self.body_point(uv[:, 0], uv[:, 1]))
        faces.append(f)
        parts.append(np.zeros(len(uv), dtype=np.int64))
        uvs.append(uv)
        if has_handle:
            nh = target_vertices - len(uv)
            hl = np.pi * self.params["handle_w"] + abs(
                self.params["handle_hi"] - self.params["handle_lo"]) * self.params["height"]
            hc = 2 * np.pi * self.params["handle_r"]
            ns = max(int(np.sqrt(nh * hl / hc)), 6)
            nphi = max(nh // ns, 8)
            uvh, fh = grid(ns, nphi, 0.0, 1.0, True, rng.uniform())
            verts.append(self.handle_point(uvh[:, 0], uvh[:, 1]))
            faces.append(fh + len(uv))
            parts.append(np.ones(len(uvh), dtype=np.int64))
            uvs.append(uvh)
        v = np.concatenate(verts)
        fa = np.concatenate(faces)
        tm_mesh = mesh_from_arrays(v, fa)
        # mesh_from_arrays may merge or drop vertices: map back by position
        tree = cKDTree(v)
        _, src = tree.query(tm_mesh.vertices)
        part = np.concatenate(parts)[src]
        uv_all = np.concatenate(uvs)[src]
        return tm_mesh, part, uv_all


BASE = {
    "glass": dict(height=0.14, r_bottom=0.030, r_top=0.040),
    "mug": dict(height=0.10, r_bottom=0.040, r_top=0.042, handle_lo=0.25, handle_hi=0.78,
                handle_w=0.035, handle_r=0.007),
    "bottle": dict(height=0.22, r_bottom=0.035, r_top=0.035, neck_r=0.013, neck_h=0.25),
}
FAMILY = {
    "mug": dict(handle_lo=0.40, handle_hi=0.92, handle_w=0.045, handle_r=0.008, r_top=0.036),
    "glass": dict(r_bottom=0.022, r_top=0.046, height=0.12),
    "bottle": dict(neck_h=0.38, neck_r=0.011, r_bottom=0.040, r_top=0.037),
}


# -- deformations ------------------------------------------------------------------------------
def deform(kind: str, p: np.ndarray, height: float) -> np.ndarray:
    p = np.array(p, dtype=np.float64)
    if kind == "scale":
        return p * [1.3, 0.8, 1.15]
    if kind == "taper":
        k = 1.0 - 0.35 * (p[:, 2] / height)
        return np.stack([p[:, 0] * k, p[:, 1] * k, p[:, 2]], 1)
    if kind == "bend":
        angle = np.radians(40.0)
        radius = height / angle
        th = p[:, 2] / radius
        rx = radius - p[:, 0]
        return np.stack([radius - rx * np.cos(th), p[:, 1], rx * np.sin(th)], 1)
    raise ValueError(kind)


def yaw_matrix(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


@dataclass
class Pair:
    kind: str  # remesh | deform | family
    name: str
    demo: Mesh
    new: Mesh
    truth_of: object  # callable: demo vertex indices -> (q, 3) true images on the new mesh
    revolution: bool  # surface of revolution (no single true map)


def demo_sym(p: np.ndarray, alpha: float, mirror: bool, axis=(0.0, 0.0)) -> np.ndarray:
    """Rotate demo points by ``alpha`` about the vertical axis through ``axis`` (mirror y first)."""
    c = np.array([axis[0], axis[1], 0.0])
    q = np.asarray(p, dtype=np.float64) - c
    if mirror:
        q = q * [1.0, -1.0, 1.0]
    return q @ yaw_matrix(alpha).T + c


def generated_pairs(rng: np.random.Generator, demo_vertices: int, new_vertices: int) -> list[Pair]:
    pairs: list[Pair] = []
    for kind in ("glass", "mug", "bottle"):
        obj = ParamObject(kind, dict(BASE[kind]))
        demo, dpart, duv = obj.mesh(demo_vertices, seed=int(rng.integers(1 << 30)))
        rev = kind != "mug"
        h = obj.params["height"]
        # (a) re-meshed
        new, _, _ = obj.mesh(new_vertices, seed=int(rng.integers(1 << 30)))
        pairs.append(_yawed("remesh", kind, demo, new,
                            lambda i, a, m, d=demo: demo_sym(d.vertices[i], a, m), rev, rng))
        # (b) deformed then re-meshed
        for dk in ("scale", "taper", "bend"):
            base, _, _ = obj.mesh(new_vertices, seed=int(rng.integers(1 << 30)))
            new = mesh_from_arrays(deform(dk, base.vertices, h), base.faces)
            pairs.append(_yawed(
                "deform", f"{kind}-{dk}", demo, new,
                lambda i, a, m, d=demo, dk=dk, h=h: deform(dk, demo_sym(d.vertices[i], a, m), h),
                rev, rng))
        # (c) family member
        other = ParamObject(kind, {**BASE[kind], **FAMILY[kind]})
        new, _, _ = other.mesh(new_vertices, seed=int(rng.integers(1 << 30)))

        def fam(i, a, m, dp=dpart, du=duv, o=other):
            uv = np.array(du[i], dtype=np.float64)
            body = dp[i] == 0
            sign = -1.0 if m else 1.0
            uv[body, 1] = sign * uv[body, 1] + a  # the body's own symmetry
            uv[~body, 1] = sign * uv[~body, 1]  # the handle tube: mirror flips its section
            return o.surface(dp[i], uv)

        pairs.append(_yawed("family", kind, demo, new, fam, rev, rng))
    return pairs


def bulge(p: np.ndarray, height: float, axis=(0.0, 0.0), amount: float = 0.3) -> np.ndarray:
    """Radial bulge about the vertical axis: r * (1 + amount * exp(-((z/h - 0.5) / 0.15)^2))."""
    p = np.array(p, dtype=np.float64)
    c = np.array([axis[0], axis[1], 0.0])
    k = 1.0 + amount * np.exp(-(((p[:, 2] / height) - 0.5) / 0.15) ** 2)
    q = p - c
    q[:, :2] *= k[:, None]
    return q + c


def stretch(p: np.ndarray, factors) -> np.ndarray:
    return np.array(p, dtype=np.float64) * np.asarray(factors, dtype=np.float64)


PART_LENGTHS = {  # (d): one part 40 % longer and 40 % shorter
    "mug": [("handle+40", lambda b: _span(b, 1.4)), ("handle-40", lambda b: _span(b, 0.6))],
    "bottle": [("neck+40", lambda b: {"neck_h": b["neck_h"] * 1.4}),
               ("neck-40", lambda b: {"neck_h": b["neck_h"] * 0.6})],
    "glass": [],
}


def _span(b: dict, f: float) -> dict:
    mid, half = (b["handle_lo"] + b["handle_hi"]) / 2, (b["handle_hi"] - b["handle_lo"]) / 2
    return {"handle_lo": mid - f * half, "handle_hi": mid + f * half}


def nonisometric_pairs(rng: np.random.Generator, demo_vertices: int,
                       new_vertices: int) -> list[Pair]:
    """(d) non-isometric pairs: scale 1.5x along one axis, part lengths +-40 %, a bulge.

    Truth by construction: the deformation of each demo point (stretches, bulge), or the point
    with the same (part, u, v) on the object whose part is longer or shorter.
    """
    pairs: list[Pair] = []
    for kind in ("glass", "mug", "bottle"):
        obj = ParamObject(kind, dict(BASE[kind]))
        demo, dpart, duv = obj.mesh(demo_vertices, seed=int(rng.integers(1 << 30)))
        rev = kind != "mug"
        h = obj.params["height"]
        defs = [("z1.5", lambda q: stretch(q, [1.0, 1.0, 1.5])),
                ("x1.5", lambda q: stretch(q, [1.5, 1.0, 1.0])),
                ("bulge", lambda q, h=h: bulge(q, h))]
        for dk, f in defs:
            base, _, _ = obj.mesh(new_vertices, seed=int(rng.integers(1 << 30)))
            new = mesh_from_arrays(f(base.vertices), base.faces)
            # the demo's yaw is free on a surface of revolution (an x-stretched one is scored at
            # the demo yaw that fits best, like the others)
            pairs.append(_yawed("nonisometric", f"{kind}-{dk}", demo, new,
                                lambda i, a, m, d=demo, f=f: f(demo_sym(d.vertices[i], a, m)),
                                rev, rng))
        for name, change in PART_LENGTHS[kind]:
            other = ParamObject(kind, {**BASE[kind], **change(BASE[kind])})
            new, _, _ = other.mesh(new_vertices, seed=int(rng.integers(1 << 30)))

            def fam(i, a, m, dp=dpart, du=duv, o=other):
                uv = np.array(du[i], dtype=np.float64)
                body = dp[i] == 0
                sign = -1.0 if m else 1.0
                uv[body, 1] = sign * uv[body, 1] + a
                uv[~body, 1] = sign * uv[~body, 1]
                return o.surface(dp[i], uv)

            pairs.append(_yawed("nonisometric", f"{kind}-{name}", demo, new, fam, rev, rng))
    return pairs


TUBES = ("handle", "spout")
FAMILY_CATS = ("mug", "glass", "bottle", "coffee_pot", "chess_piece", "hat")
REVOLVED = ("glass", "bottle", "chess_piece", "hat", "cup", "bowl", "flask", "tiki_glass")


def _uv_truth(src, dst):
    """True images of src vertices on dst (graspcore.datasets.families), with the body's symmetry.

    ``u`` is the periodic parameter around each part; the demo yaw ``alpha`` turns u on the revolved
    parts (not on handles and spouts), a mirror flips u on every part.
    """
    tube = np.array([any(t in n for t in TUBES) for n in src.part_names])

    def truth(i, a, m):
        part = src.vertex_part[i]
        uv = np.array(src.vertex_uv[i], dtype=np.float64)
        if m:
            uv[:, 0] = -uv[:, 0]
        body = ~tube[part]
        uv[body, 0] = uv[body, 0] + a / (2 * np.pi)
        return dst.surface_point(part, uv)

    return truth


def family_pairs(rng: np.random.Generator) -> list[Pair]:
    """Pairs from graspcore.datasets.families: re-meshed, tapered + re-meshed, two members."""
    from graspcore.datasets.families import family_instances, generate

    pairs: list[Pair] = []
    for cat in FAMILY_CATS:
        rev = cat in REVOLVED
        src = generate(cat, resolution=1.5)
        dst = generate(cat, resolution=2.2)
        pairs.append(_yawed("remesh", f"fam:{cat}", src.mesh(), dst.mesh(), _uv_truth(src, dst),
                            rev, rng))
        h = float(np.ptp(dst.vertices[:, 2]))
        dk = "bend" if cat in ("bottle", "chess_piece") else "taper"
        ut = _uv_truth(src, dst)
        new = mesh_from_arrays(deform(dk, dst.vertices, h), dst.faces)
        pairs.append(_yawed("deform", f"fam:{cat}-{dk}", src.mesh(), new,
                            lambda i, a, m, ut=ut, dk=dk, h=h: deform(dk, ut(i, a, m), h),
                            rev, rng))
        if cat == "mug":  # the handle higher and larger, the body tapered
            other = generate(cat, resolution=2.2, params={
                "handle_top": 0.84, "handle_bottom": 0.4, "handle_reach": 0.042,
                "radius_bottom": 0.034, "radius_top": 0.046})
        else:
            other = family_instances(cat, 1, seed=int(rng.integers(1000)), resolution=2.2)[0]
        pairs.append(_yawed("family", f"fam:{cat}", src.mesh(), other.mesh(),
                            _uv_truth(src, other), rev, rng))
    return pairs


def real_pairs(rng: np.random.Generator, new_vertices: int) -> list[Pair]:
    names = ["mug/ycb_025_mug.ply", "glass/graspit_glass.ply", "bottle/ycb_006_mustard_bottle.ply",
             "flask/graspit_flask.ply"]
    rev_names = ("glass", "flask")
    pairs: list[Pair] = []
    for rel in names:
        path = SHARED / rel
        if not path.exists():
            continue
        raw = load_mesh(path.read_bytes(), "ply")
        tm = raw.trimesh
        tm.vertices -= [0, 0, raw.vertices[:, 2].min()]
        demo = mesh_from_arrays(tm.vertices, tm.faces)
        h = float(np.ptp(demo.vertices[:, 2]))
        w = demo.face_areas
        axis = ((w @ demo.trimesh.triangles_center) / w.sum())[:2]
        dense = demo.trimesh.subdivide_to_size(demo.edge_lengths.mean() * 0.75)
        if len(dense.vertices) > 2.5 * new_vertices:
            dense = demo.trimesh.subdivide()
        new = mesh_from_arrays(dense.vertices, dense.faces)
        rev = any(k in rel for k in rev_names)
        stem = Path(rel).stem
        pairs.append(_yawed("remesh", f"real:{stem}", demo, new,
                            lambda i, a, m, d=demo, ax=axis: demo_sym(d.vertices[i], a, m, ax),
                            rev, rng))
        newd = mesh_from_arrays(deform("taper", new.vertices, h), new.faces)
        pairs.append(_yawed(
            "deform", f"real:{stem}-taper", demo, newd,
            lambda i, a, m, d=demo, ax=axis, h=h: deform(
                "taper", demo_sym(d.vertices[i], a, m, ax), h),
            rev, rng))
    return pairs


def _yawed(kind, name, demo, new, truth, rev, rng) -> Pair:
    a = float(rng.uniform(0, 2 * np.pi))
    r = yaw_matrix(a)
    m4 = np.eye(4)
    m4[:3, :3] = r
    moved = new.transformed(m4)
    return Pair(kind, name, demo, moved,
                lambda i, alpha=0.0, mirror=False: truth(i, alpha, mirror) @ r.T, rev)


# -- scoring -----------------------------------------------------------------------------------
class Scorer:
    """Error on the new mesh between assigned vertices and true image points (/ sqrt(area))."""

    def __init__(self, mesh: Mesh) -> None:
        self.mesh = mesh
        self.graph = connected_graph(mesh)
        self.scale = mesh.scale
        area = mesh.face_areas
        centre = (area @ mesh.trimesh.triangles_center) / area.sum()
        self.axis = centre[:2]

    def snap(self, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest surface points of ``truth`` (q, 3) and, for each, the nearest vertex of the face
        holding it (the globally nearest vertex can lie on the other side of a wall thinner than
        an edge, e.g. a faceted flask's inner and outer walls)."""
        cl = self.mesh.closest_points(truth)
        fv = self.mesh.faces[cl.face]  # (q, 3)
        d = np.linalg.norm(self.mesh.vertices[fv] - cl.position[:, None, :], axis=2)
        return cl.position, fv[np.arange(len(fv)), np.argmin(d, axis=1)]

    def errors(self, assigned: np.ndarray, truth: np.ndarray) -> np.ndarray:
        """assigned : (q,) vertex indices; truth : (q, 3) points on (or near) the new surface."""
        cp, tv = self.snap(truth)
        uniq, inv = np.unique(tv, return_inverse=True)
        d = csgraph.dijkstra(self.graph, directed=False, indices=uniq)
        graph_d = d[inv, assigned]
        eu = np.linalg.norm(self.mesh.vertices[assigned] - cp, axis=1)
        return np.maximum(graph_d, eu) / self.scale

    def floor(self, samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
        """Per true image, the new sample nearest to it on the mesh (graph distance)."""
        _, tv = self.snap(truth)
        uniq, inv = np.unique(tv, return_inverse=True)
        d = csgraph.dijkstra(self.graph, directed=False, indices=uniq)[:, samples]
        return np.asarray(samples)[np.argmin(d[inv], axis=1)]

    def best_yaw(self, assigned: np.ndarray, truth_of, idx: np.ndarray, mirror: bool):
        """Errors at the demo yaw (and optional mirror) whose true images fit best.

        The demo is rotated about its own vertical axis before the true map is applied (the
        symmetry of a surface of revolution); the yaw is chosen by mean Euclidean error.
        """
        p = self.mesh.vertices[assigned]
        best, best_err = None, np.inf
        for m in ((False, True) if mirror else (False,)):
            for a in np.radians(np.arange(0, 360, 3.0)):
                t = truth_of(idx, a, m)
                e = np.linalg.norm(t - p, axis=1).mean()
                if e < best_err:
                    best_err, best = e, t
        return self.errors(assigned, best)


def rigid_baseline(demo: Mesh, df, new: Mesh, nf) -> tuple[np.ndarray, np.ndarray]:
    """Centre, scale-normalise, best yaw by chamfer, nearest neighbour: (samples, vertices)."""
    def normalise(m: Mesh, pts: np.ndarray) -> np.ndarray:
        w = m.face_areas
        c = (w @ m.trimesh.triangles_center) / w.sum()
        return (pts - c) / m.scale

    dp = normalise(demo, np.asarray(df.points))
    npnt = normalise(new, np.asarray(nf.points))
    nv = normalise(new, np.asarray(new.vertices))
    tree = cKDTree(npnt)
    best, best_a = np.inf, 0.0
    for a in np.radians(np.arange(0, 360, 2.0)):
        q = dp @ yaw_matrix(a).T
        d1 = tree.query(q)[0].mean()
        d2 = cKDTree(q).query(npnt)[0].mean()
        if d1 + d2 < best:
            best, best_a = d1 + d2, a
    q = dp @ yaw_matrix(best_a).T
    to_sample = np.asarray(nf.sample_vertices)[tree.query(q)[1]]
    to_vertex = cKDTree(nv).query(q)[1]
    return to_sample, to_vertex


def summarise(err: np.ndarray) -> dict:
    return {"mean": float(err.mean()), "le05": float(np.mean(err <= 0.05)),
            "le10": float(np.mean(err <= 0.10))}


def machine() -> dict:
    return machine_info()


def geodesic_accuracy() -> list[dict]:
    """Error of the geodesic methods against great circles on a unit sphere (10k vertices)."""
    import trimesh

    tm = trimesh.creation.icosphere(subdivisions=5)
    m = mesh_from_arrays(tm.vertices, tm.faces)
    rows = []
    idx = farthest_point_sampling(m.vertices, 170, seed=0)
    v = m.vertices[idx] / np.linalg.norm(m.vertices[idx], axis=1, keepdims=True)
    exact = np.arccos(np.clip(v @ v.T, -1, 1))
    off = ~np.eye(len(idx), dtype=bool)
    g = connected_graph(m)
    for nodes in (0, 3000, 1500, 800):
        t = time.perf_counter()
        d = geodesic_matrix(m, idx, nodes=nodes, graph=g)
        dt = time.perf_counter() - t
        ratio = d[off] / exact[off]
        norm_err = np.abs(d / d[off].mean() - exact / exact[off].mean())[off]
        rows.append({"method": "mesh edges" if nodes == 0 else f"simplified {nodes}",
                     "seconds_170_sources": dt, "ratio_mean": float(ratio.mean()),
                     "ratio_max": float(ratio.max()), "norm_err_mean": float(norm_err.mean()),
                     "norm_err_max": float(norm_err.max())})
    return rows


def centroid_baseline(demo: Mesh, df, new: Mesh) -> np.ndarray:
    """Both meshes placed by area centroid and sqrt(area), nearest new vertex (no yaw search)."""
    def normalise(m: Mesh, pts: np.ndarray) -> np.ndarray:
        w = m.face_areas
        c = (w @ m.trimesh.triangles_center) / w.sum()
        return (pts - c) / np.sqrt(m.area)

    q = normalise(demo, np.asarray(df.points))
    return cKDTree(normalise(new, np.asarray(new.vertices))).query(q)[1]


def ablation_variants(base: CorrespondenceParams) -> dict[str, CorrespondenceParams]:
    """The ablation rows: the thesis, then each default component switched on in turn.

    ``thesis`` here keeps ``top_k`` (all 170 labels take ~20 s a pair); the pipeline's
    ``method="thesis"`` prunes nothing.
    """
    thesis = replace(base, relabel_iterations=0, ordered_pairs=True, refine=False,
                     relabel_guard=False, landmark_scale=1.0, spectral=False)
    unordered = replace(thesis, ordered_pairs=False)
    relabel = replace(unordered, relabel_iterations=base.relabel_iterations or 5,
                      second_pass=False)
    second = replace(relabel, second_pass=True)
    refined = replace(second, refine=True)
    # the rows below +refine (the default) add one option each to it
    return {"thesis": thesis, "+unordered": unordered, "+relabel": relabel,
            "+second pass": second, "+refine": refined,
            "+refine guard": replace(refined, relabel_guard=True),
            "+refine scale": replace(refined, landmark_scale=1.25),
            "+spectral": replace(refined, spectral=True)}


FULL_ROWS = ("ab:+refine", "ab:+spectral")
"""Ablation rows also scored at the truth, best yaw and best mirror (the main table)."""


def run_pair(pair: Pair, ns: int, nl: int, seed: int, cparams: CorrespondenceParams,
             fparams: FeatureParams, variants: dict[str, CorrespondenceParams] | None = None
             ) -> dict:
    t = time.perf_counter()
    df = compute_features(pair.demo, ns, seed=seed, params=fparams)
    t_demo = time.perf_counter() - t
    t, cpu = time.perf_counter(), time.process_time()
    nf = compute_features(pair.new, nl, seed=seed + 1, params=fparams)
    c = correspond(df, nf, params=cparams)
    t_total, cpu_total = time.perf_counter() - t, time.process_time() - cpu
    t_new = sum(nf.seconds.values())
    t_bp = c.seconds["total"]
    t = time.perf_counter()
    cr = correspond(df, nf, params=cparams, new_mesh=pair.new, demo_mesh=pair.demo)
    t_refine = cr.seconds.get("refine", 0.0)
    t_default = cr.seconds["total"]
    del t
    idx = np.asarray(df.sample_vertices)
    truth = pair.truth_of(idx)
    sc = Scorer(pair.new)
    floor_v = sc.floor(np.asarray(nf.sample_vertices), truth)
    rig_s, rig_v = rigid_baseline(pair.demo, df, pair.new, nf)
    cen_v = centroid_baseline(pair.demo, df, pair.new)
    out = {"kind": pair.kind, "name": pair.name, "revolution": pair.revolution,
           "demo_vertices": pair.demo.n_vertices, "new_vertices": pair.new.n_vertices,
           "iterations": c.iterations, "converged": c.converged,
           "seconds_new_features": t_new, "seconds_correspond": t_bp,
           "seconds_demo_features": t_demo, "seconds_refine": t_refine,
           "seconds_default_correspond": t_default,
           "seconds": t_total, "cpu_seconds": cpu_total}
    assigned_by = {"mrf": c.new_vertices, "mrf+refine": cr.new_vertices, "rigid": rig_s,
                   "rigid+v": rig_v, "centroid+v": cen_v, "floor": floor_v}
    for name, vp in (variants or {}).items():
        if vp == cparams and vp.refine:
            cv = cr
        else:
            cv = correspond(df, nf, params=vp, new_mesh=pair.new, demo_mesh=pair.demo)
        out[f"seconds_ab:{name}"] = cv.seconds["total"]
        out[f"seconds_ab:{name}:spectral"] = cv.seconds.get("spectral", 0.0)
        assigned_by[f"ab:{name}"] = cv.new_vertices
    goal = "yaw" if pair.revolution else "truth"
    for label, assigned in assigned_by.items():
        a = np.asarray(assigned, dtype=np.int64)
        if label.startswith("ab:") and label not in FULL_ROWS:  # the goal score only
            out[label] = {goal: summarise(
                sc.best_yaw(a, pair.truth_of, idx, mirror=False) if pair.revolution
                else sc.errors(a, truth))}
            continue
        out[label] = {
            "truth": summarise(sc.errors(a, truth)),
            "yaw": summarise(sc.best_yaw(a, pair.truth_of, idx, mirror=False)),
            "mirror": summarise(sc.best_yaw(a, pair.truth_of, idx, mirror=True)),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only (60, 170), generated objects")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--top-k", type=int, default=CorrespondenceParams().top_k)
    ap.add_argument("--damping", type=float, default=CorrespondenceParams().damping)
    ap.add_argument("--relabel-guard", action="store_true",
                    help="CorrespondenceParams.relabel_guard (keep the re-labelling only when it "
                    "does not lower the first model's log-probability)")
    ap.add_argument("--landmark-scale", type=float,
                    default=CorrespondenceParams().landmark_scale,
                    help="CorrespondenceParams.landmark_scale (1: the plain re-labelling)")
    ap.add_argument("--ablation", action="store_true",
                    help="also run each ablation row (thesis, +unordered pairs, +relabel, "
                    "+second pass, +refine, +guard, +scale) on every pair")
    ap.add_argument("--kinds", default="remesh,deform,family,nonisometric",
                    help="pair kinds to run (a) remesh (b) deform (c) family (d) nonisometric")
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "correspondence.json"))
    ap.add_argument("--markdown", default=str(ROOT / "bench" / "results" / "correspondence.md"))
    ap.add_argument("--from-json", help="only rewrite the markdown from an earlier JSON output")
    args = ap.parse_args(argv)
    if args.from_json:
        write_markdown(json.loads(Path(args.from_json).read_text()), Path(args.markdown))
        return 0
    cparams = CorrespondenceParams(top_k=args.top_k, damping=args.damping,
                                   relabel_guard=args.relabel_guard,
                                   landmark_scale=args.landmark_scale)
    variants = ablation_variants(cparams) if args.ablation else None
    fparams = FeatureParams()
    info = {"machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "command": "python -m bench.correspondence " + " ".join(argv or sys.argv[1:]),
            "correspondence_params": cparams.__dict__, "feature_params": fparams.__dict__}
    print(f"machine: {info['machine']}")
    geo = geodesic_accuracy()
    print("\ngeodesic methods vs great circles (unit sphere, 10242 vertices, 170 sources)")
    for r in geo:
        print(f"  {r['method']:<16} {r['seconds_170_sources']:6.3f} s  ratio mean "
              f"{r['ratio_mean']:.3f} max {r['ratio_max']:.3f}  scale-normalised error mean "
              f"{r['norm_err_mean']:.4f} max {r['norm_err_max']:.3f}")
    rng = np.random.default_rng(args.seed)
    pairs = generated_pairs(rng, 5000, 10000)
    pairs += family_pairs(rng)
    if not args.quick:
        pairs += real_pairs(rng, 10000)
    # (d) last, from its own generator: (a)-(c) keep the pairs of earlier runs
    pairs += nonisometric_pairs(np.random.default_rng(args.seed + 4), 5000, 10000)
    kinds = set(args.kinds.split(","))
    pairs = [p for p in pairs if p.kind in kinds]
    sizes = [(60, 170)] if args.quick else [(60, 170), (100, 300)]
    results = []
    for ns, nl in sizes:
        for p in pairs:
            r = run_pair(p, ns, nl, args.seed, cparams, fparams, variants)
            r["samples"] = [ns, nl]
            results.append(r)
            print(f"({ns},{nl}) {p.kind:<6} {p.name:<28} it {r['iterations']:2d} "
                  f"{'c' if r['converged'] else '-'} {r['seconds']:.2f}s | mrf truth "
                  f"{r['mrf']['truth']['le10']:.2f} yaw {r['mrf']['yaw']['le10']:.2f} mirror "
                  f"{r['mrf']['mirror']['le10']:.2f} refine mean "
                  f"{r['mrf+refine']['yaw']['mean']:.3f} | rigid truth "
                  f"{r['rigid']['truth']['le10']:.2f} yaw {r['rigid']['yaw']['le10']:.2f} | "
                  f"floor {r['floor']['truth']['mean']:.3f}", flush=True)
    table = tabulate(results)
    print("\n" + table)
    print("\n" + ablation_table(results))
    print("\n" + spectral_seconds_table(results))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {**info, "geodesic": geo, "results": results}
    out.write_text(json.dumps(payload, indent=1, default=float))
    write_markdown(payload, Path(args.markdown))
    print(f"\nwrote {out} and {args.markdown}")
    return 0


def write_markdown(payload: dict, path: Path) -> None:
    """The latest figures as a markdown section (tables, machine, date, command)."""
    res = payload["results"]
    mach = payload["machine"]
    lines = [
        "## Correspondence (graspcore.features + graspcore.correspondence)", "",
        f"Date: {payload['date']}. Command: `{payload['command']}` (from the repository root).",
        f"Machine: {mach['platform']}, {mach['cpu']}, {mach['cores']} cores, load average "
        f"{', '.join(f'{x:.1f}' for x in mach['loadavg'])} at the start (shared with other jobs: "
        "wall seconds are inflated; `cpu s` is the process CPU time).", "",
        f"Correspondence parameters: {payload['correspondence_params']}.",
        f"Feature parameters: {payload['feature_params']}.", "",
        "Errors: distance on the new mesh / sqrt(new area). `truth`: against the true map; `yaw`: "
        "at the best demo yaw about its axis (any yaw of a surface of revolution is as good); "
        "`mirror`: best yaw allowing a mirror image. `mrf+refine`: with the full-resolution "
        "refinement. `rigid`: the baseline (best-yaw rigid alignment, nearest new sample); "
        "`rigid+v`: same, nearest new vertex. `floor`: nearest new sample to each true image. "
        "`goal`: `yaw` on surfaces of revolution, `truth` on the others (the issue's accuracy "
        "goals). `s`: new-mesh features + correspondence, wall clock (demo features are cached "
        "in the service and not included).", "",
        tabulate(res), "",
        "### Ablation (goal score: yaw on surfaces of revolution, else truth)", "",
        ablation_table(res), "",
        spectral_seconds_table(res), "",
        "### Per pair (mrf, at the best yaw for surfaces of revolution, else against the truth)",
        "",
        "| samples | kind | pair | new V | revolution | mrf <=.10 | mrf+refine mean | rigid <=.10"
        " | floor mean | it | conv | s | cpu s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res:
        score = "yaw" if r["revolution"] else "truth"
        lines.append(
            f"| {tuple(r['samples'])} | {r['kind']} | {r['name']} | {r['new_vertices']} | "
            f"{'yes' if r['revolution'] else 'no'} | {r['mrf'][score]['le10']:.2f} | "
            f"{r['mrf+refine'][score]['mean']:.3f} | {r['rigid'][score]['le10']:.2f} | "
            f"{r['floor'][score]['mean']:.3f} | {r['iterations']} | "
            f"{'yes' if r['converged'] else 'no'} | {r['seconds']:.2f} | {r['cpu_seconds']:.2f} |")
    lines += ["", "### Geodesic methods against great circles (unit sphere, 10242 vertices, 170 "
              "sources)", "", "| method | seconds | ratio mean | ratio max | scale-normalised "
              "error mean | max |", "|---|---|---|---|---|---|"]
    for g in payload["geodesic"]:
        lines.append(f"| {g['method']} | {g['seconds_170_sources']:.3f} | {g['ratio_mean']:.3f} | "
                     f"{g['ratio_max']:.3f} | {g['norm_err_mean']:.4f} | {g['norm_err_max']:.3f} |")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def ablation_table(results: list[dict]) -> str:
    """Markdown: per samples and ablation row, the goal score (mean / share <= 0.05 / <= 0.10)
    on each pair kind, beside the baselines of the same run."""
    kinds = [k for k in ("remesh", "deform", "family", "nonisometric")
             if any(r["kind"] == k for r in results)]
    rows = [k for k in results[0] if k.startswith("ab:")] if results else []
    if not rows:
        return ""
    rows += ["centroid+v", "rigid+v", "floor"]
    n_sizes = len({tuple(r["samples"]) for r in results})
    head = "| samples | row | " + " | ".join(
        f"{k} ({sum(r['kind'] == k for r in results) // n_sizes}) mean / <=.05 / <=.10"
        for k in kinds) + " |"
    lines = [head, "|---|---|" + "---|" * len(kinds)]
    for smp in sorted({tuple(r["samples"]) for r in results}):
        for row in rows:
            cells = []
            for k in kinds:
                rs = [r for r in results if r["kind"] == k and tuple(r["samples"]) == smp]
                g = [r[row]["yaw" if r["revolution"] else "truth"] for r in rs]
                cells.append(f"{np.mean([x['mean'] for x in g]):.3f} / "
                             f"{np.mean([x['le05'] for x in g]):.2f} / "
                             f"{np.mean([x['le10'] for x in g]):.2f}")
            lines.append(f"| {smp} | {row.removeprefix('ab:')} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def spectral_seconds_table(results: list[dict]) -> str:
    """Markdown: per pair kind, seconds per pair of the correspondence with ``+refine`` (the
    affine refinement only) and with ``+spectral`` (the spectral refinement too), and of the
    spectral step alone (both eigenbases and ZoomOut), from the same run (demo features
    excluded; the demo's eigenbasis included)."""
    if not results or "seconds_ab:+spectral" not in results[0]:
        return ""
    lines = ["| samples | pairs | +refine correspond s | +spectral correspond s | spectral step s"
             " mean (max) |", "|---|---|---|---|---|"]
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault((tuple(r["samples"]), r["kind"]), []).append(r)
    for (smp, kind), rs in groups.items():
        sp = [r["seconds_ab:+spectral:spectral"] for r in rs]
        lines.append(f"| {smp} | {kind} ({len(rs)}) | "
                     f"{np.mean([r['seconds_ab:+refine'] for r in rs]):.2f} | "
                     f"{np.mean([r['seconds_ab:+spectral'] for r in rs]):.2f} | "
                     f"{np.mean(sp):.2f} ({np.max(sp):.2f}) |")
    return "\n".join(lines)


def tabulate(results: list[dict]) -> str:
    """Markdown table: per (samples, kind) the means over pairs."""
    lines = ["| samples | pairs | method | truth mean | truth <=.05 | truth <=.10 | yaw mean | "
             "yaw <=.05 | yaw <=.10 | mirror <=.10 | goal mean | goal <=.10 | it | conv | s | "
             "cpu s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault((tuple(r["samples"]), r["kind"]), []).append(r)
    for (smp, kind), rs in groups.items():
        for method in ("mrf", "mrf+refine", *FULL_ROWS, "rigid", "rigid+v", "centroid+v",
                       "floor"):
            if method not in rs[0]:
                continue
            def m(score, key, rs=rs, method=method):
                return float(np.mean([r[method][score][key] for r in rs]))
            def goal(key, rs=rs, method=method):
                return float(np.mean([r[method]["yaw" if r["revolution"] else "truth"][key]
                                      for r in rs]))
            it = np.mean([r["iterations"] for r in rs]) if method.startswith("mrf") else np.nan
            conv = np.mean([r["converged"] for r in rs]) if method.startswith("mrf") else np.nan
            sec = np.mean([r["seconds"] for r in rs]) if method == "mrf" else np.nan
            cpu = np.mean([r["cpu_seconds"] for r in rs]) if method == "mrf" else np.nan
            lines.append(
                f"| {smp} | {kind} ({len(rs)}) | {method} | {m('truth', 'mean'):.3f} | "
                f"{m('truth', 'le05'):.2f} | {m('truth', 'le10'):.2f} | {m('yaw', 'mean'):.3f} | "
                f"{m('yaw', 'le05'):.2f} | {m('yaw', 'le10'):.2f} | {m('mirror', 'le10'):.2f} | "
                f"{goal('mean'):.3f} | {goal('le10'):.2f} | {it:.1f} | {conv:.2f} | {sec:.2f} | "
                f"{cpu:.2f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
