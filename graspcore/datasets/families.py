"""Parametric families of household objects with ground-truth correspondences.

Every object is a set of closed swept surfaces (:mod:`graspcore.datasets.sweep`) in metres, +z up,
standing on ``z = 0``: bodies are surfaces of revolution of a closed profile (open containers
get a wall with thickness: outer wall, rounded rim, inner wall, inner bottom), handles and
spouts are closed tubes along a cubic curve with flat end caps buried in the body. The parts
are concatenated, not boolean-united: each part is a closed, watertight surface and the tube
ends overlap the body inside its material (the wall of a mug, the solid body of a pot), so the
mesh is watertight but is not one manifold shell; the union's volume is over-counted by the
small overlaps.

Each vertex records its part and its parameters ``(u, v)`` in ``[0, 1]^2`` on that part
(``u`` around, ``v`` along the profile or the tube). The same ``(part, u, v)`` names the same
place on every member of a family, whatever its shape parameters or tessellation, so
:func:`true_image` is the ground-truth correspondence that correspondence benchmarks score
against.

``generate(category, params=..., resolution=..., seed=...)`` is deterministic; ``resolution``
scales the segment counts (the same parameters at another resolution are the same surface
re-meshed). :func:`demo_grasps` gives force-closure grasps on named parts, chosen among a
fixed list of candidate finger placements by their Ferrari-Canny quality.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from graspcore.constants import GRASP
from graspcore.datasets.sweep import (
    Arc,
    Bezier,
    Line,
    Part,
    Revolved,
    bezier,
    circle_arc,
    tessellate,
    tube_part,
)
from graspcore.errors import GraspError, GraspSpecError, invalid_parameter
from graspcore.grasp import Grasp
from graspcore.mesh import Mesh
from graspcore.quality import grasp_quality
from graspcore.typed import FloatArray, IntArray, readonly

PI = math.pi


# -- parameters -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ParamSpec:
    """A shape parameter: its default and the range it may take (and is sampled from)."""

    default: float
    low: float
    high: float
    doc: str = ""


_SPECS: dict[str, dict[str, ParamSpec]] = {
    "mug": {
        "height": ParamSpec(0.095, 0.08, 0.11, "overall height (m)"),
        "radius_bottom": ParamSpec(0.038, 0.033, 0.044, "outer radius at the foot (m)"),
        "radius_top": ParamSpec(0.040, 0.034, 0.047, "outer radius at the rim (m)"),
        "bulge": ParamSpec(0.0, -0.003, 0.005, "outward bulge of the wall's middle (m)"),
        "wall": ParamSpec(0.0035, 0.003, 0.0045, "wall thickness (m)"),
        "base": ParamSpec(0.006, 0.004, 0.009, "bottom thickness (m)"),
        "handle_top": ParamSpec(0.78, 0.68, 0.84, "upper handle attachment, fraction of height"),
        "handle_bottom": ParamSpec(0.3, 0.2, 0.4, "lower handle attachment, fraction of height"),
        "handle_reach": ParamSpec(0.032, 0.024, 0.045, "how far the handle stands out (m)"),
        "handle_thickness": ParamSpec(0.0045, 0.0035, 0.006, "in-plane half-thickness (m)"),
        "handle_width": ParamSpec(0.006, 0.004, 0.007, "half-width across the plane (m)"),
    },
    "glass": {
        "height": ParamSpec(0.12, 0.09, 0.15, "overall height (m)"),
        "radius_bottom": ParamSpec(0.03, 0.025, 0.035, "outer radius at the foot (m)"),
        "radius_top": ParamSpec(0.036, 0.03, 0.042, "outer radius at the rim (m)"),
        "bulge": ParamSpec(0.0, -0.003, 0.004, "outward bulge of the wall's middle (m)"),
        "wall": ParamSpec(0.0025, 0.002, 0.0035, "wall thickness (m)"),
        "base": ParamSpec(0.01, 0.006, 0.015, "bottom thickness (m)"),
    },
    "cup": {
        "height": ParamSpec(0.075, 0.06, 0.09, "overall height (m)"),
        "radius_bottom": ParamSpec(0.027, 0.022, 0.032, "outer radius at the foot (m)"),
        "radius_top": ParamSpec(0.04, 0.034, 0.046, "outer radius at the rim (m)"),
        "bulge": ParamSpec(0.0, -0.002, 0.003, "outward bulge of the wall's middle (m)"),
        "wall": ParamSpec(0.003, 0.002, 0.004, "wall thickness (m)"),
        "base": ParamSpec(0.004, 0.003, 0.006, "bottom thickness (m)"),
    },
    "bowl": {
        "height": ParamSpec(0.055, 0.04, 0.07, "overall height (m)"),
        "radius_top": ParamSpec(0.075, 0.06, 0.09, "outer radius at the rim (m)"),
        "radius_foot": ParamSpec(0.035, 0.028, 0.045, "outer radius of the flat foot (m)"),
        "flare": ParamSpec(0.55, 0.4, 0.7, "how early the wall flares out (0..1)"),
        "wall": ParamSpec(0.004, 0.003, 0.006, "wall thickness (m)"),
    },
    "bottle": {
        "height": ParamSpec(0.22, 0.18, 0.26, "overall height including the cap (m)"),
        "radius": ParamSpec(0.036, 0.03, 0.042, "body radius (m)"),
        "waist": ParamSpec(0.0, -0.003, 0.002, "outward bulge of the body's middle (m)"),
        "shoulder_height": ParamSpec(0.045, 0.03, 0.06, "height of the shoulder (m)"),
        "neck_radius": ParamSpec(0.013, 0.011, 0.015, "neck radius (m)"),
        "neck_length": ParamSpec(0.03, 0.02, 0.045, "neck length (m)"),
        "cap_height": ParamSpec(0.016, 0.012, 0.02, "cap height (m)"),
        "cap_overhang": ParamSpec(0.002, 0.001, 0.003, "cap radius minus neck radius (m)"),
    },
    "flask": {
        "height": ParamSpec(0.2, 0.16, 0.24, "overall height (m)"),
        "radius_bottom": ParamSpec(0.062, 0.05, 0.072, "outer radius at the foot (m)"),
        "neck_radius": ParamSpec(0.016, 0.013, 0.02, "outer neck radius (m)"),
        "neck_length": ParamSpec(0.05, 0.035, 0.07, "neck length (m)"),
        "shoulder": ParamSpec(0.008, 0.005, 0.012, "radius of the cone top over the neck (m)"),
        "wall": ParamSpec(0.003, 0.0025, 0.004, "wall thickness (m)"),
    },
    "coffee_pot": {
        "height": ParamSpec(0.16, 0.13, 0.19, "body height to the lid ledge (m)"),
        "radius_bottom": ParamSpec(0.06, 0.05, 0.07, "radius at the foot (m)"),
        "radius_max": ParamSpec(0.068, 0.058, 0.078, "largest body radius (m)"),
        "radius_shoulder": ParamSpec(0.05, 0.04, 0.058, "radius at the lid ledge (m)"),
        "lid_height": ParamSpec(0.025, 0.015, 0.035, "height of the lid dome (m)"),
        "knob_radius": ParamSpec(0.01, 0.008, 0.013, "radius of the lid knob (m)"),
        "spout_height": ParamSpec(0.35, 0.25, 0.45, "spout root, fraction of body height"),
        "spout_length": ParamSpec(0.075, 0.06, 0.09, "spout length beyond the body (m)"),
        "spout_angle": ParamSpec(50.0, 40.0, 60.0, "spout elevation (degrees)"),
        "handle_reach": ParamSpec(0.045, 0.035, 0.055, "how far the handle stands out (m)"),
        "handle_thickness": ParamSpec(0.006, 0.005, 0.008, "in-plane half-thickness (m)"),
    },
    "chess_piece": {
        "height": ParamSpec(0.05, 0.045, 0.06, "overall height (m)"),
        "base_radius": ParamSpec(0.012, 0.0105, 0.0145, "base radius (m)"),
        "base_height": ParamSpec(0.0065, 0.005, 0.008, "base height (m)"),
        "stem_radius": ParamSpec(0.0042, 0.0035, 0.005, "narrowest stem radius (m)"),
        "collar_radius": ParamSpec(0.0085, 0.0075, 0.01, "collar radius (m)"),
        "collar_thickness": ParamSpec(0.0025, 0.0018, 0.0032, "collar thickness (m)"),
        "head_radius": ParamSpec(0.0075, 0.0065, 0.009, "head radius (m)"),
        "head_elongation": ParamSpec(1.0, 0.9, 1.5, "head height over width: 1 pawn, 1.5 bishop"),
        "neck_fraction": ParamSpec(0.5, 0.4, 0.6, "head-neck radius over head radius"),
    },
    "hat": {
        "crown_radius": ParamSpec(0.075, 0.06, 0.09, "crown radius at the brim (m)"),
        "crown_taper": ParamSpec(0.9, 0.8, 1.0, "crown top radius over crown radius"),
        "crown_height": ParamSpec(0.1, 0.07, 0.13, "crown height (m)"),
        "brim_width": ParamSpec(0.045, 0.025, 0.065, "brim width (m)"),
        "thickness": ParamSpec(0.004, 0.003, 0.006, "felt thickness (m)"),
    },
    "tiki_glass": {
        "height": ParamSpec(0.14, 0.11, 0.17, "overall height (m)"),
        "radius_bottom": ParamSpec(0.03, 0.026, 0.034, "outer radius at the foot (m)"),
        "radius_waist": ParamSpec(0.027, 0.023, 0.03, "outer radius at the waist (m)"),
        "radius_top": ParamSpec(0.034, 0.03, 0.04, "outer radius at the rim (m)"),
        "bulge_low": ParamSpec(0.006, 0.002, 0.01, "outward bulge below the waist (m)"),
        "bulge_high": ParamSpec(0.006, 0.002, 0.01, "outward bulge above the waist (m)"),
        "waist_height": ParamSpec(0.45, 0.35, 0.55, "waist height, fraction of height"),
        "wall": ParamSpec(0.003, 0.0025, 0.004, "wall thickness (m)"),
        "base": ParamSpec(0.006, 0.004, 0.008, "bottom thickness (m)"),
    },
}

CATEGORIES: tuple[str, ...] = tuple(_SPECS)
"""The object families :func:`generate` knows."""


def param_specs(category: str) -> dict[str, ParamSpec]:
    """The shape parameters of ``category`` with their defaults and ranges."""
    return dict(_SPECS[_check_category(category)])


def _check_category(category: str) -> str:
    if category not in _SPECS:
        raise invalid_parameter("category", f"one of {', '.join(CATEGORIES)}", category)
    return category


def _resolve_params(
    category: str, params: Mapping[str, float] | None, rng: np.random.Generator | None
) -> dict[str, float]:
    specs = _SPECS[category]
    given = dict(params or {})
    unknown = sorted(set(given) - set(specs))
    if unknown:
        raise GraspSpecError(
            f"unknown {category} parameter(s) {', '.join(unknown)}; known: {', '.join(specs)}",
            reason="unknown_option",
        )
    out: dict[str, float] = {}
    for name, spec in specs.items():
        if name in given:
            value = float(given[name])
            if not (math.isfinite(value) and spec.low <= value <= spec.high):
                raise invalid_parameter(f"{category} parameter {name}",
                                        f"in [{spec.low}, {spec.high}]", given[name])
        elif rng is None:
            value = spec.default
        else:
            value = float(rng.uniform(spec.low, spec.high))
        out[name] = value
    return out


# -- profile helpers ------------------------------------------------------------------------------


def _unit(d: np.ndarray) -> np.ndarray:
    return d / np.linalg.norm(d)


def _outward(d: np.ndarray) -> np.ndarray:
    """Outward normal of a profile direction ``d`` travelled with the material on its left."""
    return np.array([d[1], -d[0]])


def _angle(n: np.ndarray) -> float:
    return math.atan2(float(n[1]), float(n[0]))


def _foot(wall: Bezier, fillet: float) -> tuple[Part, Bezier]:
    """Flat bottom with a fillet tangent to ``wall``, whose start (on z = 0) is moved along its
    tangent to meet the fillet. Returns the ``bottom`` part and the adjusted wall."""
    p = wall.points
    d = _unit(p[1] - p[0])
    if d[1] <= 0.05:
        raise GraspError("the wall must rise from the foot", reason="infeasible_shape")
    lam = fillet * (1.0 - d[0]) / d[1]
    p0 = p[0] + lam * d
    n = _outward(d)
    c = p0 - fillet * n
    c[1] = fillet  # exactly, so that the bottom is exactly z = 0
    if c[0] <= 0 or lam >= np.linalg.norm(p[1] - p[0]):
        raise GraspError("the foot fillet does not fit the wall", reason="infeasible_shape")
    bottom = Part(
        "bottom",
        (Revolved(Line((0.0, 0.0), (float(c[0]), 0.0))),
         Revolved(circle_arc((float(c[0]), float(c[1])), fillet, -PI / 2, _angle(n)))),
        (0.75, 0.25),
    )
    return bottom, bezier(p0, p[1], p[2], p[3])


def _line_bezier(p0: ArrayLike, p1: ArrayLike) -> Bezier:
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    return bezier(a, a + (b - a) / 3, a + 2 * (b - a) / 3, b)


def _offset(curve: Bezier, distance: float) -> Bezier:
    """Approximate inward offset of a profile Bezier (control points moved along the normal)."""
    p = curve.points
    t = np.array([0.0, 1 / 3, 2 / 3, 1.0])
    d = curve.derivative(t)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = np.stack([d[:, 1], -d[:, 0]], axis=1)
    return bezier(*(p - distance * n))


def _vessel(
    wall: Sequence[tuple[str, Sequence[tuple[Bezier, float]]]],
    *, thickness: float, base: float, fillet: float, inner_fillet: float,
) -> list[Part]:
    """An open thin-walled container: bottom, outer wall parts, rim, inside, inner bottom.

    ``wall`` lists the outer wall's parts from the foot (first control point on z = 0) to the
    top (the rim's outer end), each as tangent-continuous Beziers with their ``v`` weights.
    """
    first = wall[0][1][0][0]
    bottom, first_adj = _foot(first, fillet)
    pieces = [[b for b, _ in pcs] for _, pcs in wall]
    pieces[0][0] = first_adj
    d0 = _unit(first_adj.points[1] - first_adj.points[0])
    n0 = _outward(d0)
    parts = [bottom]
    for (name, pcs), curves in zip(wall, pieces, strict=True):
        parts.append(Part(name, tuple(Revolved(c) for c in curves), tuple(w for _, w in pcs)))
    top = pieces[-1][-1]
    # the caller puts the top at z = height - thickness / 2; lift or lower it so that the rim's
    # highest point is exactly at ``height`` whatever the wall's slope there (a fixed point)
    height = top.points[3, 1] + 0.5 * thickness
    for _ in range(30):
        nt = _outward(_unit(top.derivative(np.ones(1))[0]))
        z3 = height - 0.5 * thickness * (1.0 - nt[1])
        pts = top.points
        top = bezier(pts[0], pts[1], pts[2], (pts[3, 0], z3))
    pieces[-1][-1] = top
    parts[-1] = Part(parts[-1].name, (*parts[-1].pieces[:-1], Revolved(top)), parts[-1].weights)
    nt = _outward(_unit(top.derivative(np.ones(1))[0]))
    rim_c = top.points[3] - 0.5 * thickness * nt
    parts.append(Part("rim", (Revolved(circle_arc(tuple(rim_c), 0.5 * thickness, _angle(nt),
                                                  _angle(nt) + PI)),)))
    inner = [[_offset(c, thickness) for c in curves] for curves in pieces]
    q = inner[0][0].points
    start = first_adj.points[0] - thickness * n0
    mu = (base + inner_fillet * (1.0 - d0[0]) - start[1]) / d0[1]
    q0 = start + mu * d0
    inner[0][0] = bezier(q0, q[1], q[2], q[3])
    ci = q0 - inner_fillet * n0
    if ci[0] <= 0 or mu < -1e-12 or q0[1] >= q[1][1] - 1e-3:
        raise GraspError("the inner bottom does not fit: base or wall too thick for this shape",
                         reason="infeasible_shape")
    flat_inner = [c for curves in inner for c in curves]
    flat_w = [w for _, pcs in wall for _, w in pcs]
    rev = [Revolved(bezier(*c.points[::-1])) for c in reversed(flat_inner)]
    rev.append(Revolved(circle_arc(tuple(ci), inner_fillet, _angle(n0), -PI / 2)))
    weights = [*reversed(flat_w), 0.12 * sum(flat_w)]
    parts.append(Part("inside", tuple(rev), tuple(weights)))
    parts.append(Part("inner_bottom", (Revolved(Line((float(ci[0]), base), (0.0, base))),)))
    return parts


def _wall_bezier(r0: float, r1: float, z1: float, bulge: float) -> Bezier:
    a, b = np.array([r0, 0.0]), np.array([r1, z1])
    return bezier(a, a + (b - a) / 3 + [bulge, 0], a + 2 * (b - a) / 3 + [bulge, 0], b)


def _wall_at(curve: Bezier, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Point (r, z) and outward normal of a rising profile curve at height ``z``."""
    t = np.linspace(0.0, 1.0, 513)
    rz = curve(t)
    tz = float(np.interp(z, rz[:, 1], t))
    p = curve(np.array([tz]))[0]
    return p, _outward(_unit(curve.derivative(np.array([tz]))[0]))


def _planar_tube(
    name: str, points_rz: Sequence[np.ndarray], azimuth: float,
    radius_n: tuple[float, float], radius_b: tuple[float, float],
) -> Part:
    """A tube along a Bezier given in the (r, z) half-plane at ``azimuth`` (radians)."""
    c, s = math.cos(azimuth), math.sin(azimuth)
    ctrl = [(float(p[0]) * c, float(p[0]) * s, float(p[1])) for p in points_rz]
    return tube_part(name, bezier(*ctrl), (-s, c, 0.0), radius_n, radius_b)


def _handle(
    body: Bezier, z_top: float, z_bottom: float, depth: float, reach: float,
    thickness: float, width: float, azimuth: float = 0.0,
) -> Part:
    """A D-shaped handle whose flat end caps sit ``depth`` under the body surface."""
    p_top, n_top = _wall_at(body, z_top)
    p_bot, n_bot = _wall_at(body, z_bottom)
    a0, a3 = p_top - depth * n_top, p_bot - depth * n_bot
    length = reach / 0.75
    ctrl = [a0, a0 + length * n_top, a3 + length * n_bot, a3]
    return _planar_tube("handle", ctrl, azimuth, (thickness, thickness), (width, width))


# -- the families ---------------------------------------------------------------------------------


def _tumbler(p: dict[str, float], fillet: float) -> list[Part]:
    h, t = p["height"], p["wall"]
    body = _wall_bezier(p["radius_bottom"], p["radius_top"], h - 0.5 * t, p["bulge"])
    return _vessel([("body", [(body, 1.0)])], thickness=t, base=p["base"], fillet=fillet,
                   inner_fillet=0.004)


def _mug(p: dict[str, float]) -> list[list[Part]]:
    parts = _tumbler(p, 0.003)
    body = parts[1].pieces[0].profile  # type: ignore[attr-defined]
    h = p["height"]
    handle = _handle(body, p["handle_top"] * h, p["handle_bottom"] * h, 0.5 * p["wall"],
                     p["handle_reach"], p["handle_thickness"], p["handle_width"])
    return [parts, [handle]]


def _glass(p: dict[str, float]) -> list[list[Part]]:
    return [_tumbler(p, 0.002)]


def _tiki_glass(p: dict[str, float]) -> list[list[Part]]:
    """A tumbler with two bulges and a waist between them (the thesis's tiki glass)."""
    h, t, rw = p["height"], p["wall"], p["radius_waist"]
    zm, top = p["waist_height"] * h, h - 0.5 * p["wall"]
    low = bezier((p["radius_bottom"], 0.0), (p["radius_bottom"] + 1.5 * p["bulge_low"], 0.4 * zm),
                 (rw, 0.7 * zm), (rw, zm))
    high = bezier((rw, zm), (rw, zm + 0.3 * (top - zm)),
                  (p["radius_top"] + 1.5 * p["bulge_high"], zm + 0.7 * (top - zm)),
                  (p["radius_top"], top))
    return [_vessel([("body", [(low, 0.5), (high, 0.5)])], thickness=t, base=p["base"],
                    fillet=0.003, inner_fillet=0.004)]


def _cup(p: dict[str, float]) -> list[list[Part]]:
    return [_tumbler(p, 0.003)]


def _bowl(p: dict[str, float]) -> list[list[Part]]:
    h, t, rt, rf = p["height"], p["wall"], p["radius_top"], p["radius_foot"]
    body = bezier((rf, 0.0), (rf + p["flare"] * (rt - rf), 0.14 * h), (rt, 0.45 * h),
                  (rt, h - 0.5 * t))
    return [_vessel([("body", [(body, 1.0)])], thickness=t, base=t, fillet=0.004,
                    inner_fillet=0.01)]


def _flask(p: dict[str, float]) -> list[list[Part]]:
    h, t, rn, nl = p["height"], p["wall"], p["neck_radius"], p["neck_length"]
    sh = 0.02
    zs = h - nl - sh
    top_cone = np.array([rn + p["shoulder"], zs])
    cone = _line_bezier((p["radius_bottom"], 0.0), top_cone)
    d = _unit(top_cone - np.array([p["radius_bottom"], 0.0]))
    shoulder = bezier(top_cone, top_cone + 0.5 * sh * d / max(d[1], 0.3), (rn, zs + 0.5 * sh),
                      (rn, zs + sh))
    neck = _line_bezier((rn, zs + sh), (rn, h - 0.5 * t))
    return [_vessel([("body", [(cone, 0.8), (shoulder, 0.2)]), ("neck", [(neck, 1.0)])],
                    thickness=t, base=t, fillet=0.006, inner_fillet=0.008)]


def _bottle(p: dict[str, float]) -> list[list[Part]]:
    r, rn, hs, nl, ch = (p["radius"], p["neck_radius"], p["shoulder_height"], p["neck_length"],
                         p["cap_height"])
    hb = p["height"] - hs - nl - ch
    rc = rn + p["cap_overhang"]
    bottom, body = _foot(_wall_bezier(r, r, hb, p["waist"]), 0.004)
    shoulder = bezier((r, hb), (r, hb + 0.55 * hs), (rn, hb + 0.45 * hs), (rn, hb + hs))
    zn = hb + hs + nl
    fc = 0.0015
    return [[
        bottom,
        Part("body", (Revolved(body),)),
        Part("shoulder", (Revolved(shoulder),)),
        Part("neck", (Revolved(Line((rn, hb + hs), (rn, zn))),)),
        Part("cap", (
            Revolved(Line((rn, zn), (rc, zn))),
            Revolved(Line((rc, zn), (rc, zn + ch - fc))),
            Revolved(circle_arc((rc - fc, zn + ch - fc), fc, 0.0, PI / 2)),
            Revolved(Line((rc - fc, zn + ch), (0.0, zn + ch))),
        ), (0.1, 0.45, 0.15, 0.3)),
    ]]


def _ball_top(center_z: float, radius: float, elongation: float, neck: float) -> Arc:
    """Upper part of an ellipse from radius ``neck`` (below its equator) to the pole."""
    a0 = -math.acos(neck / radius)
    return Arc((0.0, center_z), radius, radius * elongation, a0, PI / 2)


def _chess_piece(p: dict[str, float]) -> list[list[Part]]:
    rb, hb, rs = p["base_radius"], p["base_height"], p["stem_radius"]
    rc, ct = p["collar_radius"], p["collar_thickness"]
    rh, e = p["head_radius"], p["head_elongation"]
    rneck = p["neck_fraction"] * rh
    rise = rh * e * math.sqrt(1.0 - p["neck_fraction"] ** 2)
    zh = p["height"] - rh * e
    zc = zh - rise - ct
    if zc - hb < 0.006:
        raise GraspError("chess_piece: the head and base leave no room for the stem",
                         reason="infeasible_shape")
    fb, hs = 0.0015, 0.45 * hb
    rs0, rn0 = 1.35 * rs, 1.05 * rs
    length = zc - hb
    return [[
        Part("base", (
            Revolved(Line((0.0, 0.0), (rb - fb, 0.0))),
            Revolved(circle_arc((rb - fb, fb), fb, -PI / 2, 0.0)),
            Revolved(Line((rb, fb), (rb, hs))),
            Revolved(bezier((rb, hs), (rb, hs + 0.6 * (hb - hs)),
                            (rs0 + 0.35 * (rb - rs0), hb), (rs0, hb))),
        ), (0.35, 0.15, 0.2, 0.3)),
        Part("stem", (
            Revolved(bezier((rs0, hb), (rs, hb + 0.35 * length), (rs, hb + 0.7 * length),
                            (rn0, zc))),
            Revolved(Line((rn0, zc), (rc - 0.5 * ct, zc))),
            Revolved(circle_arc((rc - 0.5 * ct, zc + 0.5 * ct), 0.5 * ct, -PI / 2, PI / 2)),
            Revolved(Line((rc - 0.5 * ct, zc + ct), (rneck, zc + ct))),
        ), (0.55, 0.1, 0.2, 0.15)),
        Part("head", (Revolved(_ball_top(zh, rh, e, rneck)),)),
    ]]


def _hat(p: dict[str, float]) -> list[list[Part]]:
    rc, h, t = p["crown_radius"], p["crown_height"], p["thickness"]
    rt, rr = rc * p["crown_taper"], rc + p["brim_width"]
    f, fb, fr = 0.01, 0.006, 0.5 * t
    fi = f - t
    return [[
        Part("crown", (
            Revolved(Line((0.0, h), (rt - f, h))),
            Revolved(circle_arc((rt - f, h - f), f, PI / 2, 0.0)),
            Revolved(Line((rt, h - f), (rc, t + fb))),
            Revolved(circle_arc((rc + fb, t + fb), fb, PI, 1.5 * PI)),
        ), (0.3, 0.1, 0.5, 0.1)),
        Part("brim", (
            Revolved(Line((rc + fb, t), (rr - 0.5 * t, t))),
            Revolved(circle_arc((rr - 0.5 * t, 0.5 * t), 0.5 * t, PI / 2, -PI / 2)),
            Revolved(Line((rr - 0.5 * t, 0.0), (rc - t + fr, 0.0))),
            Revolved(circle_arc((rc - t + fr, fr), fr, -PI / 2, -PI)),
        ), (0.4, 0.15, 0.4, 0.05)),
        Part("inside", (
            Revolved(Line((rc - t, fr), (rt - t, h - t - fi))),
            Revolved(circle_arc((rt - t - fi, h - t - fi), fi, 0.0, PI / 2)),
        ), (0.85, 0.15)),
        Part("inner_top", (Revolved(Line((rt - t - fi, h - t), (0.0, h - t))),)),
    ]]


def _coffee_pot(p: dict[str, float]) -> list[list[Part]]:
    hs, rb, rm, rsh = p["height"], p["radius_bottom"], p["radius_max"], p["radius_shoulder"]
    hl, rk = p["lid_height"], p["knob_radius"]
    rl, rn, kn = rsh - 0.004, 0.45 * rk, 0.004
    bottom, body = _foot(bezier((rb, 0.0), (rm, 0.3 * hs), (rm, 0.75 * hs), (rsh, hs)), 0.006)
    zk = hs + hl + kn + rk * math.sqrt(1.0 - 0.45**2)
    main = [
        bottom,
        Part("body", (Revolved(body),)),
        Part("lid", (
            Revolved(Line((rsh, hs), (rl, hs))),
            Revolved(bezier((rl, hs), (rl, hs + 0.55 * hl), (rn + 0.5 * (rl - rn), hs + hl),
                            (rn, hs + hl))),
        ), (0.15, 0.85)),
        Part("knob", (
            Revolved(Line((rn, hs + hl), (rn, hs + hl + kn))),
            Revolved(_ball_top(zk, rk, 1.0, rn)),
        ), (0.2, 0.8)),
    ]
    z0 = p["spout_height"] * hs
    r0 = _wall_at(body, z0)[0][0]
    a = math.radians(p["spout_angle"])
    ln = p["spout_length"]
    tip = np.array([r0 + ln * math.cos(a), z0 + ln * math.sin(a)])
    spout = _planar_tube(
        "spout",
        [np.array([0.5 * r0, z0]), np.array([r0 + 0.01, z0]),
         tip - 0.45 * ln * np.array([math.cos(a), math.sin(a)]), tip],
        PI, (0.013, 0.0055), (0.013, 0.0055),
    )
    handle = _handle(body, 0.82 * hs, 0.3 * hs, 0.006, p["handle_reach"],
                     p["handle_thickness"], 0.008)
    return [main, [spout], [handle]]


_BUILDERS: dict[str, Callable[[dict[str, float]], list[list[Part]]]] = {
    "mug": _mug, "glass": _glass, "tiki_glass": _tiki_glass, "cup": _cup, "bowl": _bowl,
    "bottle": _bottle, "flask": _flask, "coffee_pot": _coffee_pot, "chess_piece": _chess_piece,
    "hat": _hat,
}

_AROUND = {"mug": 40, "glass": 40, "tiki_glass": 40, "cup": 40, "bowl": 48, "bottle": 36,
           "flask": 40, "coffee_pot": 40, "chess_piece": 32, "hat": 48}
_TUBE_AROUND = 16


# -- generated objects ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GeneratedObject:
    """One generated family member with its parametric ground truth.

    Attributes
    ----------
    category, name : str
    params : dict
        The full shape parameters used.
    resolution : float
    vertices : (n, 3) float64
        Metres, +z up, standing on z = 0.
    faces : (m, 3) int64
        Wound outward.
    part_names : tuple of str
    vertex_part : (n,) int64
        Index into ``part_names`` of each vertex's part.
    vertex_uv : (n, 2) float64
        Each vertex's ``(u, v)`` in [0, 1]^2 on its part.
    face_part : (m,) int64
    watertight : bool
        Every part is a closed surface (the mesh as a whole is watertight, several shells).
    """

    category: str
    name: str
    params: dict[str, float]
    resolution: float
    vertices: FloatArray
    faces: IntArray
    part_names: tuple[str, ...]
    vertex_part: IntArray
    vertex_uv: FloatArray
    face_part: IntArray
    watertight: bool = True
    _parts: tuple[Part, ...] = field(default=(), repr=False)
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    def part_index(self, name: str) -> int:
        """Index of the part called ``name``."""
        try:
            return self.part_names.index(name)
        except ValueError:
            raise GraspSpecError(
                f"{self.category} has no part {name!r}; parts: {', '.join(self.part_names)}",
                reason="invalid_parameter",
            ) from None

    def part_vertices(self, name: str) -> IntArray:
        """Indices ``(k,)`` of the vertices on part ``name``."""
        return np.flatnonzero(self.vertex_part == self.part_index(name))

    def mesh(self) -> Mesh:
        """The object as a :class:`~graspcore.mesh.Mesh` with the same vertex order."""
        if "mesh" not in self._cache:
            from graspcore.mesh_io import mesh_from_arrays

            m = mesh_from_arrays(self.vertices, self.faces)
            if m.n_vertices != len(self.vertices):
                raise RuntimeError(f"{self.name}: mesh cleaning changed the vertex count")
            self._cache["mesh"] = m
        return self._cache["mesh"]

    def surface_point(self, part: np.ndarray | int, uv: np.ndarray) -> FloatArray:
        """Evaluate the parametric surface.

        Parameters
        ----------
        part : (q,) int or int
            Part indices (into :attr:`part_names`).
        uv : (q, 2) float
            Parameters on each part; ``u`` is periodic, ``v`` is clipped to [0, 1].

        Returns
        -------
        points : (q, 3) float64
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        part = np.broadcast_to(np.asarray(part, dtype=np.int64), (len(uv),))
        if ((part < 0) | (part >= len(self._parts))).any():
            raise invalid_parameter("part indices", f"in 0..{len(self._parts) - 1}",
                                    [int(part.min()), int(part.max())])
        out = np.empty((len(uv), 3))
        for k in np.unique(part):
            sel = part == k
            out[sel] = self._parts[k].evaluate(uv[sel])
        return out

    def height_fraction(self, points: np.ndarray) -> FloatArray:
        """``(z - z_min) / (z_max - z_min)`` of ``points (q, 3)``: 0 at the bottom, 1 at the top."""
        z = np.asarray(points, dtype=np.float64).reshape(-1, 3)[:, 2]
        lo, hi = self.vertices[:, 2].min(), self.vertices[:, 2].max()
        return (z - lo) / (hi - lo)


def generate(
    category: str,
    *,
    params: Mapping[str, float] | None = None,
    resolution: float = 1.0,
    seed: int = 0,
    name: str | None = None,
) -> GeneratedObject:
    """Generate one object of ``category``.

    Parameters
    ----------
    category : str
        One of :data:`CATEGORIES`.
    params : dict, optional
        Shape parameters (see :func:`param_specs`); each must lie in its range.
    resolution : float
        Scales the segment counts (1.0 gives about 1k-6k faces); in (0, 8].
    seed : int
        Chooses the parameters not given in ``params``: seed 0 takes the family's defaults,
        any other seed draws them uniformly from their ranges (``np.random.default_rng(seed)``).
    name : str, optional
        Defaults to ``"<category>_s<seed>"``.
    """
    _check_category(category)
    if not (isinstance(resolution, int | float) and math.isfinite(resolution)
            and 0 < resolution <= 8):
        raise invalid_parameter("resolution", "a number in (0, 8]", resolution)
    if int(seed) != seed or seed < 0:
        raise invalid_parameter("seed", "a non-negative integer", seed)
    rng = None if seed == 0 else np.random.default_rng(int(seed))
    p = _resolve_params(category, params, rng)
    surfaces = _BUILDERS[category](p)
    names: list[str] = []
    all_parts: list[Part] = []
    verts, faces, vpart, vuv, fpart = [], [], [], [], []
    offset = 0
    for i, surface in enumerate(surfaces):
        tube = i > 0
        n_around = max(6, round((_TUBE_AROUND if tube else _AROUND[category]) * resolution))
        tess, v = tessellate(surface, n_around, stretch=1.6 if tube else 1.0)
        base = len(all_parts)
        for part in surface:
            if part.name in names:
                raise GraspError(f"duplicate part name {part.name!r}", reason="infeasible_shape")
            names.append(part.name)
            all_parts.append(part)
        verts.append(v)
        faces.append(tess.faces + offset)
        vpart.append(tess.part + base)
        vuv.append(tess.uv)
        fpart.append(tess.face_part + base)
        offset += len(v)
    return GeneratedObject(
        category=category,
        name=name or f"{category}_s{seed}",
        params=p,
        resolution=float(resolution),
        vertices=readonly(np.concatenate(verts)),
        faces=readonly(np.concatenate(faces)),
        part_names=tuple(names),
        vertex_part=readonly(np.concatenate(vpart)),
        vertex_uv=readonly(np.concatenate(vuv)),
        face_part=readonly(np.concatenate(fpart)),
        _parts=tuple(all_parts),
    )


def family_instances(
    category: str, n: int, *, seed: int = 0, resolution: float = 1.0
) -> list[GeneratedObject]:
    """``n`` members of a family with shape parameters drawn uniformly from their ranges.

    Deterministic in ``seed``; instance ``i`` is named ``"<category>_<seed>_<i>"``.
    """
    _check_category(category)
    if int(n) != n or n < 0:
        raise invalid_parameter("n", "a non-negative integer", n)
    rng = np.random.default_rng([int(seed), CATEGORIES.index(category)])
    out = []
    for i in range(int(n)):
        p = _resolve_params(category, None, rng)
        out.append(generate(category, params=p, resolution=resolution,
                            name=f"{category}_{seed}_{i:02d}"))
    return out


def true_image(src: GeneratedObject, src_vertices: np.ndarray, dst: GeneratedObject) -> FloatArray:
    """Ground-truth images on ``dst`` of vertices of ``src``: the points with the same part and
    ``(u, v)``.

    Parameters
    ----------
    src, dst : GeneratedObject
        Members of the same family (or re-meshings of one object).
    src_vertices : (q,) int
        Vertex indices into ``src``.

    Returns
    -------
    points : (q, 3) float64
        On ``dst``'s parametric surface.
    """
    if src.category != dst.category or src.part_names != dst.part_names:
        raise GraspSpecError(
            f"true_image needs two members of one family, got {src.category} and {dst.category}",
            reason="invalid_parameter",
        )
    idx = np.asarray(src_vertices, dtype=np.int64).reshape(-1)
    if ((idx < 0) | (idx >= len(src.vertices))).any():
        raise invalid_parameter("src_vertices", f"in 0..{len(src.vertices) - 1}",
                                [int(idx.min()), int(idx.max())])
    return dst.surface_point(src.vertex_part[idx], src.vertex_uv[idx])


# -- demonstration grasps --------------------------------------------------------------------------

Contact = tuple[str, float, float]
"""A finger placement: (part name, u, v)."""


def _around(part: str, v: float, n: int = 3, phase: float = 0.0) -> list[Contact]:
    return [(part, phase + i / n, v) for i in range(n)]


def _staggered(part: str, v_lo: float, v_hi: float, n: int = 4) -> list[Contact]:
    return [(part, i / n, v_lo if i % 2 == 0 else v_hi) for i in range(n)]


def _pinch(part: str, thumb: tuple[float, float], side_u: float, v: float,
           spread: float) -> list[Contact]:
    """Thumb at ``thumb`` = (u, v); two fingers on the side ``side_u`` at ``v +- spread``."""
    return [(part, thumb[0], thumb[1]), (part, side_u, v - spread), (part, side_u, v + spread)]


def _rim_candidates() -> list[list[Contact]]:
    """Top grasps at the rim: on the rim's rounded top, or just below it on the outer wall,
    or pinching the wall with the thumb inside (the parts are ``rim``, ``body``, ``inside``)."""
    out = [_around("rim", v) for v in (0.1, 0.2, 0.3)]
    out += [_around("body", v) for v in (0.93, 0.97)]
    out += [[("inside", 0.0, 0.03), ("body", -0.06, 0.95), ("body", 0.06, 0.95)]]
    out += [[("rim", 0.0, 0.9), ("body", -0.06, 0.97), ("body", 0.06, 0.97)]]
    out += [_around("rim", 0.2, 4)]
    return out


def _body_candidates(part: str = "body") -> list[list[Contact]]:
    out = [_around(part, v) for v in (0.4, 0.5, 0.6)]
    out += [_staggered(part, 0.35, 0.65), _staggered(part, 0.45, 0.55)]
    return out


def _handle_candidates(part: str = "handle") -> list[list[Contact]]:
    out = []
    for spread in (0.1, 0.15, 0.2):
        out.append(_pinch(part, (0.25, 0.5), 0.75, 0.5, spread))
        out.append(_pinch(part, (0.0, 0.5), 0.5, 0.5, spread))
        out.append([(part, 0.25, 0.5 - spread), (part, 0.25, 0.5 + spread),
                    (part, 0.75, 0.5 - spread), (part, 0.75, 0.5 + spread)])
    return out


_GRASP_TEMPLATES: dict[str, list[tuple[str, Callable[[], list[list[Contact]]]]]] = {
    "mug": [("handle", _handle_candidates), ("rim", _rim_candidates),
            ("body", _body_candidates)],
    "glass": [("rim", _rim_candidates), ("body", _body_candidates)],
    "tiki_glass": [("rim", _rim_candidates), ("body", _body_candidates)],
    "cup": [("rim", _rim_candidates), ("body", _body_candidates)],
    "bowl": [("rim", _rim_candidates), ("body", lambda: _body_candidates("body"))],
    "bottle": [("body", _body_candidates), ("neck", lambda: _body_candidates("neck")),
               ("cap", lambda: [_around("cap", v) for v in (0.3, 0.4, 0.5)])],
    "flask": [("neck", lambda: _body_candidates("neck")), ("body", _body_candidates)],
    "coffee_pot": [("handle", _handle_candidates), ("body", _body_candidates),
                   ("knob", lambda: [_around("knob", v) for v in (0.35, 0.45, 0.55)])],
    "chess_piece": [("head", lambda: [_around("head", v) for v in (0.15, 0.25, 0.35)]
                     + [_staggered("head", 0.15, 0.35)]),
                    ("base", lambda: [_around("base", v) for v in (0.5, 0.55, 0.6)])],
    "hat": [("brim", lambda: [_around("brim", v) for v in (0.43, 0.475, 0.52)]
             + [[("brim", 0.0, 0.2), ("brim", -0.02, 0.75), ("brim", 0.02, 0.75)]]),
            ("crown", lambda: [_around("crown", v) for v in (0.55, 0.65, 0.75)])],
}


def demo_grasps(obj: GeneratedObject, *, min_epsilon: float = GRASP.good_epsilon) -> list[Grasp]:
    """Demonstration grasps on named parts of ``obj``, each with ``epsilon_l1 > min_epsilon``.

    For each of the family's grasp types (label = the part grasped: ``"handle"``, ``"rim"``,
    ``"body"`` ...) a fixed list of candidate finger placements in ``(part, u, v)`` is snapped
    to the nearest vertex of that part; the candidate of highest Ferrari-Canny ``epsilon_l1``
    (mu = 0.8, k = 8, outward vertex normals of :meth:`GeneratedObject.mesh`) is kept when it
    exceeds ``min_epsilon``. Contacts lie at mesh vertices.

    Returns
    -------
    grasps : list of Grasp
        In the family's order of preference; a grasp type none of whose candidates reaches
        ``min_epsilon`` is left out (see :func:`demo_grasp_report`).
    """
    return [g for g, _ in _demo_grasps(obj, min_epsilon)]


def demo_grasp_report(obj: GeneratedObject) -> list[tuple[str, float]]:
    """``(label, best epsilon_l1)`` of every grasp type of ``obj``'s family, kept or not."""
    return [(label, eps) for label, eps, _ in _best_candidates(obj)]


