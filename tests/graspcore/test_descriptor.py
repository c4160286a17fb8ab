"""Shape descriptor: quadrature, harmonic transform, reference values, invariance."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse
import scipy.special
import trimesh

from graspcore.datasets.primitives import family_meshes
from graspcore.descriptor import (
    DESCRIPTOR_VERSION,
    DIM,
    ShapeDescriptor,
    band_norms,
    compute_descriptor,
    descriptor_version,
    quadrature_weights,
    sample_spheres,
    sphere_grid,
    surface_moments,
)
from graspcore.mesh_io import mesh_from_arrays

MODES = ("subvoxel", "voxel")


def _mesh(tm: trimesh.Trimesh):  # type: ignore[no-untyped-def]
    return mesh_from_arrays(tm.vertices, tm.faces)


def _energy(d: ShapeDescriptor) -> np.ndarray:
    """(16,) fraction of the descriptor's energy in each band."""
    return (d.values.astype(np.float64) ** 2).sum(axis=0)


def _rotation(seed: int) -> np.ndarray:
    return trimesh.transformations.random_rotation_matrix(np.random.default_rng(seed).random(3))


# -- the spherical-harmonic machinery -----------------------------------------------------------
def test_quadrature_weights_integrate_polynomials_exactly() -> None:
    theta, _ = sphere_grid(64)
    w = quadrature_weights(64)
    for k in range(64):
        exact = (1 - (-1) ** (k + 1)) / (k + 1)  # int_{-1}^{1} x^k dx
        assert w @ np.cos(theta) ** k == pytest.approx(exact, abs=1e-12)


def test_band_norms_of_known_harmonics() -> None:
    theta, phi = sphere_grid(64)
    t, p = np.meshgrid(theta, phi, indexing="ij")

    def y(l_: int, m: int) -> np.ndarray:
        return scipy.special.sph_harm_y(l_, m, t, p)

    # Re Y_lm and Im Y_lm (m > 0) each have norm 1/sqrt(2); Y_l0 is real with norm 1.
    f = (0.5 * np.real(y(0, 0)) + 2.0 * np.real(y(5, 3)) + np.imag(y(12, 7))
         + 3.0 * np.real(y(15, 15)) + 1.5 * np.real(y(4, 0)) + 2.0 * np.real(y(31, 2)))
    got = band_norms(f[None])[0]
    want = np.zeros(16)
    want[[0, 4, 5, 12, 15]] = [0.5, 1.5, np.sqrt(2), np.sqrt(0.5), 3 / np.sqrt(2)]
    np.testing.assert_allclose(got, want, atol=1e-10)  # band 31 is outside the 16 kept


def test_band_norms_are_rotation_invariant_for_band_limited_functions() -> None:
    theta, phi = sphere_grid(64)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    u = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)
    a = np.array([0.3, -0.5, 0.8])
    rot = _rotation(3)[:3, :3]

    def f(x: np.ndarray) -> np.ndarray:  # a polynomial of degree 4 on the sphere: bands 0..4
        s = x @ a
        return s**4 - 2 * s**2 * x[..., 2] + x[..., 0] * x[..., 1]

    n0 = band_norms(f(u)[None])[0]
    n1 = band_norms(f(u @ rot.T)[None])[0]
    np.testing.assert_allclose(n0, n1, atol=1e-10)
    assert n0[5:].max() < 1e-10 and n0[4] > 0.1


def _coo_sphere_sampler(r: int, radii: int, n: int) -> scipy.sparse.csr_matrix:
    """The sphere sampler as first written (COO triplets, then ``tocsr``): the reference the
    direct CSR construction must reproduce bit for bit."""
    theta, phi = sphere_grid(n)
    u = np.stack(np.broadcast_arrays(
        np.sin(theta)[:, None] * np.cos(phi)[None, :],
        np.sin(theta)[:, None] * np.sin(phi)[None, :],
        np.cos(theta)[:, None]), axis=0)
    rho = np.arange(radii) + 0.5
    coords = (r / 2 + rho[None, :, None, None] * u[:, None]).reshape(3, -1)
    base = np.floor(coords).astype(np.int64)
    frac = coords - base
    rows, cols, vals = [], [], []
    row = np.arange(coords.shape[1])
    scale = np.repeat(np.sqrt(4 * np.pi * rho * rho), n * n)
    for corner in np.ndindex(2, 2, 2):
        idx = base + np.array(corner)[:, None]
        w = np.prod(np.where(np.array(corner)[:, None] == 1, frac, 1 - frac), axis=0)
        ok = np.all((idx >= 0) & (idx < r), axis=0) & (w > 0)
        rows.append(row[ok])
        cols.append(((idx[0] * r + idx[1]) * r + idx[2])[ok])
        vals.append((w * scale)[ok])
    return scipy.sparse.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(coords.shape[1], r**3))


