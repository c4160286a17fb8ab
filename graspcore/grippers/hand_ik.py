"""Three-finger hand: fingertip inverse kinematics to the contacts (damped least squares).

Unknowns: the hand pose (6: a rotation vector and a translation, composed on the right of the
current pose) and the 7 joints (:data:`graspcore.grippers.hand.JOINT_NAMES`). Residuals, for
each finger assigned to a contact:

* fingertip position minus contact (m), 3 per finger;
* ``w_cone`` times how far the fingertip's push direction falls outside the friction cone about
  the inward normal (in cosine; 0 inside the cone), 1 per finger; the fingertip is rounded, so
  it can push anywhere on the arc from its pad's direction to its distal link's direction;
* ``w_palm`` times how far the object's nearest point in front of the palm face falls short of
  ``clearance`` (the collision penalty: the palm stays off the object).

Each step solves ``(J^T J + damping^2 I) dx = -J^T r`` with a forward-difference Jacobian, then
clips the joints to their limits (projected DLS). All seeded starts run in lock step, vectorised
over starts and Jacobian columns (the forward kinematics is vectorised).

Assignment: the thumb takes the contact whose normal opposes the others' mean best (all three
choices are tried, best first); the two fingers take the other two, f1 the one on the -y side.
With more than three contacts the three of highest hard-contact quality are used; with two, both
fingers reach for the second contact (side by side, the spread closing them together).

Starts (``SolveParams.ik_starts``, seeded by ``SolveParams.seed``): approach directions about the
closing axis, 30 degrees apart, nearest the hint first (the first converged one in that order
wins), palm backed off so the contacts sit at the reach of a
half-closed hand, with jittered joints. A converged start (max fingertip error
``<= ik_tolerance``) is kept when its exact collision check passes (palm and links against the
mesh, the distal links shortened at the tip so that touching the contact is not a collision, and
the palm's straight retreat along -z); the failure is ``ik_residual`` (no start converged, the
smallest residual reported) or ``ik_collision`` (converged only in collision).
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from graspcore.grippers.approach import SolveParams, approach_candidates, default_approach
from graspcore.grippers.collision import MeshCollider, collider
from graspcore.grippers.frames import Box, frame_from_axes, translate_along_approach
from graspcore.grippers.hand import ThreeFingerHand
from graspcore.grippers.result import GripperGrasp
from graspcore.mesh import Mesh
from graspcore.quality import grasp_quality
from graspcore.typed import FloatArray

W_CONE = 0.05
"""Weight (m) of the friction-cone residual: how far (in cosine) each pad's push direction falls
outside the contact's friction cone about the inward normal; zero inside the cone."""
W_PALM = 2.0
"""Weight of the palm clearance residual."""
DAMPING = 0.01
FD_STEP = 1e-6
TIP_CLEARANCE = 0.012
"""Length (m) cut from each distal link box at its tip for the collision check."""