def _best_candidates(obj: GeneratedObject) -> list[tuple[str, float, Grasp]]:
    mesh = obj.mesh()
    normals = mesh.vertex_normals
    center, scale = mesh.center_of_mass, 1.0 / mesh.rho
    out = []
    for label, make in _GRASP_TEMPLATES[obj.category]:
        best: tuple[float, Grasp] | None = None
        for contacts in make():
            idx = np.array([_nearest_on_part(obj, part, u, v) for part, u, v in contacts])
            p, n = mesh.vertices[idx], normals[idx]
            eps = grasp_quality(p, n, center, scale, linf=False).epsilon_l1
            if best is None or eps > best[0]:
                best = (eps, Grasp(readonly(p.copy()), readonly(n.copy()), label))
        assert best is not None
        out.append((label, best[0], best[1]))
    return out


def _demo_grasps(obj: GeneratedObject, min_epsilon: float) -> list[tuple[Grasp, float]]:
    return [(g, eps) for _, eps, g in _best_candidates(obj) if eps > min_epsilon]


def _nearest_on_part(obj: GeneratedObject, part: str, u: float, v: float) -> int:
    k = obj.part_index(part)
    target = obj.surface_point(np.array([k]), np.array([[u % 1.0, v]]))[0]
    cand = np.flatnonzero(obj.vertex_part == k)
    return int(cand[np.argmin(np.linalg.norm(obj.vertices[cand] - target, axis=1))])
