"""Part descriptors from the radius profile: a check on the correspondence that keeps contacts on
the demonstrated part (issue 17).

The demonstrated regions of :mod:`graspcore.regions` are images through the correspondence, so
a contact the correspondence puts on the wrong part is also "in its region". This module gives
an independent test, computed on each mesh alone and compared across the two: the *part
descriptor* of a surface point of an upright object (+z up) is

* ``h`` -- its height as a fraction of the object's height;
* ``rho`` -- the rank of the body's radius at that height among the body's radii over the
  object's height: the share of the height where the body is narrower (radii within
  :data:`RANK_TIE` counting half). A neck or a stem has small ``rho``, a bottle's body, a
  goblet's bowl or a hat's brim large, a cap between (narrower than the body, wider than the
  neck); a rank, not a ratio, because instances of one kind differ in their proportions (a
  wider brim, a narrower neck) more than neighbouring parts of one object differ in radius;
* ``appendage`` -- whether the point sticks out of the body profile at its height on one side
  (a mug's handle, a spout), not all round (a flare, a foot).

The body profile is read off the surface: points sampled on it (seeded) plus the vertices, the
vertical axis by circle fits per height slice (median centre), and per slice the largest radius
in each of :data:`SECTORS` angular sectors, fitted by 1, cos, sin, cos 2, sin 2 of the angle (an
off-centre or oval section) with the sectors far above the fit left out and refitted (an
appendage fills a sector or two; an inner wall is never a sector's largest radius). A point is
an appendage when its radius exceeds that fit in its direction, in its slice and the two beside
it, by more than :data:`APPENDAGE_MARGIN`.

A demo contact's descriptor is transferred with the grasp; on the new mesh a contact may only
lie where the descriptor matches (:func:`part_mask`): same ``appendage``, ``|dh| <=``
:data:`H_TOLERANCE`, and (off appendages) ``|rho_new - rho_demo|`` within
:data:`RHO_TOLERANCE` of the smallest such difference among the vertices that pass the first two
tests (so a cap matches the other bottle's cap, not its neck, however the two caps' widths
differ).
:func:`graspcore.pipeline.adapt` intersects the snapping's and the climb's allowed vertices
with this mask (a contact landing outside is moved into it by
:func:`graspcore.adaptation.snap_contacts`) and rejects a grasp with a contact outside it
(``off_region``), so the pipeline falls back instead of reporting a grasp on another part a
success. Nothing here uses part labels.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from graspcore.mesh import Mesh
from graspcore.typed import BoolArray, FloatArray, readonly

PROFILE_BINS = 40
"""Height slices of the body profile."""
SECTORS = 16
"""Angular sectors per slice."""
SAMPLES = 20000
"""Surface points the profile is read from."""
APPENDAGE_MARGIN = 0.06
"""A point is beyond the body when its radius exceeds the profile's by this fraction."""
RHO_TOLERANCE = 0.1
"""How much larger than the best match's ``|rho_new - rho_demo|`` an adapted contact's may be."""
RANK_TIE = 0.03
"""Body radii within this fraction of each other count as equal in ``rho``."""
H_TOLERANCE = 0.3
"""Largest difference of height fraction between a demo contact and its adapted contact."""


