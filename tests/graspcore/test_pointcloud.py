"""Point-cloud input: readers, depth back-projection against a synthetic camera, fusion,
normals, and reconstruction honest about the unseen side."""

from __future__ import annotations

import io
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from graspcore import pointcloud as pc
from graspcore.errors import PointCloudError
from graspcore.mesh_io import mesh_from_arrays

R = 0.05  # sphere radius (m)


def _sphere(subdivisions: int = 4):
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=R)
    return mesh_from_arrays(s.vertices, s.faces)


def _has_open3d() -> bool:
    try:
        pc.open3d()
    except PointCloudError:
        return False
    return True


needs_open3d = pytest.mark.skipif(not _has_open3d(), reason="the pointcloud extra (Open3D)")
SMALL = pc.Intrinsics(fx=60.0, fy=55.0, cx=31.5, cy=23.0, width=64, height=48)


# -- back-projection against a synthetic camera ---------------------------------------------------
def test_plane_depth_back_projects_onto_the_plane() -> None:
    """A plane facing the camera, rendered by trimesh ray casting with known intrinsics:
    depth is constant, and every back-projected point lies on the plane at its pixel's ray."""
    plane = mesh_from_arrays(np.array([[-1, -1, 0.4], [1, -1, 0.4], [1, 1, 0.4], [-1, 1, 0.4]]),
                             np.array([[0, 1, 2], [0, 2, 3]]))
    depth = pc.render_depth(plane, SMALL, np.eye(4), backend="trimesh")
    assert depth.shape == (48, 64)
    np.testing.assert_allclose(depth, 0.4, atol=1e-9)
    points, pixels = pc.back_project(depth, SMALL)
    assert len(points) == 48 * 64
    np.testing.assert_allclose(points[:, 2], 0.4, atol=1e-9)
    # the pinhole model by hand: u = fx x / z + cx, v = fy y / z + cy
    u = SMALL.fx * points[:, 0] / points[:, 2] + SMALL.cx
    v = SMALL.fy * points[:, 1] / points[:, 2] + SMALL.cy
    np.testing.assert_allclose(u, pixels[:, 1], atol=1e-9)
    np.testing.assert_allclose(v, pixels[:, 0], atol=1e-9)


@pytest.mark.parametrize("backend", ["trimesh", pytest.param("open3d", marks=needs_open3d)])
def test_sphere_seen_from_a_posed_camera(backend: str) -> None:
    """Points back-projected with the camera's pose lie on the sphere, on the camera's side,
    and the silhouette covers the solid angle the sphere subtends."""
    sphere = _sphere()
    eye = np.array([0.3, -0.2, 0.25])
    pose = pc.look_at(eye, [0, 0, 0])
    depth = pc.render_depth(sphere, SMALL, pose, backend=backend)
    points, _ = pc.back_project(depth, SMALL, pose)
    assert len(points) > 50
    # on the (tessellated) sphere: within the icosphere's chord error
    np.testing.assert_allclose(np.linalg.norm(points, axis=1), R, atol=4e-4)
    # every seen point faces the camera
    assert (np.einsum("ij,ij->i", points, eye - points) > 0).all()
    # silhouette area: pi (f r / sqrt(D^2 - r^2))^2 pixels, roughly
    dist = np.linalg.norm(eye)
    expected = math.pi * SMALL.fx * SMALL.fy * R**2 / (dist**2 - R**2)
    assert abs((depth > 0).sum() - expected) < 0.15 * expected


def test_noise_is_gaussian_and_seeded() -> None:
    plane = mesh_from_arrays(np.array([[-1, -1, 0.5], [1, -1, 0.5], [1, 1, 0.5], [-1, 1, 0.5]]),
                             np.array([[0, 1, 2], [0, 2, 3]]))
    a = pc.render_depth(plane, SMALL, np.eye(4), noise=0.001, seed=3, backend="trimesh")
    b = pc.render_depth(plane, SMALL, np.eye(4), noise=0.001, seed=3, backend="trimesh")
    np.testing.assert_array_equal(a, b)
    assert abs(float((a - 0.5).std()) - 0.001) < 0.0002


