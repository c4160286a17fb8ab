"""Standing a new mesh up before adaptation: the ``upright`` option (DESIGN.md section 3).

The correspondence's potentials assume +z up (thesis ch. 6), so a mesh that arrives lying down
is rotated first and the results are reported back in its own frame.

* ``"as_is"`` (the default): the mesh already stands upright; the identity.
* ``"pca"``: :func:`align_upright`, the principal axis of rotational symmetry to +z, the
  heavier end (or the flat base) down.
* ``"auto"``: :func:`auto_upright`, the rotation that brings the mesh into a reference's frame
  (the best candidate demo, which stands +z up) by :func:`graspcore.alignment.align`; the
  alignment (rotation, confidence, symmetry) is reported. An ambiguous alignment (a goblet
  fits a plain glass about as well upside down) consults the next candidates
  (:func:`consensus_upright`). The default of ``POST /adapt`` and ``graspdb adapt``, not of
  :class:`~graspcore.pipeline.AdaptParams` (bench/results/real_input.md).

:func:`stand_upright` dispatches on the mode; a new mode goes there and into
:data:`UPRIGHT_MODES`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from graspcore.alignment import Alignment, AlignParams, align, aligned_mesh
from graspcore.errors import invalid_parameter
from graspcore.mesh import Mesh
from graspcore.typed import FloatArray, readonly

UPRIGHT_MODES = ("as_is", "pca", "auto")
"""Values of the ``upright`` option."""

CONSULT_CONFIDENCE = 0.2
"""Below this confidence of the alignment to the first candidate, ``auto`` aligns to the next
candidates too and lets them vote on the up axis (:func:`consensus_upright`)."""

CONSULT_REFERENCES = 3
"""Most references (the first candidate included) :func:`consensus_upright` aligns to."""

UP_AGREEMENT_DEG = 20.0
"""Up axes within this angle agree in :func:`consensus_upright`'s vote."""

LOW_ALIGNMENT_CONFIDENCE = 0.05
"""Below this confidence an ``auto`` alignment is reported with a warning
(:func:`alignment_warning`): another pose fits nearly as well. Compared with
:attr:`~graspcore.alignment.Alignment.up_confidence` (another way up: a goblet either way up)
and, when the up axis is sure, with :attr:`~graspcore.alignment.Alignment.confidence` (only the
turn about the up axis: a mug's handle direction)."""


def alignment_warning(alignment: Alignment, *,
                      below: float = LOW_ALIGNMENT_CONFIDENCE) -> str | None:
    """The warning an ``upright="auto"`` result carries for ``alignment``, or None.

    Two doubts are told apart, because only one of them matters: when the *up axis* is in
    doubt (:attr:`~graspcore.alignment.Alignment.up_confidence` below ``below``: a pose
    standing the object another way up, upside down or on its side, fits nearly as well) the
    grasp may be adapted on a wrongly stood object, and the warning says to check the pose.
    When the up axis is sure but the whole rotation is not
    (:attr:`~graspcore.alignment.Alignment.confidence` below ``below``: a mug whose handle
    direction is uncertain), only the turn about the up axis is ambiguous, which the
    correspondence does not depend on; the warning says so instead of suggesting the object
    may be upside down.
    """
    if alignment.up_confidence < below:
        return (f"upright=auto: low confidence in the up axis {alignment.up_confidence:.3f} "
                f"(standing the object another way up, e.g. upside down or on its side, fits "
                f"nearly as well); check the pose or pass upright=as_is")
    if alignment.confidence < below:
        return (f"upright=auto: the up axis is sure (up confidence "
                f"{alignment.up_confidence:.3f}) but the turn about it is not (confidence "
                f"{alignment.confidence:.3f}: another direction of e.g. a handle fits nearly "
                f"as well); the correspondence does not depend on that turn")
    return None