@dataclass(frozen=True, eq=False)
class Profile:
    """The body profile of one upright mesh.

    Attributes
    ----------
    axis : (2,) float
        The vertical axis's xy.
    zmin, height : float
        The object's lowest z and its height (m).
    radius : (PROFILE_BINS,) float
        The body's mean radius per height slice (m).
    coef : (PROFILE_BINS, 5) float
        Per slice, the body radius as a function of the angle about the axis: coefficients of
        1, cos, sin, cos 2, sin 2 (an off-centre or oval section; an appendage is left out of
        the fit).
    """

    axis: FloatArray
    zmin: float
    height: float
    radius: FloatArray
    coef: FloatArray

    def _slice(self, h: np.ndarray) -> np.ndarray:
        return np.clip((h * PROFILE_BINS).astype(np.int64), 0, PROFILE_BINS - 1)

    def descriptor(self, points: np.ndarray) -> FloatArray:
        """(n, 3) ``h, rho, appendage`` (0/1) of ``points`` (n, 3) on the surface."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        h = np.clip((p[:, 2] - self.zmin) / self.height, 0.0, 1.0)
        centres = (np.arange(PROFILE_BINS) + 0.5) / PROFILE_BINS
        body = np.interp(h, centres, self.radius)
        d = p[:, :2] - self.axis
        r = np.linalg.norm(d, axis=1)
        k = self._slice(h)
        # the body's radius in the point's direction, in its slice and the two beside it (the
        # largest: a flare between slices is not an appendage)
        basis = _fourier(np.arctan2(d[:, 1], d[:, 0]))
        around = np.max([(basis * self.coef[np.clip(k + o, 0, PROFILE_BINS - 1)]).sum(axis=1)
                         for o in (-1, 0, 1)], axis=0)
        app = r > around * (1 + APPENDAGE_MARGIN)
        # rho: the share of the object's height where the body is narrower, counting heights
        # within RANK_TIE of the same radius as half (a cylinder: 0.5 everywhere)
        srt = np.sort(self.radius)
        lo = np.searchsorted(srt, body * (1 - RANK_TIE), side="left")
        hi = np.searchsorted(srt, body * (1 + RANK_TIE), side="right")
        rho = (lo + hi) / (2 * len(srt))
        return readonly(np.stack([h, rho, app.astype(np.float64)], axis=1))


def _fourier(theta: np.ndarray) -> FloatArray:
    t = np.asarray(theta, dtype=np.float64)
    return np.stack([np.ones_like(t), np.cos(t), np.sin(t), np.cos(2 * t), np.sin(2 * t)],
                    axis=-1)


def _circle_centre(xy: np.ndarray) -> np.ndarray | None:
    """Algebraic (Kasa) circle fit; None when degenerate."""
    if len(xy) < 8:
        return None
    a = np.column_stack([xy, np.ones(len(xy))])
    sol, *_ = np.linalg.lstsq(a, (xy**2).sum(axis=1), rcond=None)
    c = sol[:2] / 2
    return c if np.all(np.isfinite(c)) else None


def body_profile(mesh: Mesh, *, seed: int = 0) -> Profile:
    """The :class:`Profile` of ``mesh`` (upright, +z up), from seeded surface samples."""
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh._tm, SAMPLES, seed=seed)
    pts = np.concatenate([np.asarray(pts, dtype=np.float64), mesh.vertices])
    zmin, zmax = float(pts[:, 2].min()), float(pts[:, 2].max())
    height = max(zmax - zmin, 1e-12)
    b = np.clip(((pts[:, 2] - zmin) / height * PROFILE_BINS).astype(np.int64), 0,
                PROFILE_BINS - 1)
    # axis: the median of per-slice circle centres, each fitted twice (the second time without
    # the points far beyond the first fit's median radius: a handle)
    centres = []
    for k in range(PROFILE_BINS):
        xy = pts[b == k, :2]
        c = _circle_centre(xy)
        if c is None:
            continue
        r = np.linalg.norm(xy - c, axis=1)
        c2 = _circle_centre(xy[r <= 1.1 * np.median(r)])
        centres.append(c2 if c2 is not None else c)
    axis = (np.median(np.asarray(centres), axis=0) if centres
            else np.asarray(mesh.center_of_mass[:2]))
    d = pts[:, :2] - axis
    r = np.linalg.norm(d, axis=1)
    theta = np.arctan2(d[:, 1], d[:, 0])
    sector = np.clip(((theta + np.pi) / (2 * np.pi) * SECTORS).astype(np.int64), 0, SECTORS - 1)
    mid = (np.arange(SECTORS) + 0.5) / SECTORS * 2 * np.pi - np.pi
    basis = _fourier(mid)
    radius = np.full(PROFILE_BINS, np.nan)
    coef = np.zeros((PROFILE_BINS, basis.shape[1]))
    for k in range(PROFILE_BINS):
        sel = b == k
        if not sel.any():
            continue
        smax = np.full(SECTORS, np.nan)
        np.fmax.at(smax, sector[sel], r[sel])
        ok = np.isfinite(smax)
        if ok.sum() < basis.shape[1] + 2:
            coef[k, 0] = np.nanmedian(smax)
        else:  # robust: drop the sectors far above the fit (an appendage) and refit
            for _ in range(3):
                c, *_ = np.linalg.lstsq(basis[ok], smax[ok], rcond=None)
                keep = ok & (smax <= basis @ c * (1 + APPENDAGE_MARGIN))
                if keep.sum() < basis.shape[1] + 2 or keep.sum() == ok.sum():
                    break
                ok = keep
            coef[k] = c
        radius[k] = coef[k, 0]
    ok = np.isfinite(radius)
    centres_h = np.arange(PROFILE_BINS)
    if ok.any():
        radius = np.interp(centres_h, centres_h[ok], radius[ok])
        for j in range(coef.shape[1]):
            coef[:, j] = np.interp(centres_h, centres_h[ok], coef[ok, j])
    else:
        radius = np.ones(PROFILE_BINS)
    return Profile(readonly(np.asarray(axis, dtype=np.float64)), zmin, height,
                   readonly(radius), readonly(coef))


def part_mask(profile: Profile, vertices: np.ndarray, demo_descriptor: np.ndarray, *,
              rho_tolerance: float = RHO_TOLERANCE, h_tolerance: float = H_TOLERANCE
              ) -> BoolArray:
    """(c, n) ``mask[i, u]``: new vertex u matches demo contact i's part descriptor.

    Parameters
    ----------
    profile : Profile
        The new mesh's.
    vertices : (n, 3) float
        The new mesh's vertices.
    demo_descriptor : (c, 3) float
        :meth:`Profile.descriptor` of the demo contacts on the demo's profile.
    """
    new = profile.descriptor(vertices)
    demo = np.asarray(demo_descriptor, dtype=np.float64).reshape(-1, 3)
    app_d = demo[:, 2:3] > 0.5
    same_app = (new[None, :, 2] > 0.5) == app_d
    near_h = np.abs(new[None, :, 0] - demo[:, 0:1]) <= h_tolerance
    gap = np.abs(new[None, :, 1] - demo[:, 1:2])
    # within the tolerance of the best match the height band offers (another instance of a
    # family need not have the demo's exact proportions anywhere)
    best = np.where(same_app & near_h, gap, np.inf).min(axis=1, keepdims=True)
    near_rho = gap <= best + rho_tolerance
    return readonly(same_app & near_h & (app_d | near_rho))


_PROFILES: weakref.WeakKeyDictionary[Mesh, Profile] = weakref.WeakKeyDictionary()


def profile_of(mesh: Mesh) -> Profile:
    """:func:`body_profile` of ``mesh``, cached for the mesh object's lifetime."""
    got = _PROFILES.get(mesh)
    if got is None:
        got = _PROFILES[mesh] = body_profile(mesh)
    return got