@pytest.mark.parametrize(("r", "radii", "n"), [(64, 32, 64), (16, 8, 16), (17, 9, 12)])
def test_sphere_sampler_is_the_coo_reference_bit_for_bit(r: int, radii: int, n: int) -> None:
    from graspcore.descriptor import _sphere_sampler

    got, want = _sphere_sampler(r, radii, n), _coo_sphere_sampler(r, radii, n)
    assert want.has_sorted_indices  # so a row's corners are summed in ascending columns
    np.testing.assert_array_equal(got.indptr, want.indptr)
    np.testing.assert_array_equal(got.indices, want.indices)
    np.testing.assert_array_equal(got.data.view(np.uint64), want.data.view(np.uint64))
    field_ = np.random.default_rng(r).random((r, r, r))
    np.testing.assert_array_equal(sample_spheres(field_, radii, n).reshape(-1),
                                  want @ field_.reshape(-1))


def test_surface_moments_of_a_sphere() -> None:
    s = trimesh.creation.icosphere(subdivisions=5, radius=2.0)
    centroid, rms = surface_moments(s.vertices + [1.0, -2.0, 3.0], s.faces)
    np.testing.assert_allclose(centroid, [1.0, -2.0, 3.0], atol=1e-9)
    assert rms == pytest.approx(2.0, rel=1e-3)


# -- the reference values (Kazhdan's ShapeSPH on trimesh meshes), in kind ---------------------
@pytest.mark.parametrize("mode", MODES)
def test_sphere_is_all_band_zero_peaking_at_radius_16(mode: str) -> None:
    d = compute_descriptor(_mesh(trimesh.creation.icosphere(subdivisions=3)), distance=mode)
    e = _energy(d)
    assert e[0] >= 0.999
    assert int(np.argmax(d.values[:, 0])) == 16


@pytest.mark.parametrize("mode", MODES)
def test_box_bands_and_vanishing_odd_bands(mode: str) -> None:
    box = compute_descriptor(_mesh(trimesh.creation.box(extents=[1, 1, 1])), distance=mode)
    e = _energy(box)
    assert 0.80 <= e[0] <= 0.90  # reference ~0.85
    assert 0.08 <= e[4] <= 0.16  # reference ~0.12
    assert e[1::2].sum() < 1e-4  # centrally symmetric
    cub = _mesh(trimesh.creation.box(extents=[2, 1, 0.5])).transformed(_rotation(1))
    assert _energy(compute_descriptor(cub, distance=mode))[1::2].sum() < 2e-3


@pytest.mark.parametrize("mode", MODES)
def test_reference_distances(mode: str) -> None:
    box = compute_descriptor(_mesh(trimesh.creation.box(extents=[1, 1, 1])), distance=mode)
    ico = compute_descriptor(_mesh(trimesh.creation.icosphere(subdivisions=3)), distance=mode)
    cub_mesh = _mesh(trimesh.creation.box(extents=[2, 1, 0.5]))
    cub = compute_descriptor(cub_mesh, distance=mode)
    cub_rot = compute_descriptor(cub_mesh.transformed(_rotation(1)), distance=mode)
    assert 0.40 <= box.distance(ico) <= 0.55  # reference ~0.47
    assert 0.70 <= box.distance(cub) <= 0.85  # reference ~0.77
    assert cub.distance(cub_rot) < 0.1  # reference ~0.06
    if mode == "subvoxel":  # measured 0.010 vs 0.064 for the reference's voxel distance
        assert cub.distance(cub_rot) < 0.03


# -- invariance and tessellation ----------------------------------------------------------------
@pytest.fixture(scope="module")
def test_set() -> list[tuple[str, object, ShapeDescriptor]]:
    return [(f, m, compute_descriptor(m)) for f, m in family_meshes(2, seed=11)]