def stand_upright(mesh: Mesh, mode: str, *, reference: Mesh | None = None
                  ) -> tuple[Mesh, FloatArray]:
    """``mesh`` stood up by ``mode``, with the transform applied.

    Parameters
    ----------
    mesh : Mesh
    mode : {"as_is", "pca", "auto"}
    reference : Mesh, optional
        The upright object whose frame ``auto`` aligns to (required for ``auto``; use
        :func:`auto_upright` to get the alignment's diagnostics too).

    Returns
    -------
    upright : Mesh
        ``mesh`` itself when nothing had to move.
    transform : (4, 4) float64
        Homogeneous transform from the input frame to the upright one (the identity for
        ``as_is``).
    """
    if mode == "as_is":
        return mesh, readonly(np.eye(4))
    if mode == "pca":
        return align_upright(mesh)
    if mode == "auto":
        if reference is None:
            raise invalid_parameter("reference", "an upright Mesh for upright='auto'", None)
        turned, transform, _ = auto_upright(mesh, reference)
        return turned, transform
    raise invalid_parameter("upright", f"one of {', '.join(UPRIGHT_MODES)}", mode)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest proper rotation taking unit vector ``a`` to unit vector ``b``."""
    v, c = np.cross(a, b), float(np.dot(a, b))
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:  # half turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def _asymmetry(points: np.ndarray, weights: np.ndarray, axis: np.ndarray) -> float:
    """How far the surface is from rotationally symmetric about ``axis`` (0 = perfectly)."""
    u = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    t = points @ axis
    x, y = points @ u, points @ w
    r, phi = np.hypot(x, y), np.arctan2(y, x)
    hb = np.clip(((t - t.min()) / max(np.ptp(t), 1e-12) * 12).astype(int), 0, 11)
    ab = np.clip(((phi + np.pi) / (2 * np.pi) * 16).astype(int), 0, 15)
    outer = np.zeros((12, 16))
    np.maximum.at(outer, (hb, ab), r)  # silhouette radius per (height, angle) cell
    mass = np.bincount(hb, weights=weights, minlength=12)
    mean = outer.mean(axis=1)
    cv = np.where(mean > 0, outer.std(axis=1) / np.maximum(mean, 1e-12), 0.0)
    return float((cv * mass).sum() / mass.sum())


def _support_normal(mesh: Mesh, axis: np.ndarray) -> FloatArray | None:
    """Outward normal of the flat base the object stands on, if it has one near ``+-axis``.

    Each facet of the convex hull within 45 degrees of ``+-axis`` is scored by the mesh area
    actually lying in its plane (faces within 10 degrees of its normal and 1% of the object's
    extent of the plane): a mug's base is a full disc there, its rim only a thin ring. The best
    facet wins when it holds at least 2% of the surface and 1.5 times the best facet facing the
    other way; otherwise None (decide by mass instead).
    """
    tm = mesh.trimesh
    try:
        hull = tm.convex_hull
        normals, origins = hull.facets_normal, hull.facets_origin
    except Exception:  # a degenerate hull: no base to find
        return None
    if len(normals) == 0:
        return None
    extent = float(np.ptp(mesh.vertices @ axis))
    centers, fn, fa = np.asarray(tm.triangles_center), mesh.face_normals, mesh.face_areas
    best: dict[int, tuple[float, np.ndarray | None]] = {1: (0.0, None), -1: (0.0, None)}
    for n, o in zip(normals, origins, strict=True):
        side = 1 if n @ axis > np.cos(np.radians(45)) else -1 if n @ axis < -np.cos(
            np.radians(45)) else 0
        if side == 0:
            continue
        on = (fn @ n > np.cos(np.radians(10))) & (np.abs((centers - o) @ n) < 0.01 * extent)
        area = float(fa[on].sum())
        if area > best[side][0]:
            best[side] = (area, np.asarray(n, dtype=np.float64))
    (a_up, n_up), (a_dn, n_dn) = best[1], best[-1]
    area, normal, other = (a_dn, n_dn, a_up) if a_dn >= a_up else (a_up, n_up, a_dn)
    if normal is None or area < 0.02 * mesh.area or area < 1.5 * other:
        return None
    return normal / np.linalg.norm(normal)


def align_upright(mesh: Mesh) -> tuple[Mesh, FloatArray]:
    """Stand a mesh up: the axis of rotational symmetry to +z, the heavier end down.

    The up axis is the principal axis (of the area-weighted surface) about which the surface is
    most nearly rotationally symmetric, measured by how much the silhouette radius varies with
    the azimuth at each height. This is right for objects of revolution whether tall (glass,
    bottle) or flat (bowl, hat), and for a mug, whose handle breaks the symmetry about the other
    two axes far more. The object then stands on its flat base when it has one (a convex-hull
    facet near that axis with much more of the surface lying in it than any facet on the
    opposite end: a mug's base disc against its rim ring), whose normal also fixes the axis
    exactly. Without a clear base the sign puts the centre of mass (volume centroid when
    watertight) below the middle of the extent: the heavier end down; when both ends weigh the
    same (within 1e-6 of the extent) the up direction stays in the input's +z hemisphere. The
    yaw is left arbitrary. The rotation is about the centre of mass and is the smallest one
    taking the chosen up direction to +z (the identity when the mesh already stands that way).

    Parameters
    ----------
    mesh : Mesh

    Returns
    -------
    aligned : Mesh
        The rotated mesh (same vertex order).
    transform : (4, 4) float64
        Homogeneous transform from the input frame to the aligned frame.
    """
    tm = mesh.trimesh
    pts = np.asarray(tm.triangles_center)
    wts = mesh.face_areas
    c = mesh.center_of_mass
    q = pts - c
    cov = (q * wts[:, None]).T @ q / wts.sum()
    _, vecs = np.linalg.eigh(cov)
    axes = [vecs[:, i] / np.linalg.norm(vecs[:, i]) for i in range(3)]
    scores = [_asymmetry(q, wts, a) for a in axes]
    up = axes[int(np.argmin(scores))]
    if up[2] < 0:
        up = -up
    base = _support_normal(mesh, up)
    if base is not None:
        up = -base
    else:
        # heavier end down; an end-to-end symmetric object (a box, a can) is a tie that keeps the
        # input's own hemisphere (the smaller rotation) rather than one decided by rounding
        t = mesh.vertices @ up
        if float(c @ up) - 0.5 * (t.min() + t.max()) > 1e-6 * float(np.ptp(t)):
            up = -up
    rot = _rotation_between(up, np.array([0.0, 0.0, 1.0]))
    transform = np.eye(4)
    transform[:3, :3] = rot
    transform[:3, 3] = c - rot @ c
    if np.allclose(rot, np.eye(3)):
        return mesh, readonly(np.eye(4))
    return mesh.transformed(transform), readonly(transform)


def auto_upright(mesh: Mesh, reference: Mesh, params: AlignParams | None = None
                 ) -> tuple[Mesh, FloatArray, Alignment]:
    """Turn ``mesh`` into the frame of the upright ``reference`` (``upright="auto"``).

    The rotation is :func:`graspcore.alignment.align`'s, about the mesh's own area centroid
    (the mesh stays where it is; only its orientation changes), so that the demo's up and the
    new mesh's up agree; the yaw that comes with it is harmless (the correspondence is
    invariant to rotation about z).

    Returns
    -------
    turned : Mesh
        ``mesh`` itself when the alignment is the identity.
    transform : (4, 4) float64
        Input frame to the turned one (``alignment.transform``).
    alignment : Alignment
    """
    a = align(mesh, reference, params)
    if np.allclose(a.rotation, np.eye(3)):
        return mesh, readonly(np.eye(4)), a
    return aligned_mesh(mesh, a), readonly(np.array(a.transform, dtype=np.float64)), a


def _agree(up: np.ndarray, deg: float) -> np.ndarray:
    """(n, n) bool: up axes ``up (n, 3)`` within ``deg`` of each other."""
    return np.asarray(up @ up.T >= np.cos(np.radians(deg)))


def consensus_upright(mesh: Mesh, references: Sequence[Mesh], params: AlignParams | None = None,
                      *, consult_below: float = CONSULT_CONFIDENCE,
                      max_references: int = CONSULT_REFERENCES
                      ) -> tuple[Mesh, FloatArray, Alignment]:
    """:func:`auto_upright` against ``references[0]``, consulting the others when ambiguous.

    When the first alignment's confidence is below ``consult_below`` (and there are further
    references), ``mesh`` is aligned to up to ``max_references`` references in all, and each
    alignment votes for its up axis (:attr:`~graspcore.alignment.Alignment.up`, in the mesh's
    own frame) with its confidence; the confidence is ``params.consult_on``'s
    (:meth:`~graspcore.alignment.AlignParams.ambiguity`): by default the up axis's
    (:attr:`~graspcore.alignment.Alignment.up_confidence`), so that a mug whose handle
    direction is uncertain but whose up axis is not is aligned once, not three times; an
    alignment's support is the summed confidence of the
    alignments whose up axis lies within :data:`UP_AGREEMENT_DEG` of its own. The best
    supported alignment is used (ties: the earlier reference, the first candidate first), so
    one ambiguous reference (a goblet against a plain glass) is outvoted by references that
    fit without ambiguity. The yaw that comes with it is harmless (see :func:`auto_upright`).

    Returns
    -------
    turned, transform, alignment
        As :func:`auto_upright`, for the alignment chosen.
    """
    if not references:
        raise invalid_parameter("references", "at least one upright Mesh", references)
    params = params or AlignParams()
    first = align(mesh, references[0], params)
    chosen = first
    if params.ambiguity(first) < consult_below and len(references) > 1:
        found = [first] + [align(mesh, r, params) for r in references[1:max_references]]
        ups = np.array([a.up for a in found])
        conf = np.array([params.ambiguity(a) for a in found])
        support = _agree(ups, UP_AGREEMENT_DEG) @ conf
        i = int(np.argmax(support))  # argmax: the first of equal supports
        chosen = replace(found[i], reference=i, consulted=len(found),
                         seconds=float(sum(a.seconds for a in found)))
    if np.allclose(chosen.rotation, np.eye(3)):
        return mesh, readonly(np.eye(4)), chosen
    return aligned_mesh(mesh, chosen), readonly(np.array(chosen.transform, dtype=np.float64)), \
        chosen