def test_depth_png_and_npy_round_trip() -> None:
    depth = np.zeros((48, 64))
    depth[10:30, 5:50] = np.linspace(0.3, 0.9, 45)
    back = pc.read_depth(pc.encode_depth_png(depth), "png")
    np.testing.assert_allclose(back, depth, atol=0.0005 + 1e-12)  # millimetres
    buf = io.BytesIO()
    d32 = depth.astype(np.float32)
    d32[0, 0] = np.nan  # no return
    np.save(buf, d32)
    back = pc.read_depth(buf.getvalue(), "npy")
    assert back[0, 0] == 0 and back.dtype == np.float64
    np.testing.assert_allclose(back, depth, atol=1e-6)


def test_depth_refusals() -> None:
    with pytest.raises(PointCloudError, match="unsupported") as e:
        pc.read_depth(b"x", "tiff")
    assert e.value.reason == "unsupported_format"
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.full((4, 4), 7, dtype=np.uint8)).save(buf, format="PNG")
    with pytest.raises(PointCloudError, match="16-bit"):
        pc.read_depth(buf.getvalue(), "png")
    with pytest.raises(PointCloudError) as e:
        pc.read_depth(pc.encode_depth_png(np.ones((100, 100))), "png", max_pixels=5000)
    assert e.value.reason == "too_large"
    with pytest.raises(PointCloudError) as e:
        pc.read_depth(pc.encode_depth_png(np.zeros((4, 4))), "png")
    assert e.value.reason == "empty"
    with pytest.raises(PointCloudError):
        pc.read_depth(b"\x89PNG garbage", "png")


def test_intrinsics_and_pose_validation() -> None:
    with pytest.raises(PointCloudError) as e:
        pc.Intrinsics(fx=-1, fy=1, cx=0, cy=0)
    assert e.value.reason == "invalid_intrinsics"
    with pytest.raises(PointCloudError):
        pc.Intrinsics(fx=float("nan"), fy=1, cx=0, cy=0)
    cam = pc.Intrinsics.from_fov(640, 480, 60.0)
    assert cam.fx == pytest.approx(320 / math.tan(math.radians(30)))
    assert pc.BENCH_CAMERA == cam
    with pytest.raises(PointCloudError) as e:
        pc.check_pose(np.diag([2.0, 1, 1, 1]))  # not a rotation
    assert e.value.reason == "invalid_pose"
    with pytest.raises(PointCloudError):
        pc.check_pose(np.eye(3))