def _rodrigues(w: np.ndarray) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``w (..., 3)``."""
    theta = np.linalg.norm(w, axis=-1, keepdims=True)
    small = theta < 1e-12
    k = np.where(small, 0.0, w / np.where(small, 1.0, theta))
    kx = np.zeros(w.shape[:-1] + (3, 3))
    kx[..., 0, 1], kx[..., 0, 2] = -k[..., 2], k[..., 1]
    kx[..., 1, 0], kx[..., 1, 2] = k[..., 2], -k[..., 0]
    kx[..., 2, 0], kx[..., 2, 1] = -k[..., 1], k[..., 0]
    s, c = np.sin(theta)[..., None], np.cos(theta)[..., None]
    return np.eye(3) + s * kx + (1 - c) * (kx @ kx)


def _assignments(p: np.ndarray, n: np.ndarray) -> list[tuple[int, int, int]]:
    """(thumb, finger, finger) index triples, best-opposed thumb first."""
    c = len(p)
    if c == 2:
        return [(0, 1, 1), (1, 0, 0)]
    triples = []
    for t in range(c):
        rest = [i for i in range(c) if i != t]
        for f1, f2 in itertools.combinations(rest, 2):
            others = n[[f1, f2]].mean(axis=0)
            triples.append((float(n[t] @ others), (t, f1, f2)))
    triples.sort(key=lambda x: x[0])  # most negative: the thumb opposes the fingers best
    return [t for _, t in triples]


def _subset(p: np.ndarray, n: np.ndarray, mesh: Mesh) -> list[int]:
    """The three contacts of highest hard quality (all of them when there are at most three)."""
    if len(p) <= 3:
        return list(range(len(p)))
    best, keep = -1.0, [0, 1, 2]
    for idx in itertools.combinations(range(len(p)), 3):
        q = grasp_quality(p[list(idx)], n[list(idx)], mesh.center_of_mass, 1.0 / mesh.rho,
                          linf=False).epsilon_l1
        if q > best:
            best, keep = q, list(idx)
    return keep


class _Problem:
    """Residuals of many starts at once; start ``s`` reaches for ``targets[s]``."""

    def __init__(self, hand: ThreeFingerHand, targets: np.ndarray, normals: np.ndarray,
                 probe: np.ndarray, clearance: float, friction: float) -> None:
        self.hand = hand
        self.cos_cone = 1.0 / np.sqrt(1.0 + friction**2)
        self.targets = targets  # (s, 3, 3): f1, f2, thumb
        self.normals = normals  # (s, 3, 3) outward
        self.probe = probe  # (v, 3) object points for the palm penalty
        self.clearance = clearance
        px, py, _ = hand.palm_size
        self.half = np.array([px / 2, py / 2])

    def residual(self, base: np.ndarray, x: np.ndarray) -> FloatArray:
        """Residuals ``(s, e, 13)`` at ``x (s, e, 13)`` = (rotation vector, translation,
        joints) composed on the right of ``base (s, e, 4, 4)``."""
        rot = base[..., :3, :3] @ _rodrigues(x[..., :3])
        org = base[..., :3, 3] + np.einsum("...ij,...j->...i", base[..., :3, :3], x[..., 3:6])
        k = self.hand.forward(x[..., 6:])
        tips = np.einsum("...ij,...fj->...fi", rot, k["tip"]) + org[..., None, :]
        pads = np.einsum("...ij,...fj->...fi", rot, k["pad_normal"])
        lead = x.shape[:-1]
        r_pos = (tips - self.targets[:, None]).reshape(lead + (9,))
        # the fingertip is rounded: it can push anywhere on the arc from its pad direction to
        # the distal link's own direction; compare the inward normal with the nearest of those
        dist = np.einsum("...ij,...fj->...fi", rot, k["distal_dir"])
        u = -self.normals[:, None]
        a, b = np.einsum("...fi,...fi->...f", u, pads), np.einsum("...fi,...fi->...f", u, dist)
        phi = np.clip(np.arctan2(b, a), 0.0, np.pi / 2)
        push = np.cos(phi) * a + np.sin(phi) * b  # cosine between -n and the nearest push
        r_cone = W_CONE * np.maximum(0.0, self.cos_cone - push)
        local = np.matmul(self.probe - org[..., None, :], rot)
        inside = (np.abs(local[..., 0]) <= self.half[0]) & (np.abs(local[..., 1]) <= self.half[1])
        front = np.where(inside, local[..., 2], np.inf).min(axis=-1)
        r_palm = W_PALM * np.maximum(0.0, self.clearance - np.minimum(front, 1.0))
        return np.concatenate([r_pos, r_cone, r_palm[..., None]], axis=-1)


def _dls(problem: _Problem, pose: np.ndarray, q: np.ndarray, iterations: int,
         hand: ThreeFingerHand) -> tuple[FloatArray, FloatArray]:
    """``iterations`` damped-least-squares steps from poses ``(s, 4, 4)`` and joints ``(s, 7)``;
    returns the new poses and joints."""
    s = len(pose)
    pose = pose.copy()
    q = q.copy()
    eye = np.eye(13)
    for _ in range(iterations):
        x0 = np.concatenate([np.zeros((s, 6)), q], axis=1)
        xs = np.repeat(x0[:, None, :], 14, axis=1)
        xs[:, 1:, :] += FD_STEP * eye[None]
        r = problem.residual(np.repeat(pose[:, None], 14, axis=1), xs)  # (s, 14, m)
        r0 = r[:, 0]
        jac = (r[:, 1:] - r0[:, None]).transpose(0, 2, 1) / FD_STEP  # (s, m, 13)
        jtj = np.einsum("smi,smj->sij", jac, jac) + DAMPING**2 * eye
        step = -np.linalg.solve(jtj, np.einsum("smi,sm->si", jac, r0)[..., None])[..., 0]
        # limit the step: 0.2 rad, 2 cm
        step[:, :3] = np.clip(step[:, :3], -0.2, 0.2)
        step[:, 3:6] = np.clip(step[:, 3:6], -0.02, 0.02)
        step[:, 6:] = np.clip(step[:, 6:], -0.3, 0.3)
        rot = pose[:, :3, :3] @ _rodrigues(step[:, :3])
        pose[:, :3, 3] = pose[:, :3, 3] + np.einsum("sij,sj->si", pose[:, :3, :3], step[:, 3:6])
        pose[:, :3, :3] = rot
        q = hand.clip(q + step[:, 6:])
    return pose, q


def _failed(hand: ThreeFingerHand, failure: str, detail: str, pose: np.ndarray | None,
            joints: np.ndarray | None, residual: float, t0: float, **diag: object
            ) -> GripperGrasp:
    pose = np.full((4, 4), np.nan) if pose is None else pose
    return GripperGrasp(
        model=hand.name, kind="three_finger", pose=pose, width=None, joints=joints,
        pre_grasp=np.full((4, 4), np.nan), pre_grasp_width=None, approach=pose[:3, 2].copy(),
        contacts=np.zeros((0, 3)), normals=np.zeros((0, 3)), epsilon=0.0, contact_model="soft",
        failure=failure, detail=detail, residual=residual,
        diagnostics={"seconds": time.perf_counter() - t0, **diag},
    )


def solve_hand(
    hand: ThreeFingerHand,
    mesh: Mesh,
    positions: np.ndarray,
    normals: np.ndarray,
    approach_hint: np.ndarray | None = None,
    params: SolveParams | None = None,
) -> GripperGrasp:
    """Pose and joints of a three-finger hand whose fingertips reach the contacts.

    Parameters
    ----------
    hand : ThreeFingerHand
    mesh : Mesh
    positions, normals : (c, 3) float
        Target contacts (2 or more) and outward normals.
    approach_hint : (3,) float, optional
        Unit preferred approach (palm into the object).
    params : SolveParams
    """
    params = params or SolveParams()
    t0 = time.perf_counter()
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    if len(p) < 2:
        return _failed(hand, "too_few_contacts", f"{len(p)} contact(s); a hand grasp needs 2",
                       None, None, float("inf"), t0)
    keep = _subset(p, n, mesh)
    ps, ns = p[keep], n[keep]
    rng = np.random.default_rng(params.seed)
    col = collider(mesh)
    verts = np.asarray(mesh.vertices)
    probe = verts[rng.choice(len(verts), size=min(200, len(verts)), replace=False)]
    q_mid = np.array([0.3, 0.9, 0.3, 0.9, 0.3, 0.9, 0.3])
    reach = float(hand.fingertips(q_mid)[:, 2].mean())
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    collided: tuple[float, np.ndarray, np.ndarray] | None = None
    tried = 0
    for thumb, f1, f2 in _assignments(ps, ns)[:3]:
        fingers = ps[[f1, f2]]
        closing = fingers.mean(axis=0) - ps[thumb]
        if np.linalg.norm(closing) < 1e-9:
            continue
        axis = closing / np.linalg.norm(closing)
        centre = (fingers.mean(axis=0) + ps[thumb]) / 2.0
        z0 = approach_hint if approach_hint is not None and abs(approach_hint @ axis) < 0.999 \
            else default_approach(axis, centre, mesh)
        zs = approach_candidates(axis, z0, max(12, params.ik_starts))[: params.ik_starts]
        bases = np.stack([frame_from_axes(axis, z, centre - reach * z) for z in zs])
        # f1 is the finger on the -y side of the hand frame
        y = bases[:, :3, 1]
        swap = (fingers[0] - fingers[1]) @ y.T > 0  # finger 0 on +y: swap for those bases
        targets = np.where(swap[:, None, None], fingers[[1, 0]][None], fingers[None])
        tnorm = np.where(swap[:, None, None], ns[[f2, f1]][None], ns[[f1, f2]][None])
        joints = hand.clip(q_mid + rng.normal(scale=0.1, size=(len(zs), 7)))
        tgt = np.concatenate([targets, np.broadcast_to(ps[thumb], (len(zs), 1, 3))], axis=1)
        nrm = np.concatenate([tnorm, np.broadcast_to(ns[thumb], (len(zs), 1, 3))], axis=1)
        problem = _Problem(hand, tgt, nrm, probe, params.clearance, hand.pad_friction)
        poses, qs = bases, joints
        tried += len(zs)
        checked = np.zeros(len(zs), dtype=bool)
        done = 0
        while done < params.ik_iterations:
            block = min(_BLOCK, params.ik_iterations - done)
            poses, qs = _dls(problem, poses, qs, block, hand)
            done += block
            tips = np.einsum("sij,sfj->sfi", poses[:, :3, :3], hand.forward(qs)["tip"]) \
                + poses[:, None, :3, 3]
            errs = np.linalg.norm(tips - tgt, axis=2).max(axis=1)
            for b in range(len(zs)):  # in order of preference: nearest the hint first
                err = float(errs[b])
                cand = (err, poses[b].copy(), qs[b].copy())
                if best is None or err < best[0]:
                    best = cand
                if err > params.ik_tolerance or checked[b]:
                    continue
                checked[b] = True
                if _hand_collides(hand, col, poses[b], qs[b], params):
                    if collided is None or err < collided[0]:
                        collided = cand
                    continue
                return _hand_result(hand, mesh, poses[b], qs[b], err, params, t0, tried,
                                    approach_hint)
    if collided is not None:
        err, pose, q = collided
        return _failed(hand, "ik_collision", f"fingertips reached the contacts only with the "
                       f"hand in collision ({tried} starts)", pose, q, err, t0,
                       approaches_tried=tried)
    assert best is not None
    err, pose, q = best
    return _failed(hand, "ik_residual", f"fingertips stay {err * 1e3:.1f} mm from the contacts "
                   f"(tolerance {params.ik_tolerance * 1e3:.1f} mm, {tried} starts)", pose, q,
                   err, t0, approaches_tried=tried)


_BLOCK = 10
"""DLS iterations between convergence checks (a converged, collision-free start ends the run)."""


def _hand_collides(hand: ThreeFingerHand, col: MeshCollider, pose: np.ndarray, q: np.ndarray,
                   params: SolveParams) -> bool:
    """Exact check: palm and links at the grasp, and the palm's retreat along -z."""
    boxes = hand.boxes(q, pose, tip_clearance=TIP_CLEARANCE)
    px, py, pz = hand.palm_size
    back = params.standoff
    palm_sweep = Box("palm_sweep", pose[:3, :3] @ np.array([0.0, 0.0, -(pz + back) / 2.0])
                     + pose[:3, 3], np.array([px / 2, py / 2, (pz + back) / 2.0]),
                     pose[:3, :3].copy())
    return any(col.collides(b, -params.clearance) for b in (*boxes, palm_sweep))


