"""Closed swept surfaces (generalised cylinders) with a parametric domain per part.

A :class:`Sweep` is a chain of rings ``p(u, v) = C(v) + cos(2 pi u) A(v) + sin(2 pi u) B(v)``
whose first and last rings collapse to a point (poles), so its tessellation is a closed,
watertight triangle surface with no duplicated vertices. A surface of revolution has
``C = (0, 0, z)``, ``A = (r, 0, 0)``, ``B = (0, r, 0)``; a tube swept along a curve has ``C`` on the
curve and ``A``, ``B`` spanning the cross-section, with flat end caps shrinking to the poles.

The sweep's ``v`` range is divided into named parts; each part is a chain of pieces with fixed
fractions of the part's own ``v`` in [0, 1]. The fractions are constants of a family, so that
``(part, u, v)`` names the same place on every member of the family, whatever its shape
parameters or tessellation: that is the ground truth of :mod:`graspcore.datasets.families`.

Profile curves (in the (r, z) half-plane) and pieces are small callables ``t (k,) -> ...``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from graspcore.errors import GraspError, GraspSpecError, invalid_parameter
from graspcore.typed import FloatArray, IntArray

# -- profile curves in the (r, z) half-plane: t (k,) -> (k, 2) ------------------------------------


@dataclass(frozen=True)
class Line:
    """Segment from ``p0`` to ``p1`` in the (r, z) plane."""

    p0: tuple[float, float]
    p1: tuple[float, float]
    min_segments: int = 1

    def __call__(self, t: np.ndarray) -> FloatArray:
        p0, p1 = np.asarray(self.p0, float), np.asarray(self.p1, float)
        return p0 + t[:, None] * (p1 - p0)


@dataclass(frozen=True)
class Arc:
    """Elliptic arc ``c + (ra cos a, rb sin a)`` for ``a`` from ``a0`` to ``a1`` (radians)."""

    center: tuple[float, float]
    ra: float
    rb: float
    a0: float
    a1: float

    @property
    def min_segments(self) -> int:
        return max(2, math.ceil(abs(self.a1 - self.a0) / (math.pi / 4)))

    def __call__(self, t: np.ndarray) -> FloatArray:
        a = self.a0 + t * (self.a1 - self.a0)
        c = np.asarray(self.center, float)
        return c + np.stack([self.ra * np.cos(a), self.rb * np.sin(a)], axis=1)


def circle_arc(center: tuple[float, float], radius: float, a0: float, a1: float) -> Arc:
    """Circular arc of ``radius`` about ``center`` from angle ``a0`` to ``a1``."""
    return Arc(center, radius, radius, a0, a1)


@dataclass(frozen=True)
class Bezier:
    """Cubic Bezier curve with control points ``(4, d)`` (d = 2 for profiles, 3 for tubes)."""

    control: tuple[tuple[float, ...], ...]
    min_segments: int = 2

    @property
    def points(self) -> FloatArray:
        return np.asarray(self.control, dtype=np.float64)

    def __call__(self, t: np.ndarray) -> FloatArray:
        p = self.points
        s = 1.0 - t
        w = np.stack([s**3, 3 * s * s * t, 3 * s * t * t, t**3], axis=1)
        return w @ p

    def derivative(self, t: np.ndarray) -> FloatArray:
        p = self.points
        s = 1.0 - t
        w = np.stack([-3 * s * s, 3 * s * s - 6 * s * t, 6 * s * t - 3 * t * t, 3 * t * t], axis=1)
        return w @ p


def bezier(*points: ArrayLike) -> Bezier:
    """A :class:`Bezier` from four control points."""
    if len(points) != 4:
        raise GraspSpecError(f"a cubic Bezier needs 4 control points, got {len(points)}",
                             reason="invalid_parameter")
    return Bezier(tuple(tuple(float(x) for x in np.asarray(p, float)) for p in points))


# -- pieces: t (k,) -> (C, A, B), each (k, 3) -----------------------------------------------------

Ring = tuple[FloatArray, FloatArray, FloatArray]


@dataclass(frozen=True)
class Revolved:
    """A profile curve revolved about the z axis."""

    profile: Callable[[np.ndarray], FloatArray]

    @property
    def min_segments(self) -> int:
        return int(getattr(self.profile, "min_segments", 2))

    def __call__(self, t: np.ndarray) -> Ring:
        rz = self.profile(t)
        zero = np.zeros(len(t))
        c = np.stack([zero, zero, rz[:, 1]], axis=1)
        a = np.stack([rz[:, 0], zero, zero], axis=1)
        b = np.stack([zero, rz[:, 0], zero], axis=1)
        return c, a, b


@dataclass(frozen=True)
class Tube:
    """A tube of elliptic cross-section along a 3D cubic Bezier ``centerline``.

    The cross-section has half-axis ``radius_n(s)`` in the curve's plane (normal to the tangent)
    and ``radius_b(s)`` along ``binormal`` (the constant normal of the plane the curve lies in);
    both taper linearly from their first to their second value. ``mode`` selects the tube wall
    (``"wall"``, ``s = t``) or a flat end cap (``"cap0"`` at ``s = 0`` growing from its centre,
    ``"cap1"`` at ``s = 1`` shrinking to its centre).
    """

    centerline: Bezier
    binormal: tuple[float, float, float]
    radius_n: tuple[float, float]
    radius_b: tuple[float, float]
    mode: str = "wall"

    @property
    def min_segments(self) -> int:
        return 2 if self.mode != "wall" else 4

    def __call__(self, t: np.ndarray) -> Ring:
        if self.mode == "wall":
            s, scale = t, np.ones(len(t))
        elif self.mode == "cap0":
            s, scale = np.zeros(len(t)), t
        else:
            s, scale = np.ones(len(t)), 1.0 - t
        c = self.centerline(s)
        tangent = self.centerline.derivative(s)
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        y = np.broadcast_to(np.asarray(self.binormal, float), tangent.shape)
        n = np.cross(tangent, y)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        rn = (self.radius_n[0] + s * (self.radius_n[1] - self.radius_n[0])) * scale
        rb = (self.radius_b[0] + s * (self.radius_b[1] - self.radius_b[0])) * scale
        return c, rn[:, None] * n, rb[:, None] * y


def tube_part(
    name: str, centerline: Bezier, binormal: Sequence[float],
    radius_n: tuple[float, float], radius_b: tuple[float, float], cap_fraction: float = 0.1,
) -> Part:
    """A closed tube part: start cap, wall, end cap (caps take ``cap_fraction`` of ``v`` each)."""
    b = tuple(float(x) for x in binormal)
    pieces = tuple(
        Tube(centerline, b, radius_n, radius_b, m)  # type: ignore[arg-type]
        for m in ("cap0", "wall", "cap1")
    )
    return Part(name, pieces, (cap_fraction, 1 - 2 * cap_fraction, cap_fraction))


# -- parts and sweeps -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Part:
    """A named run of pieces; ``weights`` are the fractions of the part's ``v`` each piece takes."""

    name: str
    pieces: tuple[Callable[[np.ndarray], Ring], ...]
    weights: tuple[float, ...] | None = None

    @property
    def breaks(self) -> FloatArray:
        w = np.ones(len(self.pieces)) if self.weights is None else np.asarray(self.weights, float)
        if len(w) != len(self.pieces) or (w <= 0).any():
            raise GraspSpecError(f"part {self.name!r}: one positive weight per piece is needed",
                                 reason="invalid_parameter")
        b = np.concatenate([[0.0], np.cumsum(w)])
        return b / b[-1]

    def evaluate(self, uv: np.ndarray) -> FloatArray:
        """Points ``(q, 3)`` at parameters ``uv (q, 2)`` of this part."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        b = self.breaks
        v = np.clip(uv[:, 1], 0.0, 1.0)
        idx = np.clip(np.searchsorted(b, v, side="right") - 1, 0, len(self.pieces) - 1)
        out = np.empty((len(uv), 3))
        angle = 2.0 * np.pi * uv[:, 0]
        for k in np.unique(idx):
            sel = idx == k
            t = (v[sel] - b[k]) / (b[k + 1] - b[k])
            c, a, bb = self.pieces[k](np.clip(t, 0.0, 1.0))
            out[sel] = c + np.cos(angle[sel])[:, None] * a + np.sin(angle[sel])[:, None] * bb
        return out


@dataclass(frozen=True)
class Tessellation:
    """Triangles of one sweep.

    Attributes
    ----------
    part : (n,) int64
        Index (into the sweep's parts) of each vertex's part.
    uv : (n, 2) float64
        Each vertex's parameters on its part.
    faces : (m, 3) int64
        Triangles, wound so that their normals point out of the enclosed volume.
    face_part : (m,) int64
    """

    part: IntArray
    uv: FloatArray
    faces: IntArray
    face_part: IntArray


def _piece_length(piece: Callable[[np.ndarray], Ring]) -> float:
    t = np.linspace(0.0, 1.0, 33)
    c, a, b = piece(t)
    lengths = []
    for ang in (0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi):
        p = c + np.cos(ang) * a + np.sin(ang) * b
        lengths.append(float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()))
    return max(lengths)


def _ring_radius(piece: Callable[[np.ndarray], Ring], t: np.ndarray) -> FloatArray:
    _, a, b = piece(t)
    return np.maximum(np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1))


def tessellate(
    parts: Sequence[Part], n_around: int, spacing: float | None = None, stretch: float = 1.0
) -> tuple[Tessellation, FloatArray]:
    """Tessellate a closed sweep made of ``parts`` (in order along ``v``).

    Parameters
    ----------
    parts : sequence of Part
        The first piece must start and the last piece end at a pole (zero ring radius).
    n_around : int
        Vertices per ring (``u = j / n_around``).
    spacing : float, optional
        Target distance between rings along ``v``; by default ``stretch`` times the ring spacing
        ``2 pi r_max / n_around``.

    Returns
    -------
    tessellation : Tessellation
    vertices : (n, 3) float64
        Evaluated with :meth:`Part.evaluate`, so they reproduce exactly.
    """
    if n_around < 3:
        raise invalid_parameter("n_around", ">= 3", n_around)
    pieces = [pc for p in parts for pc in p.pieces]
    r_max = max(float(_ring_radius(pc, np.linspace(0, 1, 17)).max()) for pc in pieces)
    if spacing is None:
        spacing = stretch * 2.0 * np.pi * r_max / n_around
    tol = 1e-9 * max(r_max, 1e-6)
    ends = _ring_radius(pieces[0], np.zeros(1))[0], _ring_radius(pieces[-1], np.ones(1))[0]
    if max(ends) > tol:
        raise GraspError("a closed sweep must start and end at a pole (zero ring radius)",
                         reason="infeasible_shape")
    ring_part: list[int] = []
    ring_v: list[float] = []
    for pi, part in enumerate(parts):
        b = part.breaks
        for k, pc in enumerate(part.pieces):
            n = max(int(getattr(pc, "min_segments", 2)), math.ceil(_piece_length(pc) / spacing))
            first = 0 if (pi == 0 and k == 0) else 1
            for i in range(first, n + 1):
                ring_part.append(pi)
                ring_v.append(float(b[k] + (i / n) * (b[k + 1] - b[k])))
    n_rings = len(ring_v) - 2  # interior rings; the first and last entries are the poles
    if n_rings < 1:
        raise GraspError("a sweep needs at least one ring between its poles",
                         reason="infeasible_shape")
    part_ids = [ring_part[0]]
    uvs = [(0.0, 0.0)]
    u = np.arange(n_around) / n_around
    for r in range(1, n_rings + 1):
        part_ids += [ring_part[r]] * n_around
        uvs += [(float(x), ring_v[r]) for x in u]
    part_ids.append(ring_part[-1])
    uvs.append((0.0, 1.0))
    part_arr = np.asarray(part_ids, dtype=np.int64)
    uv_arr = np.asarray(uvs, dtype=np.float64)
    vertices = np.empty((len(uv_arr), 3))
    for pi, part in enumerate(parts):
        sel = part_arr == pi
        vertices[sel] = part.evaluate(uv_arr[sel])
    rings = vertices[1:-1].reshape(n_rings, n_around, 3)
    radii = np.linalg.norm(rings - rings.mean(axis=1, keepdims=True), axis=2)
    if (radii.min(axis=1) <= tol).any():
        raise GraspError("a sweep ring collapsed to a point between the poles",
                         reason="infeasible_shape")

    j = np.arange(n_around)
    jn = (j + 1) % n_around
    last = len(uv_arr) - 1
    faces = [np.stack([np.zeros(n_around, np.int64), 1 + jn, 1 + j], axis=1)]
    for r in range(n_rings - 1):
        a0, a1 = 1 + r * n_around, 1 + (r + 1) * n_around
        faces.append(np.stack([a0 + j, a0 + jn, a1 + jn], axis=1))
        faces.append(np.stack([a0 + j, a1 + jn, a1 + j], axis=1))
    a0 = 1 + (n_rings - 1) * n_around
    faces.append(np.stack([a0 + j, a0 + jn, np.full(n_around, last)], axis=1))
    f = np.concatenate(faces).astype(np.int64)
    tri = vertices[f]
    signed = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum())
    if signed < 0:
        f = f[:, ::-1].copy()
    # a part's last ring is shared with the next part, so a face belongs to its later ring's part
    face_part = part_arr[f.max(axis=1)]
    return Tessellation(part_arr, uv_arr, f, face_part), vertices