# -- fusion and normals ---------------------------------------------------------------------------
def test_two_opposite_views_fuse_into_both_sides_with_outward_normals() -> None:
    sphere = _sphere()
    poses = pc.ring_poses([0, 0, 0], distance=0.5, n=2, elevation_deg=0.0)
    np.testing.assert_allclose(poses[0][:3, 3], [0.5, 0, 0], atol=1e-12)
    np.testing.assert_allclose(poses[1][:3, 3], [-0.5, 0, 0], atol=1e-12)
    views = [pc.cloud_from_depth(pc.render_depth(sphere, SMALL, p, backend="trimesh"), SMALL, p)
             for p in poses]
    fused = pc.fuse(views)
    assert len(fused) == sum(len(v) for v in views)
    assert set(np.unique(fused.view)) == {0, 1}
    np.testing.assert_allclose(fused.cameras, poses[:, :3, 3])
    x = fused.points[:, 0]
    assert (x[fused.view == 0] > 0).all() and (x[fused.view == 1] < 0).all()
    with_normals = pc.estimate_normals(fused, k=8)
    radial = fused.points / np.linalg.norm(fused.points, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", with_normals.normals, radial)
    assert np.median(cos) > 0.98  # facing each point's own camera = outward here
    assert (cos > 0).mean() > 0.97


def test_normals_of_two_views_of_a_thin_wall_are_fitted_per_view() -> None:
    """Two opposite views of a 2 mm wall (a glass's, 1 mm point spacing) see its two sides:
    normals fitted per view stay across the wall; fitted to neighbours of both sheets
    (``per_view=False``, the previous fit) about half of them tilt by more than 10 degrees."""
    rng = np.random.default_rng(5)
    g = np.stack(np.meshgrid(np.arange(40) * 1e-3, np.arange(40) * 1e-3), -1).reshape(-1, 2)
    sides = []
    for z, cam in ((0.0, [0.02, 0.02, 0.5]), (-0.002, [0.02, 0.02, -0.5])):
        pts = np.column_stack([g, np.full(len(g), z) + rng.normal(0, 2e-4, len(g))])
        sides.append(pc.PointCloud.from_arrays(pts, camera=cam))
    fused = pc.fuse(sides)
    for per_view, expect in ((True, 0.99), (False, None)):
        n = pc.estimate_normals(fused, per_view=per_view).normals
        across = np.abs(n[:, 2])
        if per_view:
            assert (across > math.cos(math.radians(10))).mean() > expect
            # each side faces its own camera: +z for the top sheet, -z for the bottom one
            assert (np.sign(n[:, 2]) == np.where(fused.view == 0, 1, -1)).mean() > 0.99
        else:
            assert (across > math.cos(math.radians(10))).mean() < 0.6
    one = pc.estimate_normals(sides[0]).normals  # one view: unchanged by the option
    np.testing.assert_array_equal(one, pc.estimate_normals(sides[0], per_view=False).normals)


def test_fuse_caps_and_thin() -> None:
    a = pc.PointCloud.from_arrays(np.random.default_rng(0).random((600, 3)))
    with pytest.raises(PointCloudError) as e:
        pc.fuse([a, a], max_points=1000)
    assert e.value.reason == "too_many_points"
    thin = pc.thin(a, 200)
    assert 0 < len(thin) <= 200
    assert set(map(tuple, thin.points)) <= set(map(tuple, a.points))


# -- readers --------------------------------------------------------------------------------------
def _ply_ascii(points: np.ndarray, normals: np.ndarray | None) -> bytes:
    props = "property float x\nproperty float y\nproperty float z\n"
    if normals is not None:
        props += "property float nx\nproperty float ny\nproperty float nz\n"
    head = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\n{props}end_header\n"
    rows = points if normals is None else np.hstack([points, normals])
    return (head + "\n".join(" ".join(f"{v:.6f}" for v in r) for r in rows) + "\n").encode()


def test_read_ply_npy_with_and_without_normals() -> None:
    rng = np.random.default_rng(1)
    p = rng.normal(size=(50, 3))
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    c = pc.read_cloud(_ply_ascii(p, n), "ply")
    np.testing.assert_allclose(c.points, p, atol=1e-5)
    assert c.normals is not None
    np.testing.assert_allclose(c.normals, n, atol=1e-5)
    assert pc.read_cloud(_ply_ascii(p, None), ".PLY").normals is None
    for arr, has_normals in ((p, False), (np.hstack([p, n]), True)):
        buf = io.BytesIO()
        np.save(buf, arr)
        c = pc.read_cloud(buf.getvalue(), "npy")
        assert (c.normals is not None) is has_normals
        assert np.isnan(c.cameras).all()


@needs_open3d
def test_read_pcd() -> None:
    o3d = pc.open3d()
    p = np.random.default_rng(2).random((40, 3))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    for normals in (False, True):
        if normals:
            cloud.normals = o3d.utility.Vector3dVector(np.tile([0.0, 0, 1], (40, 1)))
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "c.pcd"
            o3d.io.write_point_cloud(str(path), cloud, write_ascii=normals)
            c = pc.read_cloud(path.read_bytes(), "pcd")
        np.testing.assert_allclose(c.points, p, atol=1e-6)
        assert (c.normals is not None) is normals
        with tempfile.TemporaryDirectory() as tmp:  # Open3D writes binary PLY
            path = Path(tmp) / "c.ply"
            o3d.io.write_point_cloud(str(path), cloud)
            c = pc.read_cloud(path.read_bytes(), "ply")
        np.testing.assert_allclose(c.points, p, atol=1e-6)
        assert (c.normals is not None) is normals


def test_cloud_refusals() -> None:
    with pytest.raises(PointCloudError) as e:
        pc.read_cloud(b"abc", "xyz")
    assert e.value.reason == "unsupported_format"
    big = _ply_ascii(np.zeros((3, 3)), None).replace(b"vertex 3", b"vertex 99999999")
    with pytest.raises(PointCloudError) as e:
        pc.read_cloud(big, "ply")
    assert e.value.reason == "too_many_points"
    buf = io.BytesIO()
    np.save(buf, np.array([[0.0, np.inf, 0.0]] * 4))
    with pytest.raises(PointCloudError) as e:
        pc.read_cloud(buf.getvalue(), "npy")
    assert e.value.reason == "non_finite"
    buf = io.BytesIO()
    np.save(buf, np.zeros((4, 4)))
    with pytest.raises(PointCloudError, match=r"\(n, 3\)"):
        pc.read_cloud(buf.getvalue(), "npy")
    with pytest.raises(PointCloudError) as e:
        pc.read_cloud(b"x" * 100, "npy", max_bytes=10)
    assert e.value.reason == "too_large"
    with pytest.raises(PointCloudError):
        pc.read_cloud(b"not a numpy file", "npy")


# -- reconstruction and the observed surface ------------------------------------------------------
@needs_open3d
def test_single_view_of_a_sphere_marks_the_unseen_side() -> None:
    """Poisson closes a single view's cap; what it invents is flagged, what was seen is not."""
    sphere = _sphere()
    pose = pc.look_at([0.5, 0, 0], [0, 0, 0])
    depth = pc.render_depth(sphere, pc.BENCH_CAMERA, pose, noise=0.001, seed=1)
    cloud = pc.estimate_normals(pc.cloud_from_depth(depth, pc.BENCH_CAMERA, pose))
    rec = pc.reconstruct(cloud, density_quantile=0.0)
    v = rec.mesh.vertices
    radius = np.linalg.norm(v, axis=1)
    invented = np.abs(radius - R) > 0.003  # not on the true sphere: the lid Poisson adds
    assert invented.sum() > 50
    assert rec.vertex_unobserved[invented].mean() > 0.9
    # the camera sees x > r^2 / D (the limb); nothing behind the centre is claimed seen
    assert not (rec.vertex_unobserved == 0)[v[:, 0] < 0].any()
    visible = v[:, 0] / radius > 0.5
    assert (~rec.vertex_unobserved[visible]).mean() > 0.95
    observed = ~rec.vertex_unobserved
    assert np.abs(radius[observed] - R).mean() < 0.001  # observed surface is on the sphere
    assert 0.3 < rec.observed_share < 0.95
    assert rec.face_unobserved.shape == (rec.mesh.n_faces,)
    # distance to observed: a contact on the seen side is near, the far pole is not
    d = pc.distance_to_observed(cloud, np.array([[R, 0, 0], [-R, 0, 0]]))
    assert d[0] < 0.002 and d[1] > 0.05


@needs_open3d
def test_ball_pivoting_invents_nothing() -> None:
    sphere = _sphere()
    pose = pc.look_at([0.5, 0, 0], [0, 0, 0])
    depth = pc.render_depth(sphere, pc.BENCH_CAMERA, pose)
    cloud = pc.cloud_from_depth(depth, pc.BENCH_CAMERA, pose)
    rec = pc.reconstruct(cloud, method="ball_pivoting")
    assert rec.observed_share > 0.99
    assert (rec.mesh.vertices[:, 0] > 0).all()


def test_reconstruct_refusals() -> None:
    few = pc.PointCloud.from_arrays(np.random.default_rng(0).random((5, 3)))
    with pytest.raises(PointCloudError) as e:
        pc.reconstruct(few)
    assert e.value.reason == "empty"
    with pytest.raises(PointCloudError) as e:
        pc.reconstruct(few, method="marching")
    assert e.value.reason == "invalid_params"


def test_observed_surface_distances() -> None:
    obs = pc.ObservedSurface(np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    np.testing.assert_allclose(obs.distance(np.array([[0.0, 0, 2], [0.9, 0, 0]])), [2.0, 0.1])
    with pytest.raises(PointCloudError):
        pc.ObservedSurface(np.zeros((0, 3)))


# -- completion by revolution ---------------------------------------------------------------------
AXIS_AT = np.array([0.03, -0.02])  # the object's axis is off the world origin


def _cup_profile_mesh():
    """A cup (outer wall, rim, inner wall, base) revolved about a vertical axis at AXIS_AT."""
    prof = np.array([[0.0, 0.0], [0.035, 0.0], [0.04, 0.09], [0.036, 0.09], [0.031, 0.006],
                     [0.0, 0.006]])
    cup = trimesh.creation.revolve(prof, sections=96)
    cup.apply_translation([*AXIS_AT, 0.0])
    return cup


def _view(mesh, azimuth_deg: float = 0.0):
    center = np.array([*AXIS_AT, 0.045])
    a = math.radians(azimuth_deg)
    eye = center + 0.5 * np.array([math.cos(a) * math.cos(math.radians(30)),
                                   math.sin(a) * math.cos(math.radians(30)),
                                   math.sin(math.radians(30))])
    pose = pc.look_at(eye, center)
    depth = pc.render_depth(mesh, pc.BENCH_CAMERA, pose, noise=0.001, seed=3)
    return pc.estimate_normals(pc.cloud_from_depth(depth, pc.BENCH_CAMERA, pose)), eye


def _true_distance(tm: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    m = mesh_from_arrays(tm.vertices, tm.faces)
    return m.closest_points(points).distance


@needs_open3d
def test_revolution_fit_finds_the_axis_from_one_view() -> None:
    cloud, _ = _view(mesh_from_arrays(*_arrays(_cup_profile_mesh())))
    fit = pc.fit_revolution(cloud)
    assert np.linalg.norm(fit.center[:2] - AXIS_AT) < 0.001
    np.testing.assert_allclose(fit.axis, [0, 0, 1])
    assert fit.residual < 0.0015 and fit.inlier_share > 0.25


def _arrays(tm: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(tm.vertices), np.asarray(tm.faces)


@needs_open3d
def test_revolution_completes_the_unseen_side_on_the_true_surface() -> None:
    """One view sees the near outer wall and the far inner wall; revolving adds the far outer
    wall (behind the cup from the camera), every added point near the true surface."""
    tm = _cup_profile_mesh()
    cloud, eye = _view(mesh_from_arrays(*_arrays(tm)))
    done, fit = pc.complete_by_revolution(cloud)
    added = done.points[done.view == done.view.max()]
    assert fit.added > 0.5 * len(cloud) and len(added) > 1000
    assert np.isnan(done.cameras[-1]).all()  # the completion is a view without a camera
    assert _true_distance(tm, added).max() < 0.004
    assert np.percentile(_true_distance(tm, added), 95) < 0.002
    # the far outer wall (beyond the axis from the camera, normal facing away from the axis):
    # none of it is seen, much of it is added
    away = np.asarray(eye[:2] - AXIS_AT)
    away /= np.linalg.norm(away)

    def far_outer(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        rel = points[:, :2] - AXIS_AT
        radial = rel / np.linalg.norm(rel, axis=1, keepdims=True)
        return (rel @ away < -0.02) & (np.einsum("ij,ij->i", normals[:, :2], radial) > 0.5)

    new = done.view == done.view.max()
    assert far_outer(cloud.points, cloud.normals).sum() < 20
    assert far_outer(done.points[new], done.normals[new]).sum() > 300


@needs_open3d
def test_revolution_does_not_ring_a_handle() -> None:
    """A handle is seen over a narrow arc only: it is not revolved into a ring (which would lie
    1-2 cm off the true surface), and the body still is."""
    cup = _cup_profile_mesh()
    handle = trimesh.creation.box([0.012, 0.012, 0.05])
    handle.apply_translation([AXIS_AT[0], AXIS_AT[1] - 0.046, 0.045])
    tm = trimesh.util.concatenate([cup, handle])
    cloud, _ = _view(mesh_from_arrays(*_arrays(tm)), azimuth_deg=-60.0)
    assert (np.linalg.norm(cloud.points[:, :2] - AXIS_AT, axis=1) > 0.045).sum() > 100
    done, fit = pc.complete_by_revolution(cloud)
    added = done.points[done.view == done.view.max()]
    assert len(added) > 1000
    assert _true_distance(tm, added).max() < 0.005
    assert (np.linalg.norm(added[:, :2] - AXIS_AT, axis=1) > 0.045).sum() == 0


@needs_open3d
def test_revolution_leaves_a_flat_sided_object_as_it_is() -> None:
    """A flat-sided bottle (a 90 x 60 mm box with rounded edges): the points one distance from
    the axis lie on two arcs, one each side of a face's middle, so revolving would invent a
    ring up to 15 mm off the true surface; the cloud comes back unchanged and says why. The
    round cup is revolved and reports a small gap."""
    box = trimesh.creation.box([0.09, 0.06, 0.2])
    box = box.subdivide().subdivide().subdivide()
    box.apply_translation([*AXIS_AT, 0.1])
    cloud, _ = _view(mesh_from_arrays(*_arrays(box)), azimuth_deg=20.0)
    done, fit = pc.complete_by_revolution(cloud)
    assert not fit.round and fit.azimuth_gap_deg is not None
    assert fit.azimuth_gap_deg > pc.ROUND_GAP_DEG
    assert fit.added == 0 and len(done) == len(cloud)
    np.testing.assert_array_equal(done.points, cloud.points)
    assert fit.to_json()["round"] is False
    cup_cloud, _ = _view(mesh_from_arrays(*_arrays(_cup_profile_mesh())))
    _, cup_fit = pc.complete_by_revolution(cup_cloud)
    assert cup_fit.round and cup_fit.azimuth_gap_deg is not None
    assert cup_fit.azimuth_gap_deg < pc.ROUND_GAP_DEG and cup_fit.added > 0
    # two opposite views fused: a cell of the round cup lies on two arcs, one per view; each
    # view's arc is whole, so the cup stays round
    back, _ = _view(mesh_from_arrays(*_arrays(_cup_profile_mesh())), azimuth_deg=180.0)
    _, both = pc.complete_by_revolution(pc.fuse([cup_cloud, back]))
    assert both.round and both.azimuth_gap_deg is not None
    assert both.azimuth_gap_deg < pc.ROUND_GAP_DEG


@needs_open3d
def test_reconstruct_counts_only_the_given_observed_points_as_seen() -> None:
    tm = _cup_profile_mesh()
    cloud, _ = _view(mesh_from_arrays(*_arrays(tm)))
    done, _ = pc.complete_by_revolution(cloud)
    shaped = pc.reconstruct(done, observed=cloud)
    counted = pc.reconstruct(done)
    assert shaped.mesh.n_vertices == counted.mesh.n_vertices  # the same surface
    assert counted.observed_share > shaped.observed_share + 0.2
    assert counted.observed_share > 0.8


def test_revolution_fit_needs_normals() -> None:
    bare = pc.PointCloud.from_arrays(np.random.default_rng(0).random((50, 3)))
    with pytest.raises(PointCloudError) as e:
        pc.fit_revolution(bare)
    assert e.value.reason == "empty"


def _tilted_cup(tilt_deg: float) -> tuple[trimesh.Trimesh, np.ndarray]:
    """The profile cup tilted about the x axis through its base centre, and its axis."""
    tm = _cup_profile_mesh()
    base = np.array([*AXIS_AT, 0.0])
    turn = trimesh.transformations.rotation_matrix(math.radians(tilt_deg), [1, 0, 0], base)
    tm.apply_transform(turn)
    return tm, turn[:3, :3] @ np.array([0.0, 0.0, 1.0])


@needs_open3d
def test_axis_direction_is_fitted_without_an_up_axis() -> None:
    """The line-complex fit finds the axis of a cup seen upright and tilted by 25 degrees."""
    for tilt in (0.0, 25.0):
        tm, true = _tilted_cup(tilt)
        cloud, _ = _view(mesh_from_arrays(*_arrays(tm)))
        axis, share = pc.fit_axis_direction(cloud)
        assert np.degrees(np.arccos(min(1.0, abs(float(axis @ true))))) < 2.0, tilt
        assert share > 0.25


@needs_open3d
def test_revolution_checks_the_up_axis_and_revolves_about_a_tilted_one() -> None:
    """A camera pose that does not stand the cup upright (tilted 25 degrees): the completion
    notices (``fitted``, ``tilt_deg``) and revolves about the fitted axis, so the added points
    lie on the true surface; revolving about +z regardless (``check_axis=False``) puts them far
    off it. Upright, the check changes nothing."""
    tm, true = _tilted_cup(25.0)
    cloud, _ = _view(mesh_from_arrays(*_arrays(tm)))
    done, fit = pc.complete_by_revolution(cloud)
    assert fit.fitted and 20.0 < fit.tilt_deg < 30.0
    assert np.degrees(np.arccos(min(1.0, abs(float(fit.axis @ true))))) < 2.0
    added = done.points[done.view == done.view.max()]
    assert len(added) > 1000
    assert np.percentile(_true_distance(tm, added), 95) < 0.003
    blind, bfit = pc.complete_by_revolution(cloud, check_axis=False)
    assert not bfit.fitted and bfit.tilt_deg is None
    blind_added = blind.points[blind.view == blind.view.max()]
    assert np.percentile(_true_distance(tm, blind_added), 95) > 0.005
    upright = _view(mesh_from_arrays(*_arrays(_cup_profile_mesh())))[0]
    a, fa = pc.complete_by_revolution(upright)
    b, fb = pc.complete_by_revolution(upright, check_axis=False)
    assert not fa.fitted and fa.tilt_deg is not None and fa.tilt_deg < 2.0
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(fa.axis, [0.0, 0.0, 1.0])