def test_transformed_copies_are_much_closer_than_different_objects(test_set) -> None:  # type: ignore[no-untyped-def]
    x = np.stack([d.vector for _, _, d in test_set]).astype(np.float64)
    dist = np.linalg.norm(x[:, None] - x[None], axis=2)
    median = float(np.median(dist[np.triu_indices(len(x), 1)]))
    rng = np.random.default_rng(7)
    worst = {}
    for family, mesh, d in test_set[::2]:  # one instance per family
        transforms = {
            "random rotation": trimesh.transformations.random_rotation_matrix(rng.random(3)),
            "rotation about z": trimesh.transformations.rotation_matrix(
                rng.uniform(0, 2 * np.pi), [0, 0, 1]),
            "translation": trimesh.transformations.translation_matrix(rng.normal(0, 1.0, 3)),
            "uniform scaling": np.diag([3.7, 3.7, 3.7, 1.0]),
        }
        for name, matrix in transforms.items():
            dd = d.distance(compute_descriptor(mesh.transformed(matrix)))  # type: ignore[attr-defined]
            worst[(family, name)] = dd
    assert max(worst.values()) < 0.1 * median, (median, max(worst.items(), key=lambda kv: kv[1]))


def test_insensitive_to_tessellation() -> None:
    coarse = compute_descriptor(_mesh(trimesh.creation.icosphere(subdivisions=2)))
    fine = compute_descriptor(_mesh(trimesh.creation.icosphere(subdivisions=5)))
    assert coarse.distance(fine) < 0.02
    box = trimesh.creation.box(extents=[1, 0.6, 0.3])
    fine_box = box.subdivide().subdivide().subdivide()
    assert compute_descriptor(_mesh(box)).distance(compute_descriptor(_mesh(fine_box))) < 0.01
    c20 = trimesh.creation.cylinder(radius=0.5, height=2, sections=20)
    c120 = trimesh.creation.cylinder(radius=0.5, height=2, sections=120)
    assert compute_descriptor(_mesh(c20)).distance(compute_descriptor(_mesh(c120))) < 0.03


@pytest.mark.parametrize("rotate", [False, True], ids=["upright", "randomly-rotated"])
def test_generated_families_rank_their_own_family_first(rotate: bool) -> None:
    items = family_meshes(4, seed=0, rotate=rotate)
    labels = np.array([f for f, _ in items])
    assert len(set(labels)) >= 5 and min(np.unique(labels, return_counts=True)[1]) >= 4
    x = np.stack([compute_descriptor(m).vector for _, m in items]).astype(np.float64)
    dist = np.linalg.norm(x[:, None] - x[None], axis=2)
    np.fill_diagonal(dist, np.inf)
    nearest = labels[np.argmin(dist, axis=1)]
    misses = [(a, b) for a, b in zip(labels, nearest, strict=True) if a != b]
    assert not misses


# -- the result object --------------------------------------------------------------------------
def test_descriptor_result_is_frozen_unit_norm_and_round_trips() -> None:
    d = compute_descriptor(_mesh(trimesh.creation.capsule(height=1.0, radius=0.3)))
    assert d.values.shape == (32, 16) and d.values.dtype == np.float32
    assert not d.values.flags.writeable and not d.vector.flags.writeable
    assert d.vector.shape == (DIM,)
    assert float(np.linalg.norm(d.values.astype(np.float64))) == pytest.approx(1.0, abs=1e-6)
    assert (d.values >= 0).all()
    assert d.version == DESCRIPTOR_VERSION == descriptor_version("subvoxel")
    assert d.seconds > 0 and set(d.timings) == {"rasterise", "distance", "spheres", "harmonics"}
    assert d.occupied_voxels > 100 and d.clipped_fraction == 0.0
    blob = d.vector.tobytes()  # what the service stores
    back = ShapeDescriptor.from_vector(np.frombuffer(blob, dtype=np.float32))
    assert back.distance(d) == 0.0
    with pytest.raises(ValueError, match="512"):
        ShapeDescriptor.from_vector(np.zeros(100))
    v = compute_descriptor(_mesh(trimesh.creation.capsule(height=1.0, radius=0.3)),
                           distance="voxel")
    assert v.version != d.version and "voxel" in v.version


def test_far_away_surface_is_clipped_and_reported() -> None:
    big = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    tiny = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    tiny.apply_translation([10.0, 0, 0])
    d = compute_descriptor(_mesh(trimesh.util.concatenate([big, tiny])))
    assert 0.0 < d.clipped_fraction < 0.05
    assert d.values.shape == (32, 16)


def test_bad_arguments() -> None:
    m = _mesh(trimesh.creation.box())
    with pytest.raises(ValueError, match="distance"):
        compute_descriptor(m, distance="exact")
    with pytest.raises(TypeError, match="Mesh"):
        compute_descriptor(trimesh.creation.box())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="bands"):
        band_norms(np.zeros((1, 64, 64)), bands=40)
