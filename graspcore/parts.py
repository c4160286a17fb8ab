"""Part descriptors from the radius profile: a check on the correspondence that keeps contacts on
the demonstrated part (issue 17).

The demonstrated regions of :mod:`graspcore.regions` are images through the correspondence, so
a contact the correspondence puts on the wrong part is also "in its region". This module gives
an independent test, computed on each mesh alone and compared across the two: the *part
descriptor* of a surface point of an upright object (+z up) is

* ``h`` -- its height as a fraction of the object's height;
* ``rho`` -- the radius of the object's body profile at that height, as a fraction of the
  profile's largest radius (a cap, a neck, a stem have small ``rho``; a bottle's or a mug's
  body, a goblet's bowl or foot large);
* ``appendage`` -- whether the point sticks out of the body profile at its height on one side
  (a mug's handle, a spout), not all round (a flare, a foot).

The body profile is read off the surface: points sampled on it (seeded), the vertical axis by
circle fits per height slice (median centre), and per slice the median over angular sectors of
each sector's largest radius, so an appendage that fills a sector or two and an inner wall both
leave it unchanged. A point is an appendage when its own radius exceeds the profile's by more
than :data:`APPENDAGE_MARGIN` of the profile radius and its slice's points beyond that margin
are concentrated on one side.

A demo contact's descriptor is transferred with the grasp; on the new mesh a contact may only
lie where the descriptor matches (:func:`part_mask`): same ``appendage``, ``|dh| <=``
:data:`H_TOLERANCE`, and (off appendages) ``|log(rho_new / rho_demo)| <=`` :data:`RHO_TOLERANCE`.
:func:`graspcore.pipeline.adapt` intersects the snapping's and the climb's allowed vertices
with this mask (a contact landing outside is moved to the nearest matching vertex) and rejects
a grasp with a contact outside it (``off_part``), so the pipeline falls back instead of
reporting a grasp on another part a success. Nothing here uses part labels.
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
"""Largest ``|log(rho_new / rho_demo)|`` between a demo contact and its adapted contact (a
ratio of the body radii, each as a fraction of its object's median, of about 1.1)."""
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

    @property
    def scale(self) -> float:
        """The median of the body's radius over height (m): ``rho``'s unit."""
        return float(max(np.median(self.radius), 1e-12))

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
        return readonly(np.stack([h, body / self.scale, app.astype(np.float64)], axis=1))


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
    near_rho = np.abs(np.log(np.maximum(new[None, :, 1], 1e-6)
                             / np.maximum(demo[:, 1:2], 1e-6))) <= rho_tolerance
    return readonly(same_app & near_h & (app_d | near_rho))


_PROFILES: weakref.WeakKeyDictionary[Mesh, Profile] = weakref.WeakKeyDictionary()


def profile_of(mesh: Mesh) -> Profile:
    """:func:`body_profile` of ``mesh``, cached for the mesh object's lifetime."""
    got = _PROFILES.get(mesh)
    if got is None:
        got = _PROFILES[mesh] = body_profile(mesh)
    return got
