"""From contacts to an executable gripper configuration: ``solve(gripper, mesh, contacts, hint)``.

:func:`solve` is the one entry point (the pipeline calls it as a judge step and falls back when
the result is not :attr:`~graspcore.grippers.result.GripperGrasp.valid`); it dispatches on the
model to :func:`solve_parallel_jaw` or :func:`graspcore.grippers.hand_ik.solve_hand`.

Parallel jaw (frame convention in :mod:`graspcore.grippers.frames`):

1. **Opposing groups.** The closing axis ``x`` is chosen among the directions between contacts
   and the differences of their normals as the one the contacts oppose best (largest smallest
   ``|n . x|`` over the contacts, each contact on the side its normal faces); contacts with
   ``n . x > 0`` go to the right pad (+x), the others to the left. No contact on one side:
   ``no_opposing_contacts``.
2. **Centre and width.** The origin lies midway between the two groups' extreme contacts along
   ``x`` (at their centroid across it); the width is their distance along ``x``. Beyond the
   stroke: ``width_out_of_stroke``.
3. **Approach search.** ``z`` turns about ``x`` in ``approach_steps`` steps, nearest the hint
   (the demo's approach) first; without a hint, from the object's centre of mass side
   (``z`` pointing from the contacts' outside towards the centre), else top-down. For each
   direction (and each depth: contacts at the pad centre, or nearer the fingertips):
   a. the gripper opened by ``opening_margin`` sweeps from the pre-grasp (``standoff`` back
      along ``-z``) to the grasp: the swept palm and finger boxes (a box translated along its
      own axis sweeps a box) must not touch the object -- the retreat is the same path;
   b. each pad closes along ``x`` until it touches the object: rays from a grid over the pad,
      plus the mesh vertices inside the pad's prism, give the first contact exactly at vertices
      and to the grid spacing on faces; a pad that meets nothing: ``pad_missed``;
   c. the fingers' closing sweeps (from the opening to the touching pad) must be free but for
      the touching pads (``clearance``);
   d. the soft-finger quality of the two touch points must exceed ``min_epsilon``
      (``low_quality`` otherwise).
   Before the pads close, a candidate is rejected at stage a when its palm's sweep collides
   wherever the closing can re-centre the grasp (the palm box shrunk along ``x`` by the
   largest re-centring, tested exactly; and the mesh vertices inside it, vectorised over every
   candidate): such a candidate fails whatever the pads find, so this changes no configuration,
   only which stage a failing candidate is counted at.
   The first candidate passing all four is the result; none passing: the reason of the
   candidate that got furthest (``no_collision_free_approach`` when every sweep collided,
   ``width_out_of_stroke`` when the material to enclose is wider than the stroke).
4. **Pinch fallback.** When no configuration encloses all the contacts, each contact (up to
   three, those square to the hint first) is tried alone: closing along its normal's part
   square to the hint (or to top-down) onto the material it lies on -- a cup's wall from the
   rim, a handle, a neck -- with the same search.
   With ``select="robust"`` the pinches are also searched when the enclosing configuration
   is not *firm* (:func:`robust_score`, its robustness discounted for a pre-grasp margin
   below twice the pose error, under ``robust_enough``: a body near the stroke limit), and a
   firm pinch replaces it; without an enclosing one, the first valid pinch is kept unless a
   later contact's pinch is firm.
5. **Slide.** When no pinch at a contact is free either, the pinch slides along the surface:
   from each of those contacts, ``SolveParams.slide_points`` directions in its tangent plane
   (the first towards the palm's side: up a cup's wall towards the rim for a top-down approach)
   at half and at all of ``SolveParams.slide`` (20 mm), projected onto the surface, nearer
   ring first, each searched over every third approach direction. The result says how far it
   slid (``diagnostics["slid"]``, the ``detail``; ``residual`` as for any pinch).
   ``slide=0`` turns it off.
6. **Last resorts**, only when nothing above is valid (so no configuration found above
   changes): the pinches at the contacts, then the slid ones, closing along a contact normal
   that tilts from the axis square to the approach (:func:`pinch_axes`: on a tapered wall,
   pads closing square to the approach touch it at opposite edges and hold nothing); then
   every slid pinch at the approach directions the slide stage's coarse grid skipped.

Everything is deterministic (no randomness in the parallel-jaw search; the hand's IK starts are
seeded by ``SolveParams.seed``).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from graspcore.errors import GraspSpecError
from graspcore.grasp import Grasp
from graspcore.grippers.approach import (
    DEFAULT_PARAMS,
    SolveParams,
    approach_candidates,
    approach_steps_order,
    default_approach,
)
from graspcore.grippers.collision import MeshCollider, collider
from graspcore.grippers.frames import Box, frame_from_axes, translate_along_approach
from graspcore.grippers.hand import ThreeFingerHand
from graspcore.grippers.parallel_jaw import ParallelJawGripper
from graspcore.grippers.result import GripperGrasp
from graspcore.mesh import Mesh
from graspcore.quality import epsilon_l1_batch, grasp_quality
from graspcore.typed import FloatArray, IntArray


def solve(
    gripper: ParallelJawGripper | ThreeFingerHand,
    mesh: Mesh,
    contacts: Grasp | np.ndarray,
    approach_hint: np.ndarray | None = None,
    params: SolveParams = DEFAULT_PARAMS,
) -> GripperGrasp:
    """A collision-free configuration of ``gripper`` realising ``contacts`` on ``mesh``.

    Parameters
    ----------
    gripper : ParallelJawGripper or ThreeFingerHand
    mesh : Mesh
        The object, in its own frame (the result's pose is in this frame).
    contacts : Grasp or (c, 3) float
        Target contacts; missing normals come from the mesh.
    approach_hint : (3,) float, optional
        Preferred approach direction (palm into the object), e.g. the demo's.
    params : SolveParams

    Returns
    -------
    GripperGrasp
        Always a result: ``failure`` says why when no valid configuration exists.
    """
    p, n = _contacts(mesh, contacts)
    hint = None
    if approach_hint is not None:
        hint = np.asarray(approach_hint, dtype=np.float64).reshape(3)
        norm = np.linalg.norm(hint)
        if not (np.isfinite(norm) and norm > 1e-12):
            raise GraspSpecError("approach_hint must be a finite non-zero vector")
        hint = hint / norm
    if isinstance(gripper, ParallelJawGripper):
        return solve_parallel_jaw(gripper, mesh, p, n, hint, params)
    if isinstance(gripper, ThreeFingerHand):
        from graspcore.grippers.hand_ik import solve_hand

        return solve_hand(gripper, mesh, p, n, hint, params)
    raise GraspSpecError(f"unsupported gripper model {type(gripper).__name__}")


def _contacts(mesh: Mesh, contacts: Grasp | np.ndarray) -> tuple[FloatArray, FloatArray]:
    if isinstance(contacts, Grasp):
        g = contacts.with_mesh_normals(mesh)
        return np.array(g.positions, dtype=np.float64), np.array(g.normals, dtype=np.float64)
    p = np.asarray(contacts, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or not np.isfinite(p).all():
        raise GraspSpecError("contacts must be a Grasp or a finite (c, 3) array")
    return p, np.array(mesh.closest_points(p).normal)


# -- parallel jaw ------------------------------------------------------------------------------


def closing_axis(positions: np.ndarray, normals: np.ndarray) -> tuple[FloatArray, float]:
    """The closing axis the contacts oppose best, and its score (smallest ``|n . x|``).

    Candidates: the directions between every pair of contacts and the differences of every
    pair of normals; each contact joins the pad its normal faces, and the axis maximises the
    least alignment ``|n_i . x|`` (1: every normal along the axis, an ideal pinch).

    Returns
    -------
    axis : (3,) float64
        Unit, oriented so that the first contact lies on the left (``-x``) pad side.
    score : float
        In [0, 1]; 0 when one side has no contact.
    """
    p = np.asarray(positions, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    i, j = np.triu_indices(len(p), 1)
    cand = np.concatenate([p[j] - p[i], n[i] - n[j]])
    norm = np.linalg.norm(cand, axis=1)
    cand = cand[norm > 1e-9] / norm[norm > 1e-9, None]
    if len(cand) == 0:
        return np.array([1.0, 0.0, 0.0]), 0.0
    dots = cand @ n.T  # (a, c)
    both = (dots > 0).any(axis=1) & (dots < 0).any(axis=1)
    score = np.where(both, np.abs(dots).min(axis=1), 0.0)
    k = int(np.argmax(score))
    axis = cand[k]
    if n[0] @ axis > 0:
        axis = -axis
    return axis, float(score[k])


def _slab(name: str, pose: np.ndarray, lo: ArrayLike, hi: ArrayLike) -> Box:
    """The box ``[lo, hi]`` (grasp-frame corners) placed at ``pose``."""
    centre = (np.asarray(lo) + np.asarray(hi)) / 2.0
    half = (np.asarray(hi) - np.asarray(lo)) / 2.0
    return Box(name, pose[:3, :3] @ centre + pose[:3, 3], np.abs(half), pose[:3, :3].copy())


def _sweep_boxes(g: ParallelJawGripper, pose: np.ndarray, opening: float,
                 standoff: float) -> list[Box]:
    """Palm and fingers at ``opening`` swept from the pre-grasp (``standoff`` back) to ``pose``."""
    t = g.finger_thickness
    h = opening / 2.0
    px, py, pz = g.palm_size
    y = g.pad_width / 2.0
    return [
        _slab("palm", pose, [-px / 2, -py / 2, g.palm_face - pz - standoff],
              [px / 2, py / 2, g.palm_face]),
        _slab("finger_left", pose, [-h - t, -y, g.palm_face - standoff], [-h, y, g.tip]),
        _slab("finger_right", pose, [h, -y, g.palm_face - standoff], [h + t, y, g.tip]),
    ]


@dataclass
class _Closing:
    """Where the pads touch, in the candidate frame: x of each pad and its contact."""

    x_left: float
    x_right: float
    contact_left: FloatArray  # (k, 3): up to PATCH_POINTS spanning the left pad's touch patch
    contact_right: FloatArray
    normal_left: FloatArray  # (k, 3)
    normal_right: FloatArray


PATCH_POINTS = 3
"""Contacts per pad: the touch patch (a line or area on flat and gently curved faces) is
represented by up to this many of its points, spread out (farthest-point order)."""

_REFINE = 3e-3
"""How far (m) a mesh vertex between the rays may move a pad's stop outwards."""

_PATCH = 1.5e-3
"""Rays touching within this (m) of a pad's first touch form its contact patch (compliance)."""


def _spread(points: np.ndarray, first: int, k: int) -> list[int]:
    """Farthest-point order from ``first``: up to ``k`` indices at least 2 mm apart."""
    keep = [first]
    d = np.linalg.norm(points - points[first], axis=1)
    while len(keep) < k:
        j = int(np.argmax(d))
        if d[j] < 2e-3:
            break
        keep.append(j)
        d = np.minimum(d, np.linalg.norm(points - points[j], axis=1))
    return keep


def _pad_grid(g: ParallelJawGripper, rays: int) -> tuple[FloatArray, FloatArray]:
    return _pad_grid_of(float(g.pad_width), float(g.pad_height), int(rays))


@functools.lru_cache(maxsize=32)
def _pad_grid_of(pad_width: float, pad_height: float, rays: int) -> tuple[FloatArray, FloatArray]:
    """The pad rays' (y, z) grid (cached: the same for every candidate of a gripper; read-only)."""
    ys = np.linspace(-pad_width / 2, pad_width / 2, rays)
    zs = np.linspace(-pad_height / 2, pad_height / 2, rays)
    yy, zz = np.meshgrid(ys, zs, indexing="ij")
    # a fixed sub-micrometre offset keeps the rays off the vertices and edges of symmetric meshes
    y, z = yy.ravel() * (1 - 2e-5) + 1.3e-7, zz.ravel() * (1 - 2e-5) + 0.7e-7
    y.flags.writeable = False
    z.flags.writeable = False
    return y, z


_TOO_WIDE = "too wide"
"""What :func:`_close_pads` returns when the material between the pads' stops is wider than
its ``max_width`` (the stops only move outwards when refined, so the width would be too)."""


def _pad_ray_starts(g: ParallelJawGripper, pose: np.ndarray, rays: int) -> FloatArray:
    """Where the pads' rays start (``(rays ** 2, 3)``, object frame): the footprint grid at
    ``x = -(stroke_max + finger_thickness)``; they run along the pose's +x."""
    r, o = pose[:3, :3], pose[:3, 3]
    yy, zz = _pad_grid(g, rays)
    reach = g.stroke_max + g.finger_thickness
    return np.stack([np.full_like(yy, -reach), yy, zz], axis=1) @ r.T + o


def _close_pads(g: ParallelJawGripper, col: MeshCollider, mesh: Mesh, pose: np.ndarray,
                target: tuple[float, float], rays: int, tol: float,
                max_width: float = np.inf,
                cast: tuple[FloatArray, IntArray] | None = None) -> _Closing | str | None:
    """The pads closed onto the material enclosing the target contacts.

    Rays through the pads' footprint (``pad_rays`` x ``pad_rays`` over ``|y| <= pad_width/2``,
    ``|z| <= pad_height/2``) along +x collect every crossing of the surface; the crossings'
    winding (entering where the outward normal faces the ray) bounds the material, so
    overlapping closed shells count as their union, and the union over the rays is the
    material a rigid pad meets. The left pad stops at the last material start at or left of
    the targets' smallest x (``target[0] + tol``), the right pad at the first material end at
    or right of their largest: a pinch across a wall, a handle or a whole body, whichever holds
    the targets. A mesh vertex of the footprint prism just outside (within 3 mm) refines the
    stop (exact at vertices, to the ray spacing on faces). Each pad touches a patch: the ray
    crossings and vertices within 1.5 mm of its stop (the squeeze of a compliant pad; the whole
    pad on a flat face, a line on a cylinder), represented by up to :data:`PATCH_POINTS`
    spread-out points
    with their normals. None when no material lies on one side; :data:`_TOO_WIDE` when the
    stops are more than ``max_width`` apart before the vertices refine them (they only move
    outwards), without refining.

    ``cast``: the rays' :meth:`MeshCollider.raycast_all` answer, when the caller cast them
    already (with other candidates' rays, :meth:`MeshCollider.raycast_groups`).
    """
    r, o = pose[:3, :3], pose[:3, 3]
    yy, zz = _pad_grid(g, rays)
    reach = g.stroke_max + g.finger_thickness
    if cast is None:
        cast = col.raycast_all(_pad_ray_starts(g, pose, rays), r[:, 0], 2.0 * reach)
    dist, face = cast
    if dist.shape[1] == 0:
        return None
    xs = dist - reach  # (rays, h) crossing x
    # material along each ray by winding: a crossing enters where the outward normal faces the
    # ray (n . d < 0) and leaves otherwise, so overlapping closed shells (a mug's rim, body and
    # inside) give their union; an open surface's unmatched crossing is a sheet
    facing = np.einsum("rhi,i->rh", np.asarray(mesh.face_normals)[np.maximum(face, 0)], r[:, 0])
    iv: list[tuple[float, float, int, int, int]] = []  # start, end, ray, start col, end col
    # (plain Python lists: the walk is per crossing, and numpy scalars cost more than the work)
    xs_rows, enter_rows, finite_rows = xs.tolist(), (facing < 0).tolist(), \
        np.isfinite(xs).tolist()
    for k, (row, enter, finite) in enumerate(zip(xs_rows, enter_rows, finite_rows,
                                                            strict=True)):
        depth, start, last = 0, -1, -1
        for c, ok in enumerate(finite):
            if not ok:
                continue
            last = c
            if enter[c]:
                if depth == 0:
                    start = c
                depth += 1
            elif depth > 0:
                depth -= 1
                if depth == 0:
                    iv.append((row[start], row[c], k, start, c))
            else:  # leaving without having entered: an open surface, a sheet
                iv.append((row[c], row[c], k, c, c))
        if depth > 0:  # entered, never left: an open surface; material up to the last crossing
            iv.append((row[start], row[last], k, start, last))
    if not iv:
        return None
    iv.sort()
    merged: list[list] = []  # [start, end, (ray, col) of the start, (ray, col) of the end]
    for s0, s1, k, c0, c1 in iv:
        if merged and s0 <= merged[-1][1]:
            if s1 > merged[-1][1]:
                merged[-1][1], merged[-1][3] = s1, (k, c1)
        else:
            merged.append([s0, s1, (k, c0), (k, c1)])
    left = [m for m in merged if m[0] <= target[0] + tol]
    right = [m for m in merged if m[1] >= target[1] - tol]
    if not left or not right:
        return None
    lm, rm = left[-1], right[0]
    a, b = lm[0], rm[1]
    if a > b:
        return None
    if b - a > max_width:
        return _TOO_WIDE
    prev_end = max((m[1] for m in merged if m[1] < a), default=-np.inf)
    next_start = min((m[0] for m in merged if m[0] > b), default=np.inf)

    # touch candidates: the rays' crossings of the enclosing material and the mesh vertices of
    # the footprint prism (the extreme points of curved faces lie between the rays); only the
    # vertices of the collider's cells that reach the prism are transformed (the same vertices
    # in the same order as testing all)
    verts = np.asarray(mesh.vertices)
    cand = col.near_prism(o, r, g.pad_width / 2, g.pad_height / 2)
    local = (verts[cand] - o) @ r
    inside = (np.abs(local[:, 1]) <= g.pad_width / 2) & (np.abs(local[:, 2]) <= g.pad_height / 2)
    prism, lx = cand[inside], local[inside, 0]  # the prism's vertices and their x
    ray_pts = np.stack([np.zeros(len(yy)), yy, zz], axis=1)

    def touch(sign: float, stop: float, bound: float, rows: list[tuple[float, int, int]]
              ) -> tuple[float, FloatArray, FloatArray]:
        """The pad's stop and its patch: points within ``_PATCH`` of the first touch."""
        xs_ = np.array([x for x, _, _ in rows])
        pts = ray_pts[[k for _, k, _ in rows]].copy()
        pts[:, 0] = xs_
        nrm = np.asarray(mesh.face_normals[[face[k, c] for _, k, c in rows]])
        out = sign * lx  # how far out towards this pad
        # vertices between the rays stick out a little (not past the next material, and not
        # beyond _REFINE: anything further is the closing sweep's collision to find)
        reach_to = min(sign * bound, sign * stop + _REFINE)
        sel = (out < reach_to) & (out >= sign * stop - _PATCH)
        vid = prism[sel]
        pts = np.concatenate([pts @ r.T + o, verts[vid]])
        nrm = np.concatenate([nrm, np.asarray(mesh.vertex_normals[vid])])
        reach_out = sign * np.concatenate([xs_, lx[sel]])
        top = reach_out.max()
        stop_ = float(sign * top)
        near = np.flatnonzero(reach_out >= top - _PATCH)
        keep = near[_spread(pts[near], int(np.argmax(reach_out[near])), PATCH_POINTS)]
        return stop_, pts[keep], nrm[keep]

    a, pa, na = touch(-1.0, a, prev_end, [(s0, k, c0) for s0, s1, k, c0, _ in iv
                                            if lm[0] <= s0 <= min(a + _PATCH, lm[1])])
    b, pb, nb = touch(1.0, b, next_start, [(s1, k, c1) for s0, s1, k, _, c1 in iv
                                            if max(b - _PATCH, rm[0]) <= s1 <= rm[1]])
    return _Closing(float(a), float(b), pa, pb, na, nb)


def _palm_prefilter(g: ParallelJawGripper, mesh: Mesh, origin: np.ndarray, axis: np.ndarray,
                    approaches: np.ndarray, depths: np.ndarray, shift: float,
                    standoff: float, clearance: float) -> np.ndarray:
    """``(a, d)`` bool: candidates whose palm sweep surely holds a mesh vertex (vectorised).

    The palm box is shrunk along x by ``shift``, the most the pad closing can re-centre the
    grasp, so a candidate rejected here collides whatever the closing finds.
    """
    v = np.asarray(mesh.vertices) - origin
    x = v @ axis
    ys = np.cross(approaches, axis)  # y = z x x
    yv = v @ ys.T  # (n, a)
    zv = v @ approaches.T  # (n, a)
    px, py, pz = g.palm_size
    in_xy = (np.abs(x)[:, None] <= px / 2 - shift - clearance) & (np.abs(yv) <= py / 2 - clearance)
    out = np.zeros((len(approaches), len(depths)), dtype=bool)
    for j, back in enumerate(depths):
        zz = zv + back  # the gripper backed off by ``back`` along -z
        hit = in_xy & (zz <= g.palm_face - clearance) & (zz >= g.palm_face - pz - standoff)
        out[:, j] = hit.any(axis=0)
    return out


def _palm_core_collides(g: ParallelJawGripper, col: MeshCollider, pose: np.ndarray,
                        shift: float, params: SolveParams) -> bool:
    """True when the palm's approach sweep collides wherever the pad closing re-centres it.

    The closing moves the grasp centre along x by at most ``shift``; the palm sweeps of every
    such centre contain the palm sweep box shrunk by ``shift`` a side along x (their
    intersection), so when that box touches the object (exact box-triangle test, the margin of
    :func:`_sweeps_free`) the candidate fails stage a whatever the pads find, and the pad
    closing need not run. False when the shrunk box is empty.
    """
    px, py, pz = g.palm_size
    if px / 2.0 - shift <= params.clearance:
        return False
    core = _slab("palm", pose, [-px / 2 + shift, -py / 2, g.palm_face - pz - params.standoff],
                 [px / 2 - shift, py / 2, g.palm_face])
    return col.collides(core, -params.clearance)


_Found = tuple[FloatArray, float, float, FloatArray, FloatArray, np.ndarray, float]


def _try_pose(g: ParallelJawGripper, col: MeshCollider, mesh: Mesh, pose: np.ndarray,
              target: tuple[float, float], params: SolveParams, tol: float,
              cast: tuple[FloatArray, IntArray] | None = None
              ) -> tuple[int, _Found | None]:
    """Close the pads at ``pose`` and check everything (stages b-d of the module docstring).

    Returns the furthest stage reached (0 pad missed, 1 width out of stroke, 2 collision,
    3 low quality) and, when every check passed, ``(pose re-centred between the pads, width,
    opening, contacts, normals, pad index of each contact, epsilon)``.
    """
    closing = _close_pads(g, col, mesh, pose, target, params.pad_rays, tol, g.stroke_max, cast)
    if closing is None:
        return 0, None
    if closing is _TOO_WIDE:
        return 1, None
    w = closing.x_right - closing.x_left
    if w > g.stroke_max or w < g.stroke_min:
        return 1, None
    opening = min(w + params.opening_margin, g.stroke_max)
    final = pose.copy()
    final[:3, 3] = pose[:3, 3] + pose[:3, 0] * (closing.x_right + closing.x_left) / 2.0
    if not _sweeps_free(g, col, final, w, opening, params):
        return 2, None
    cp = np.concatenate([closing.contact_left, closing.contact_right])
    cn = np.concatenate([closing.normal_left, closing.normal_right])
    pad = np.r_[np.zeros(len(closing.contact_left), dtype=int),
                np.ones(len(closing.contact_right), dtype=int)]
    q = grasp_quality(cp, cn, mesh.center_of_mass, 1.0 / mesh.rho, friction=g.pad_friction,
                      linf=False, contact_model=params.contact_model, torsion=params.torsion)
    if q.epsilon_l1 <= params.min_epsilon:
        return 3, None
    return 3, (final, float(w), float(opening), cp, cn, pad, q.epsilon_l1)


def _sweeps_free(g: ParallelJawGripper, col: MeshCollider, final: np.ndarray, w: float,
                 opening: float, params: SolveParams) -> bool:
    """The approach/retreat sweep at ``opening`` and the fingers' closing sweeps from
    ``opening`` down to ``w`` (stages a and c) are free of the object."""
    t, y = g.finger_thickness, g.pad_width / 2.0
    sweeps = _sweep_boxes(g, final, opening, params.standoff) + [
        _slab("finger_left", final, [-opening / 2 - t, -y, g.palm_face],
              [-w / 2 - params.clearance, y, g.tip]),
        _slab("finger_right", final, [w / 2 + params.clearance, -y, g.palm_face],
              [opening / 2 + t, y, g.tip]),
    ]
    # the right finger's closing sweep first: it is the box that collides in almost every
    # colliding slid pinch (any() stops at the first hit; the answer is the same in any order)
    return not any(col.collides(sweeps[i], -params.clearance) for i in _SWEEP_ORDER)


_SWEEP_ORDER = (4, 2, 0, 1, 3)
"""The order :func:`_sweeps_free` tests its five boxes in (closing right, approach right,
palm, approach left, closing left): the commonest first hits on the bowl queries' slide stage
first."""


def _robust_draws(params: SolveParams) -> tuple[FloatArray, FloatArray]:
    """``(offsets (n, 4, 4), friction (n,))``: the perturbations of :func:`robustness`, drawn
    as :func:`graspcore.simulation.robust.draw_perturbations` draws a trial's (same order)."""
    from scipy.spatial.transform import Rotation

    n = params.robust_draws
    rng = np.random.default_rng(params.seed)
    t = rng.uniform(-params.robust_translation, params.robust_translation, (n, 3))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.deg2rad(rng.uniform(-params.robust_rotation_deg, params.robust_rotation_deg, n))
    mu = rng.uniform(*params.robust_friction, n)
    off = np.tile(np.eye(4), (n, 1, 1))
    off[:, :3, :3] = Rotation.from_rotvec(axis * angle[:, None]).as_matrix()
    off[:, :3, 3] = t
    return off, mu


@dataclass(frozen=True)
class Robustness:
    """How a parallel-jaw configuration survives pose and friction error (:func:`robustness`).

    Attributes
    ----------
    score : float
        Fraction of draws whose perturbed pose approaches without touching the object and
        closes (within the opening) onto contacts in force closure.
    approach_free : float
        Fraction of draws whose approach/retreat sweep is free.
    mean_epsilon : float
        Mean soft-finger epsilon_L1 over the draws (0 for a failed draw).
    draws : int
    """

    score: float
    approach_free: float
    mean_epsilon: float
    draws: int


def robustness(gripper: ParallelJawGripper, mesh: Mesh, pose: np.ndarray, opening: float,
               params: SolveParams = DEFAULT_PARAMS, col: MeshCollider | None = None,
               *, batched: bool = True) -> Robustness:
    """Execute ``pose`` under ``params.robust_draws`` perturbed draws (a robustness proxy).

    Each draw offsets the grasp pose (and so the pre-grasp) in the grasp frame and draws mu,
    as a simulated trial does; the draw passes when (1) the gripper, open to ``opening``,
    sweeps from the pre-grasp to the perturbed pose without touching the object (in a trial a
    pad that strikes the object pushes it away before the grasp closes: the commonest failure
    of the simulated trials), (2) the pads close onto material within the opening and the
    stroke, and (3) the closed contacts are in force closure under the drawn mu (soft finger,
    Dex-Net's PFC criterion). Deterministic: the draws are seeded by ``params.seed``.

    The pads close for every draw first; the qualities of the closed draws are then one
    :func:`graspcore.quality.epsilon_l1_batch` call per contact count (each draw with its own
    mu). ``batched=False`` is the plain reference: one
    :func:`graspcore.quality.grasp_quality` call per draw (the same scores to ~1e-12).
    """
    col = col or collider(mesh)
    tol = max(2.0 * params.clearance, 1e-3)
    offsets, mus = _robust_draws(params)
    free = 0
    closed: list[tuple[FloatArray, FloatArray, float]] = []  # (contacts, normals, mu) per draw
    pose = np.asarray(pose, dtype=np.float64)
    for off, mu in zip(offsets, mus, strict=True):
        pd = pose @ off
        if any(col.collides(b, -params.clearance)
               for b in _sweep_boxes(gripper, pd, opening, params.standoff)):
            continue
        free += 1
        closing = _close_pads(gripper, col, mesh, pd, (0.0, 0.0), params.pad_rays, tol,
                              min(opening, gripper.stroke_max))
        if closing is None or closing is _TOO_WIDE:
            continue
        w = closing.x_right - closing.x_left
        if not (gripper.stroke_min <= w <= min(opening, gripper.stroke_max)):
            continue
        closed.append((np.concatenate([closing.contact_left, closing.contact_right]),
                       np.concatenate([closing.normal_left, closing.normal_right]), float(mu)))
    epsilons = (_draw_epsilons if batched else _draw_epsilons_one_by_one)(mesh, closed, params)
    passed, eps = 0, 0.0
    for e in epsilons:  # in draw order, as the per-draw sum
        if e > 0:  # force closure
            passed += 1
            eps += float(e)
    n = len(mus)
    return Robustness(passed / n, free / n, eps / n, n)


def _draw_epsilons(mesh: Mesh, closed: list[tuple[FloatArray, FloatArray, float]],
                   params: SolveParams) -> FloatArray:
    """Soft-finger epsilon_L1 of each closed draw: one batched call per contact count."""
    out = np.zeros(len(closed))
    counts = np.array([len(cp) for cp, _, _ in closed], dtype=int)
    for c in np.unique(counts):
        idx = np.flatnonzero(counts == c)
        out[idx] = epsilon_l1_batch(
            np.stack([closed[i][0] for i in idx]), np.stack([closed[i][1] for i in idx]),
            mesh.center_of_mass, 1.0 / mesh.rho, friction=np.array([closed[i][2] for i in idx]),
            contact_model=params.contact_model, torsion=params.torsion,
        )
    return out


def _draw_epsilons_one_by_one(mesh: Mesh, closed: list[tuple[FloatArray, FloatArray, float]],
                              params: SolveParams) -> FloatArray:
    """The plain reference of :func:`_draw_epsilons`: one quality call per draw."""
    return np.array([
        grasp_quality(cp, cn, mesh.center_of_mass, 1.0 / mesh.rho, friction=mu, linf=False,
                      contact_model=params.contact_model, torsion=params.torsion).epsilon_l1
        for cp, cn, mu in closed
    ], dtype=np.float64)


def _widest_opening(g: ParallelJawGripper, col: MeshCollider, final: np.ndarray, w: float,
                    opening: float, params: SolveParams) -> float:
    """The widest pre-grasp opening of ``params.wide_openings`` (within the stroke) whose
    sweeps are free; ``opening`` when none is wider and free."""
    for margin in sorted(params.wide_openings, reverse=True):
        wide = min(w + margin, g.stroke_max)
        if wide > opening + 1e-9 and _sweeps_free(g, col, final, w, wide, params):
            return float(wide)
    return float(opening)


_CAST_AHEAD_FIRST = 2
"""Candidates of an approach search whose pad rays are cast together the first time (then
twice as many each time, up to :data:`_CAST_AHEAD_MOST`); 0: each candidate's pad closing
casts its own rays (the plain reference the tests compare with)."""

_CAST_AHEAD_MOST = 16

_STAGES = ("pad_missed", "width_out_of_stroke", "no_collision_free_approach", "low_quality")


def close_gripper(
    gripper: ParallelJawGripper, mesh: Mesh, pose: np.ndarray,
    params: SolveParams = DEFAULT_PARAMS,
) -> GripperGrasp:
    """Execute a given parallel-jaw pose on ``mesh``: approach, close the pads, check.

    For a stored gripper grasp (a demo given as pose + width) and for the rigid baseline that
    re-uses a demo's pose on a new object: the pads close from the full stroke onto the material
    around the grasp centre; the contacts are where they touch. The same checks as
    :func:`solve_parallel_jaw` (approach/retreat sweep, closing sweep, quality) decide validity;
    the pose is re-centred between the pads.

    Parameters
    ----------
    gripper : ParallelJawGripper
    mesh : Mesh
    pose : (4, 4) float
        Grasp frame -> mesh frame.
    """
    t0 = time.perf_counter()
    pose = np.asarray(pose, dtype=np.float64)
    stage, found = _try_pose(gripper, collider(mesh), mesh, pose, (0.0, 0.0), params,
                             max(2.0 * params.clearance, 1e-3))
    if found is None:
        return _failed(gripper.name, "parallel_jaw", _STAGES[stage], "the given pose",
                       pose, t0)
    final, w, opening, cp, cn, _, eps = found
    return GripperGrasp(
        model=gripper.name, kind="parallel_jaw", pose=final, width=w, joints=None,
        pre_grasp=translate_along_approach(final, -params.standoff), pre_grasp_width=opening,
        approach=final[:3, 2].copy(), contacts=cp, normals=cn, epsilon=eps,
        contact_model=params.contact_model, failure=None, detail="the given pose",
        residual=0.0, diagnostics={"seconds": time.perf_counter() - t0},
    )


def _failed(g_name: str, kind: str, failure: str, detail: str, pose: np.ndarray | None,
            t0: float, **diag: object) -> GripperGrasp:
    pose = np.full((4, 4), np.nan) if pose is None else pose
    return GripperGrasp(
        model=g_name, kind=kind, pose=pose, width=None, joints=None,
        pre_grasp=np.full((4, 4), np.nan), pre_grasp_width=None,
        approach=pose[:3, 2].copy(), contacts=np.zeros((0, 3)), normals=np.zeros((0, 3)),
        epsilon=0.0, contact_model="soft", failure=failure, detail=detail,
        residual=float("inf"), diagnostics={"seconds": time.perf_counter() - t0, **diag},
    )


def solve_parallel_jaw(
    gripper: ParallelJawGripper,
    mesh: Mesh,
    positions: np.ndarray,
    normals: np.ndarray,
    approach_hint: np.ndarray | None = None,
    params: SolveParams = DEFAULT_PARAMS,
) -> GripperGrasp:
    """Pose and width of a parallel-jaw gripper for the contacts (see the module docstring).

    When no configuration encloses all the contacts (they span more than the stroke, or every
    approach collides), each contact in turn is tried as a *pinch*: closing along its normal
    onto the material it lies on (a cup's wall from the rim, a handle), nearest the hint first.
    The result's ``residual`` then says how far the other contacts are from the pads, and
    ``diagnostics["strategy"]`` is ``"pinch"`` (``"enclose"`` otherwise).

    Parameters
    ----------
    gripper : ParallelJawGripper
    mesh : Mesh
    positions, normals : (c, 3) float
        Target contacts and their outward normals.
    approach_hint : (3,) float, optional
        Unit preferred approach.
    params : SolveParams
    """
    t0 = time.perf_counter()
    name, kind = gripper.name, "parallel_jaw"
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    if len(p) < 2:
        return _failed(name, kind, "too_few_contacts", f"{len(p)} contact(s); a pinch needs 2",
                       None, t0)
    axis, score = closing_axis(p, n)
    if score <= 0:
        return _failed(name, kind, "no_opposing_contacts",
                       "no closing axis puts contacts on both pads", None, t0)
    side = n @ axis > 0
    centre = p.mean(axis=0)
    x = (p - centre) @ axis
    x_right, x_left = float(x[side].max()), float(x[~side].min())
    width = x_right - x_left
    origin = centre + axis * (x_right + x_left) / 2.0
    first: GripperGrasp
    if width > gripper.stroke_max or width < gripper.stroke_min:
        first = _failed(name, kind, "width_out_of_stroke",
                        f"contacts {width * 1e3:.1f} mm apart; {gripper.name} opens "
                        f"{gripper.stroke_min * 1e3:.0f}-{gripper.stroke_max * 1e3:.0f} mm",
                        frame_from_axes(axis, default_approach(axis, origin, mesh), origin),
                        t0)
    else:
        half = width / 2.0
        first = _search(gripper, mesh, p, n, axis, origin, (-half, half), width, approach_hint,
                        params, t0, "enclose")
        if first.valid and not _wants_alternatives(first, params):
            return first
    # with select="robust", an enclosing configuration that is not firm (robust_score below
    # robust_enough, e.g. too little pre-grasp margin: a body near the stroke limit) is
    # replaced only by a firm pinch at a contact (a cup's lip pinched across its wall);
    # without an enclosing one, the first valid pinch unless a later one is firm
    best = first if first.valid else None
    # fall back: pinch at one contact, along its normal (the contact on the left pad)
    # contacts whose normal is square to the hint first (a pinch closes across the approach)
    order = np.argsort(np.abs(n @ approach_hint), kind="stable") if approach_hint is not None \
        else np.arange(len(p))
    tried = int(first.diagnostics.get("approaches_tried", 0))
    ref = approach_hint if approach_hint is not None else np.array([0.0, 0.0, -1.0])
    for i in order[:_PINCH_CONTACTS]:
        # close across the approach: the normal's part square to it (a rim contact's normal
        # points up and out; the wall pinch closes horizontally)
        across = n[i] - (n[i] @ ref) * ref
        pinch_axis = -across / np.linalg.norm(across) if np.linalg.norm(across) > 0.2 else -n[i]
        found = _search(gripper, mesh, p, n, pinch_axis, p[i], (0.0, 0.0), 0.0, approach_hint,
                        params, t0, "pinch")
        tried += int(found.diagnostics.get("approaches_tried", 0))
        if found.valid:
            found.diagnostics["approaches_tried"] = tried
            if best is None or not _wants_alternatives(found, params):
                best = found
            if not _wants_alternatives(best, params):
                return _finish(best, tried, t0)
    if best is not None:  # the slide stage stays the last resort (nothing valid above)
        return _finish(best, tried, t0)
    # slide: pinch at surface points near the contacts (a cup's wall nearer the rim, a
    # handle's straighter part), within params.slide, the nearest ring first
    # (every third approach direction: the slid pinches are many, and a near miss at one
    # point is tried again at the next)
    coarse = replace(params, approach_steps=max(1, params.approach_steps // 3))
    slides = _slide_targets(mesh, p, n, order[:_PINCH_CONTACTS], ref, params)
    for i, q, nq, slid in slides:
        pinch_axis = pinch_axes(nq, ref)[0]
        found = _search(gripper, mesh, p, n, pinch_axis, q, (0.0, 0.0), 0.0, approach_hint,
                        coarse, t0, "slide")
        tried += int(found.diagnostics.get("approaches_tried", 0))
        if found.valid:
            found.diagnostics.update(approaches_tried=tried, slid=slid, slid_from=int(i))
            return replace(found, detail=f"{found.detail}; slid {slid * 1e3:.1f} mm from "
                                         f"contact {int(i)}")
    # last resorts, searched only when nothing above is valid (so every configuration found
    # above is unchanged): the pinches at the contacts and the slid ones closing along a
    # tilted normal, then the slid pinches at the approach directions between the coarse ones
    for strategy, i, q, pinch_axis, sp, skip, moved in _last_resorts(
            p, n, order[:_PINCH_CONTACTS], slides, ref, params, coarse):
        found = _search(gripper, mesh, p, n, pinch_axis, q, (0.0, 0.0), 0.0, approach_hint,
                        sp, t0, strategy, skip_every=skip)
        tried += int(found.diagnostics.get("approaches_tried", 0))
        if found.valid:
            found.diagnostics["approaches_tried"] = tried
            if moved is None:
                return _finish(found, tried, t0)
            found.diagnostics.update(slid=moved, slid_from=int(i))
            return replace(found, detail=f"{found.detail}; slid {moved * 1e3:.1f} mm from "
                                         f"contact {int(i)}")
    first.diagnostics["approaches_tried"] = tried
    first.diagnostics["seconds"] = time.perf_counter() - t0
    return first


PINCH_TILT = 1e-3
"""``1 - cos`` of the smallest angle (2.6 degrees) between a contact's normal and the closing
axis square to the approach for which a pinch at it also closes along the normal
(:func:`pinch_axes`)."""


def pinch_axes(normal: np.ndarray, ref: np.ndarray) -> list[FloatArray]:
    """The closing axes of a pinch at a contact of outward unit ``normal``, in the order tried.

    First the normal's part square to the approach ``ref``, reversed (the contact on the left
    pad): a wall pinched across from the rim closes horizontally for a top-down approach. When
    that part is shorter than 0.2 (the normal nearly along the approach), the reversed normal
    alone. Otherwise, when the normal tilts from the first axis by more than
    :data:`PINCH_TILT`, the reversed normal second: on a tapered wall (a glass's bowl, a
    cone) two flat pads closing square to the approach touch it at opposite pad edges, on a
    line the friction cones do not contain (epsilon 0); pads parallel to the wall hold it.
    """
    nn = np.asarray(normal, dtype=np.float64)
    across = nn - (nn @ ref) * ref
    if np.linalg.norm(across) <= 0.2:
        return [-nn]
    first = -across / np.linalg.norm(across)
    if first @ -nn < 1.0 - PINCH_TILT:
        return [first, -nn]
    return [first]


def _last_resorts(p: np.ndarray, n: np.ndarray, contacts: np.ndarray,
                  slides: list[tuple[int, FloatArray, FloatArray, float]], ref: np.ndarray,
                  params: SolveParams, coarse: SolveParams
                  ) -> list[tuple[str, int, FloatArray, FloatArray, SolveParams, int,
                                  float | None]]:
    """The searches :func:`solve_parallel_jaw` makes when no enclose, pinch or slid pinch is
    valid: ``(strategy, contact, point, closing axis, params, skip_every, slid)`` in order.

    1. the pinch at each contact closing along its normal, where that is a second axis
       (:func:`pinch_axes`: a tapered wall);
    2. the slid pinches likewise (on the slide stage's coarse approach grid);
    3. every slid pinch, along each of its axes, at the approach directions the coarse grid
       skipped (``skip_every`` 3: every direction but every third; a wall reachable only
       between two coarse directions).
    """
    out: list[tuple[str, int, FloatArray, FloatArray, SolveParams, int, float | None]] = []
    for i in contacts:
        axes = pinch_axes(n[i], ref)
        if len(axes) > 1:
            out.append(("pinch", int(i), p[i], axes[1], params, 0, None))
    for i, q, nq, slid in slides:
        axes = pinch_axes(nq, ref)
        if len(axes) > 1:
            out.append(("slide", i, q, axes[1], coarse, 0, slid))
    if coarse.approach_steps < params.approach_steps:
        for i, q, nq, slid in slides:
            for ax in pinch_axes(nq, ref):
                out.append(("slide", i, q, ax, params, 3, slid))
    return out


def _slide_targets(mesh: Mesh, p: np.ndarray, n: np.ndarray, contacts: np.ndarray,
                   ref: np.ndarray, params: SolveParams
                   ) -> list[tuple[int, FloatArray, FloatArray, float]]:
    """(contact index, point, normal, distance) of surface points to pinch near the contacts.

    For each contact, ``params.slide_points`` directions in its tangent plane, the first
    towards the palm's side (``-ref`` projected: up a wall towards the rim for a top-down
    approach), the others evenly turned about the normal; the points ``params.slide / 2`` and
    ``params.slide`` along them are projected onto the surface (closest points, with their
    faces' normals). Nearer points first (all contacts' half-slide ring, then the full one);
    independent of the mesh's tessellation.
    """
    if params.slide <= 0 or params.slide_points == 0 or len(contacts) == 0:
        return []
    k = int(params.slide_points)
    rows: list[tuple[int, FloatArray, float]] = []
    for i in contacts:
        ni = n[i]
        up = -ref - (-ref @ ni) * ni
        if np.linalg.norm(up) < 1e-6:  # the normal along the approach: any tangent
            up = np.cross(ni, np.eye(3)[int(np.argmin(np.abs(ni)))])
        up = up / np.linalg.norm(up)
        side = np.cross(ni, up)
        ang = 2.0 * np.pi * np.arange(k) / k
        dirs = np.cos(ang)[:, None] * up + np.sin(ang)[:, None] * side
        for frac in (0.5, 1.0):
            for d in dirs:
                rows.append((int(i), p[i] + frac * params.slide * d, frac))
    rows.sort(key=lambda t: t[2])  # the half ring of every contact first (stable: by contact)
    cp = mesh.closest_points(np.array([q for _, q, _ in rows]))
    out = []
    for (i, _, _), q, nq in zip(rows, cp.position, cp.normal, strict=True):
        out.append((i, np.asarray(q), np.asarray(nq), float(np.linalg.norm(q - p[i]))))
    return out


_PINCH_CONTACTS = 3
"""Contacts tried as a single pinch when no configuration encloses them all."""


def pre_grasp_margin(gripper: ParallelJawGripper, width: float, opening: float) -> float:
    """``min(opening, stroke_max) - width``: how much wider than the grasp the jaw is open at
    the pre-grasp (both pads together)."""
    return float(min(opening, gripper.stroke_max) - width)


def robust_score(robustness_score: float, margin: float, params: SolveParams) -> float:
    """The selection score of a configuration: its :func:`robustness` score, discounted when
    the pre-grasp margin is below twice the pose error (``2 * params.robust_translation``, one
    error bound a pad) by the share of that it covers, ``margin / (2 * robust_translation)``.

    Why: :func:`robustness` tests the approach geometrically on the exact mesh and lets a pad
    graze within ``clearance``; in a trial a pad that grazes the floating object (or its convex
    parts, which bulge past the mesh) pushes it away. A jaw opened only a few millimetres
    wider than the grasp (a body near the stroke limit: 0.5-4.5 mm a pad on a 100 mm jaw) is
    then struck by part of the pose errors the score counted as free; the discount is the
    share of one pad's error range its margin does not cover, bounded below by 0. With no pose
    error (``robust_translation = 0``) the score is the robustness score.
    """
    need = 2.0 * params.robust_translation
    if need <= 0 or margin >= need:
        return float(robustness_score)
    return float(robustness_score) * max(0.0, margin) / need


def _score(g: GripperGrasp) -> float:
    """The selection score of a valid configuration (:func:`robust_score`)."""
    d = g.diagnostics
    return float(d.get("score", d.get("robustness", 1.0)))


def _wants_alternatives(g: GripperGrasp, params: SolveParams) -> bool:
    """With ``select="robust"``: ``g`` is not firm (:func:`robust_score` below
    ``robust_enough``), so the pinches at the contacts are searched for a firm one."""
    return params.select == "robust" and _score(g) < params.robust_enough


def _finish(g: GripperGrasp, tried: int, t0: float) -> GripperGrasp:
    g.diagnostics["approaches_tried"] = tried
    g.diagnostics["seconds"] = time.perf_counter() - t0
    return g


def _search(gripper: ParallelJawGripper, mesh: Mesh, p: np.ndarray, n: np.ndarray,
            axis: np.ndarray, origin: np.ndarray, target: tuple[float, float], width: float,
            approach_hint: np.ndarray | None, params: SolveParams, t0: float,
            strategy: str, skip_every: int = 0) -> GripperGrasp:
    """The approach search about ``axis`` (stages a-d of the module docstring).

    ``skip_every`` > 1 leaves out every ``skip_every``-th direction of the search order's
    angle steps (0, +-``skip_every``, ...): those of a grid ``skip_every`` times coarser,
    already searched.
    """
    name, kind = gripper.name, "parallel_jaw"
    z0 = approach_hint if approach_hint is not None and abs(approach_hint @ axis) < 0.999 else \
        default_approach(axis, origin, mesh)
    col = collider(mesh)
    approaches = approach_candidates(axis, z0, params.approach_steps)
    if skip_every > 1:
        approaches = approaches[approach_steps_order(params.approach_steps) % skip_every != 0]
    backs = np.asarray(params.depth_offsets) * gripper.pad_height
    shift = max(gripper.stroke_max / 2.0 - width / 2.0, 0.0)
    blocked = _palm_prefilter(gripper, mesh, origin, axis, approaches, backs, shift,
                              params.standoff, params.clearance)
    stages = _STAGES
    counts = dict.fromkeys(stages, 0)
    furthest: tuple[int, np.ndarray] | None = None
    tried = 0
    tol = max(2.0 * params.clearance, 1e-3)
    side = n @ axis > 0
    evaluated = False
    n_blocked = 0  # by the palm prefilter or the palm core (collide whatever the pads find)
    valid: list[GripperGrasp] = []

    def reached(stage: int, pose: np.ndarray) -> None:
        nonlocal furthest
        counts[stages[stage]] += 1
        if furthest is None or furthest[0] < stage:
            furthest = (stage, pose)

    # the pads' rays of the candidates not blocked by the prefilter are cast ahead, several
    # candidates' in one MeshCollider.raycast_groups call (the same hits as one cast each;
    # all run along the closing axis): the next ``ahead`` of them when a candidate's cast is
    # needed, doubling up to _CAST_AHEAD_MOST (a search that stops early wastes few casts)
    open_ = [(ai, di) for ai in range(len(approaches)) for di in range(len(backs))
             if not blocked[ai, di]]
    casts: dict[tuple[int, int], tuple[FloatArray, IntArray]] = {}
    ahead, nxt = _CAST_AHEAD_FIRST, 0
    reach = gripper.stroke_max + gripper.finger_thickness

    def cast_of(key: tuple[int, int], pose: np.ndarray) -> tuple[FloatArray, IntArray]:
        nonlocal ahead, nxt
        if key not in casts:
            while open_[nxt] != key:  # (candidates skipped by the palm core: never cast)
                nxt += 1
            keys = open_[nxt:nxt + ahead]
            nxt += len(keys)
            ahead = min(2 * ahead, _CAST_AHEAD_MOST)
            poses = [frame_from_axes(axis, approaches[a], origin - approaches[a] * backs[d])
                     for a, d in keys]
            found = col.raycast_groups(
                [_pad_ray_starts(gripper, q, params.pad_rays) for q in poses], pose[:3, 0],
                2.0 * reach)
            casts.update(zip(keys, found, strict=True))
        return casts.pop(key)

    for ai, z in enumerate(approaches):
        for di, back in enumerate(backs):
            tried += 1
            pose = frame_from_axes(axis, z, origin - z * back)
            if blocked[ai, di] or _palm_core_collides(gripper, col, pose, shift + tol,
                                                       params):
                n_blocked += 1
                reached(2, pose)
                continue
            evaluated = True
            stage, found = _try_pose(gripper, col, mesh, pose, target, params, tol,
                                     cast_of((ai, di), pose) if _CAST_AHEAD_FIRST else None)
            if found is None:
                reached(stage, pose)
                continue
            final, w, opening, cp, cn, pad, eps = found
            d = np.linalg.norm(p[:, None, :] - cp[None, :, :], axis=2)
            d[pad[None, :] != side[:, None].astype(int)] = np.inf
            residual = float(d.min(axis=1).max())
            diag: dict[str, object] = {"approaches_tried": tried, "strategy": strategy}
            if params.select == "robust":
                opening = _widest_opening(gripper, col, final, w, opening, params)
                rob = robustness(gripper, mesh, final, opening, params, col)
                diag["robustness"] = rob.score
                diag["approach_free"] = rob.approach_free
                diag["margin"] = pre_grasp_margin(gripper, w, opening)
                diag["score"] = robust_score(rob.score, diag["margin"], params)
            grasp = GripperGrasp(
                model=name, kind=kind, pose=final, width=float(w), joints=None,
                pre_grasp=translate_along_approach(final, -params.standoff),
                pre_grasp_width=float(opening), approach=final[:3, 2].copy(),
                contacts=cp, normals=cn, epsilon=eps,
                contact_model=params.contact_model, failure=None,
                detail=f"{strategy}: approach "
                       f"{np.degrees(np.arccos(np.clip(z @ z0, -1, 1))):.0f} deg "
                       f"from the {'hint' if approach_hint is not None else 'default'}",
                residual=residual,
                diagnostics={"seconds": time.perf_counter() - t0, **diag, **counts},
            )
            if params.select == "first":
                return grasp
            valid.append(grasp)
            if len(valid) >= params.select_candidates or \
                    diag["robustness"] >= params.robust_enough:
                break
        if valid and (len(valid) >= params.select_candidates
                      or valid[-1].diagnostics["robustness"] >= params.robust_enough):
            break
    if valid:
        # the last one scored when robust enough (the first that is), else the most robust;
        # among equals the nearest the hint (the search order). The pre-grasp margin is not
        # part of this choice: about one closing axis the width, and so the margin, is nearly
        # the same for every approach; it decides between strategies (solve_parallel_jaw).
        best = max(range(len(valid)), key=lambda i: (valid[i].diagnostics["robustness"], -i))
        if valid[-1].diagnostics["robustness"] >= params.robust_enough:
            best = len(valid) - 1
        out = valid[best]
        out.diagnostics.update(seconds=time.perf_counter() - t0, approaches_tried=tried,
                               candidates_scored=len(valid), select="robust")
        return out
    assert furthest is not None
    stage, pose = furthest
    if not evaluated and counts["width_out_of_stroke"] == 0:
        stage = 2  # every approach blocked by the palm prefilter
    elif counts["width_out_of_stroke"] and not (counts["no_collision_free_approach"]
                                                - n_blocked or counts["low_quality"]):
        stage = 1  # nothing got past the width check: the object is wider than the stroke here
    return _failed(name, kind, stages[stage], f"{strategy}, {tried} approaches: {counts}", pose,
                   t0, approaches_tried=tried, strategy=strategy, **counts)