def _hand_result(hand: ThreeFingerHand, mesh: Mesh, pose: np.ndarray, q: np.ndarray,
                 err: float, params: SolveParams, t0: float, tried: int,
                 hint: np.ndarray | None) -> GripperGrasp:
    tips = hand.fingertips(q, pose)
    cp = mesh.closest_points(tips)
    contacts, normals = np.array(cp.position), np.array(cp.normal)
    qual = grasp_quality(contacts, normals, mesh.center_of_mass, 1.0 / mesh.rho,
                         friction=hand.pad_friction, linf=False,
                         contact_model=params.contact_model, torsion=params.torsion)
    open_q = q.copy()
    open_q[[1, 3, 5]] = np.maximum(q[[1, 3, 5]] - 0.4, hand.proximal_limits[0])
    open_q[[2, 4, 6]] = hand.distal_limits[0]
    return GripperGrasp(
        model=hand.name, kind="three_finger", pose=pose, width=None, joints=q,
        pre_grasp=translate_along_approach(pose, -params.standoff), pre_grasp_width=None,
        approach=pose[:3, 2].copy(), contacts=contacts, normals=normals,
        epsilon=qual.epsilon_l1, contact_model=params.contact_model, failure=None,
        detail="fingertips on the contacts" + (" (approach from the hint side)" if hint is not
                                                 None else ""),
        residual=err,
        diagnostics={"seconds": time.perf_counter() - t0, "approaches_tried": tried,
                     "pre_grasp_joints": open_q.tolist()},
    )


def close_hand(
    hand: ThreeFingerHand, mesh: Mesh, pose: np.ndarray, joints: np.ndarray,
    params: SolveParams | None = None, *, steps: int = 48, touch: float = 0.003,
) -> GripperGrasp:
    """Execute a given hand pose on ``mesh`` the GraspIt! way: open, then close each finger.

    Each finger starts opened (proximal joint 0.6 rad below ``joints``, distal at its given
    value) and closes its proximal joint in ``steps`` increments to the limit until its fingertip
    comes within ``touch`` of the surface (or passes into it). Valid when all three touch and the
    palm and links are collision-free (as in :func:`solve_hand`). For stored hand grasps and for
    the rigid baseline that re-uses a demo's hand pose on a new object.
    """
    params = params or SolveParams()
    t0 = time.perf_counter()
    pose = np.asarray(pose, dtype=np.float64)
    q = hand.clip(np.asarray(joints, dtype=np.float64).reshape(7))
    prox = [1, 3, 5]
    lo = np.maximum(q[prox] - 0.6, hand.proximal_limits[0])
    sweep = np.linspace(0.0, 1.0, steps)[:, None] * (hand.proximal_limits[1] - lo) + lo  # (s, 3)
    qs = np.repeat(q[None], steps, axis=0)
    qs[:, prox] = sweep
    tips = hand.fingertips(qs, pose)  # (s, 3 fingers, 3)
    cp = mesh.closest_points(tips.reshape(-1, 3))
    gap = np.asarray(cp.distance).reshape(steps, 3)
    side = np.einsum("ij,ij->i", tips.reshape(-1, 3) - cp.position, cp.normal).reshape(steps, 3)
    touched = (gap <= touch) | (side < 0)
    final = q.copy()
    for f in range(3):
        hits = np.flatnonzero(touched[:, f])
        if len(hits) == 0:
            return _failed(hand, "ik_residual", f"finger {f} closes without touching the object",
                           pose, q, float(gap[:, f].min()), t0)
        final[prox[f]] = sweep[hits[0], f]
    if _hand_collides(hand, collider(mesh), pose, final, params):
        return _failed(hand, "ik_collision", "the hand collides at the given pose", pose, final,
                       0.0, t0)
    tip = hand.fingertips(final, pose)
    near = mesh.closest_points(tip)
    err = float(np.asarray(near.distance).max())
    return _hand_result(hand, mesh, pose, final, err, params, t0, 1, None)
