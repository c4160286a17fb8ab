"""POST /adapt and /retrieve with real input: any pose (upright=auto), any unit, point clouds."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from tests.service.conftest import REPO, assert_problem, post_demo

LIBRARY = REPO / "seed_data" / "library"
NEW_MUG = LIBRARY / "mug" / "mug_2007_01.ply"


@pytest.fixture
def mug_demo(client) -> int:
    name = "mug/mug_2007_00"
    r = post_demo(client, mesh=(LIBRARY / f"{name}.ply").read_bytes(), filename="d.ply",
                  grasps=json.loads((LIBRARY / f"{name}.grasp.json").read_text()),
                  name=name, category="mug")
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _mesh_bytes(tm: trimesh.Trimesh) -> bytes:
    buf = io.BytesIO()
    tm.export(buf, file_type="ply")
    return buf.getvalue()


def _transformed(t: np.ndarray) -> tuple[trimesh.Trimesh, bytes]:
    tm = trimesh.load(NEW_MUG, process=False)
    tm.apply_transform(t)
    return tm, _mesh_bytes(tm)


def _adapt(client, mesh: bytes, **data):
    return client.post("/adapt", files={"mesh": ("new.ply", mesh)},
                       data={k: str(v) for k, v in data.items()})


def test_upright_auto_adapts_a_turned_mug_and_answers_in_its_frame(client, mug_demo):
    t = np.eye(4)
    t[:3, :3] = Rotation.random(random_state=np.random.default_rng(7)).as_matrix()
    t[:3, 3] = [0.2, 0.1, -0.3]
    tm, data = _transformed(t)
    r = _adapt(client, data, upright="auto", demo_id=mug_demo, k=1)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["options"]["upright"] == "auto"
    result = out["result"]
    assert result["success"], [a["reason"] for a in result["attempts"]]
    a = result["alignment"]
    assert 0.0 <= a["confidence"] <= 1.0 and isinstance(a["symmetric"], bool)
    # the rotation found undoes the upload's tilt
    up = np.asarray(a["rotation"]) @ (t[:3, :3] @ [0.0, 0.0, 1.0])
    assert up[2] > np.cos(np.radians(10))
    # contacts on the uploaded (turned) surface
    p = np.array([c["position"] for c in result["grasp"]["contacts"]])
    _, dist, _ = trimesh.proximity.closest_point(tm, p)
    assert dist.max() < 1e-6


def test_upright_auto_is_the_default_and_leaves_an_upright_mug_upright(client, mug_demo):
    r = _adapt(client, NEW_MUG.read_bytes(), demo_id=mug_demo, k=1)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["options"]["upright"] == "auto"
    result = out["result"]
    assert result["success"], [a["reason"] for a in result["attempts"]]
    assert result["alignment"] is not None and result["alignment"]["tilt_deg"] < 5
    as_is = _adapt(client, NEW_MUG.read_bytes(), demo_id=mug_demo, k=1, upright="as_is").json()
    assert as_is["options"]["upright"] == "as_is" and as_is["result"]["alignment"] is None


def test_openapi_documents_the_defaults_of_upright(client):
    spec = client.get("/openapi.json").json()
    body = spec["paths"]["/adapt"]["post"]["requestBody"]["content"]["multipart/form-data"]
    ref = body["schema"]["$ref"].rsplit("/", 1)[-1]
    field = spec["components"]["schemas"][ref]["properties"]["upright"]
    # no single default: auto for meshes and clouds, as_is for depth images (default_upright)
    assert field.get("default") is None
    assert "auto for mesh and cloud uploads" in field["description"]
    assert "as_is for depth images" in field["description"]


def test_upright_auto_is_refused_as_unknown_elsewhere(client, mug_demo):
    assert_problem(_adapt(client, NEW_MUG.read_bytes(), upright="turned"), 422,
                   "validation-error")


def _scaled(factor: float) -> tuple[trimesh.Trimesh, bytes]:
    return _transformed(np.diag([factor, factor, factor, 1.0]))


def _diagonal(factor: float) -> float:
    tm = trimesh.load(NEW_MUG, process=False)
    return float(np.linalg.norm(np.ptp(tm.vertices, axis=0))) * factor


@pytest.mark.parametrize(("target", "unit"), [
    (1.49, "m"), (1.51, "cm"),        # the metres / centimetres boundary (diagonal 1.5)
    (63.0, "cm"), (63.4, "mm"),       # centimetres / millimetres (63.2)
    (1499.0, "mm"),                   # the largest millimetre object
])
def test_units_auto_on_both_sides_of_each_threshold(client, mug_demo, target, unit):
    factor = target / _diagonal(1.0)
    tm, data = _scaled(factor)
    r = client.post("/retrieve", files={"mesh": ("q.ply", data)}, data={"k": "1"})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["units"]["unit"] == unit
    assert (out["warnings"] == []) == (unit == "m")
    assert out["candidates"][0]["demo_id"] == mug_demo


@pytest.mark.parametrize("target", [0.0099, 1501.0])
def test_units_auto_refuses_implausible_sizes_naming_them(client, mug_demo, target):
    _, data = _scaled(target / _diagonal(1.0))
    for path in ("/retrieve", "/adapt"):
        r = client.post(path, files={"mesh": ("q.ply", data)}, data={"k": "1"})
        body = assert_problem(r, 422, "mesh-implausible-size")
        assert f"{target:.4g}" in body["detail"]


def test_adapt_in_millimetres_answers_in_millimetres(client, mug_demo):
    tm, data = _scaled(1000.0)
    r = _adapt(client, data, demo_id=mug_demo, k=1)
    assert r.status_code == 200, r.text
    result = r.json()["result"]
    assert result["success"] and result["units"]["unit"] == "mm"
    assert any("millimetres" in w for w in result["warnings"])
    p = np.array([c["position"] for c in result["grasp"]["contacts"]])
    _, dist, _ = trimesh.proximity.closest_point(tm, p)
    assert dist.max() < 1e-3  # on the millimetre surface (within a micrometre, in mm)
    explicit = _adapt(client, data, demo_id=mug_demo, k=1, units="m")
    assert_problem(explicit, 422, "mesh-implausible-size")
    ok = _adapt(client, data, demo_id=mug_demo, k=1, units="mm").json()["result"]
    assert ok["units"]["warning"] is None and ok["warnings"] == []


# -- point clouds ----------------------------------------------------------------------------------
pc = pytest.importorskip("graspcore.pointcloud")


def _open3d_or_skip() -> None:
    try:
        pc.open3d()
    except Exception:  # noqa: BLE001
        pytest.skip("the pointcloud extra (Open3D) is not installed")


def _new_mug_mesh():
    from graspcore.mesh_io import load_mesh

    return load_mesh(NEW_MUG.read_bytes(), "ply")


def _depth_views(n: int = 2):
    mesh = _new_mug_mesh()
    poses = pc.ring_poses(mesh.area_centroid, distance=0.5, n=8, elevation_deg=30.0)[
        [0, 4][:n]]
    images = [pc.encode_depth_png(pc.render_depth(mesh, pc.BENCH_CAMERA, p, noise=0.001,
                                                  seed=i)) for i, p in enumerate(poses)]
    cam = pc.BENCH_CAMERA
    intr = json.dumps({"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy})
    return mesh, images, intr, json.dumps([p.tolist() for p in poses])


def test_depth_images_as_16_bit_png_adapt_on_the_reconstruction(client, mug_demo):
    _open3d_or_skip()
    mesh, images, intr, poses = _depth_views(2)
    files = [("depth", (f"view{i}.png", img, "image/png")) for i, img in enumerate(images)]
    r = client.post("/adapt", files=files, data={"intrinsics": intr, "camera_pose": poses,
                                                 "demo_id": str(mug_demo), "k": "1"})
    assert r.status_code == 200, r.text
    out = r.json()
    # camera poses put depth images in the world frame: taken as they stand by default
    assert out["options"]["upright"] == "as_is" and out["result"]["alignment"] is None
    rec = out["result"]["reconstruction"]
    assert rec["method"] == "poisson" and rec["points"] > 10_000
    assert 0.5 < rec["observed_share"] <= 1.0
    assert out["result"]["grasp"] is not None
    # the adaptation ran on the reconstructed surface, in the cameras' world frame: the
    # contacts are near the true mug
    p = np.array([c["position"] for c in out["result"]["grasp"]["contacts"]])
    assert mesh.closest_points(p).distance.max() < 0.03
    observed = out["result"]["observed"]
    assert len(observed["distance_to_observed"]) == len(p)
    if out["result"]["success"]:  # contacts only on observed surface
        assert max(observed["distance_to_observed"]) <= observed["support"]
        assert 0 < observed["confidence"] <= 1
    assert all("distance_to_observed" in a for a in out["result"]["attempts"])
    # the view draws the observed points and the unobserved surface, faded
    html = client.get(f"/adaptations/{out['id']}/view").text
    assert "observed points" in html and "new (unobserved" in html
    png = client.get(f"/adaptations/{out['id']}/image.png")
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"


def test_npy_cloud_upload(client, mug_demo):
    _open3d_or_skip()
    mesh = _new_mug_mesh()
    rng = np.random.default_rng(0)
    from graspcore.alignment import sample_surface

    pts = sample_surface(mesh, 20_000, rng)
    buf = io.BytesIO()
    np.save(buf, pts)
    r = client.post("/adapt", files={"cloud": ("c.npy", buf.getvalue())},
                    data={"demo_id": str(mug_demo), "k": "1",
                          "reconstruction": "poisson"})
    assert r.status_code == 200, r.text
    assert r.json()["result"]["reconstruction"]["points"] == 20_000


def test_point_cloud_form_errors_are_problems(client, mug_demo):
    _, images, intr, poses = _depth_views(1)
    one = [("depth", ("v.png", images[0], "image/png"))]
    assert_problem(client.post("/adapt", files=one, data={"camera_pose": poses}), 422,
                   "validation-error")  # intrinsics missing
    assert_problem(client.post("/adapt", files=one, data={
        "intrinsics": json.dumps({"fx": -1, "fy": 1, "cx": 0, "cy": 0}), "camera_pose": poses}),
        422, "cloud-invalid-intrinsics")
    two_poses = json.dumps([np.eye(4).tolist(), np.eye(4).tolist()])
    assert_problem(client.post("/adapt", files=one, data={
        "intrinsics": intr, "camera_pose": two_poses}), 422, "cloud-invalid-pose")
    skew = np.eye(4)
    skew[0, 1] = 0.5
    assert_problem(client.post("/adapt", files=one, data={
        "intrinsics": intr, "camera_pose": json.dumps(skew.tolist())}), 422,
        "cloud-invalid-pose")
    assert_problem(client.post("/adapt", files=[("depth", ("v.jpg", images[0], "image/jpeg"))],
                               data={"intrinsics": intr, "camera_pose": poses}), 415,
                   "cloud-unsupported-format")
    both = client.post("/adapt", files={"mesh": ("m.ply", NEW_MUG.read_bytes()),
                                        "cloud": ("c.npy", b"x")})
    assert_problem(both, 422, "validation-error")
    assert_problem(client.post("/adapt", data={"k": "1"}), 422, "validation-error")
    garbage = client.post("/adapt", files={"cloud": ("c.npy", b"not an npy file")},
                          data={"demo_id": str(mug_demo)})
    assert_problem(garbage, 422, "cloud-unparsable")


def test_openapi_documents_the_point_cloud_fields(client):
    spec = client.get("/openapi.json").json()
    body = spec["paths"]["/adapt"]["post"]["requestBody"]["content"]["multipart/form-data"]
    ref = body["schema"]["$ref"].rsplit("/", 1)[-1]
    props = spec["components"]["schemas"][ref]["properties"]
    for name in ("mesh", "cloud", "depth", "intrinsics", "camera_pose", "reconstruction",
                 "units", "upright"):
        assert props[name].get("description"), name
    assert "fx" in props["intrinsics"]["description"]
    assert "auto" in str(props["upright"])


def test_a_cloud_job_reconstructs_its_cloud_once():
    """The query's reconstruction goes on to the adaptation (no second Poisson solve, even in
    another worker process), and a process reads a bundle it reconstructed from its cache."""
    _open3d_or_skip()
    from graspcore.constants import LIMITS
    from service.catalog.records import StoredCandidate, StoredDemo, StoredGrasp
    from service.jobs import compute, uploads
    from service.jobs.requests import AdaptRequest

    _, images, intr, poses = _depth_views(1)
    cam = json.loads(intr)
    bundle = uploads.CloudUpload(
        kind="depth", files=((images[0], "png"),),
        intrinsics=(cam["fx"], cam["fy"], cam["cx"], cam["cy"]),
        poses=tuple(tuple(tuple(r) for r in p) for p in json.loads(poses))).to_bytes()
    uploads.clear_reconstruction_cache()
    n0 = uploads.reconstructions_run
    facts = compute.mesh_facts(data=bundle, fmt=uploads.CLOUD_FORMAT, limits=LIMITS)
    q = compute.query_descriptor(data=bundle, fmt=uploads.CLOUD_FORMAT, limits=LIMITS)
    assert uploads.reconstructions_run == n0 + 1  # the query read the validation's result
    assert q.content_hash == facts["content_hash"] and q.reconstructed is not None
    uploads.clear_reconstruction_cache()  # as if the adaptation ran in another worker
    name = "mug/mug_2007_00"
    grasps = json.loads((LIBRARY / f"{name}.grasp.json").read_text())
    demo = StoredDemo(demo_id=1, name=name, category="mug", content_hash="d",
                      mesh=(LIBRARY / f"{name}.ply").read_bytes(), mesh_format="ply",
                      grasps=tuple(StoredGrasp(g.get("label", ""), tuple(g["contacts"]))
                                   for g in grasps))
    out = compute.adapt(data=bundle, fmt=uploads.CLOUD_FORMAT,
                        candidates=[StoredCandidate(demo, 0.0)], request=AdaptRequest(k=1),
                        limits=LIMITS, demo_samples=60, cleaned=(q.vertices, q.faces),
                        reconstructed=q.reconstructed)
    assert uploads.reconstructions_run == n0 + 1
    rec = out.result["reconstruction"]
    assert rec["vertices"] == len(q.vertices) and rec["points"] > 1000
    assert len(out.result["observed"]["distance_to_observed"]) > 0
    # without the query's surface the adaptation reconstructs (once) and gets the same result
    again = compute.adapt(data=bundle, fmt=uploads.CLOUD_FORMAT,
                          candidates=[StoredCandidate(demo, 0.0)], request=AdaptRequest(k=1),
                          limits=LIMITS, demo_samples=60)
    assert uploads.reconstructions_run == n0 + 2
    assert again.result["reconstruction"]["vertices"] == rec["vertices"]
    def timeless(g):
        return {k: v for k, v in g.items() if k != "seconds"}

    assert timeless(again.result["grasp"]) == timeless(out.result["grasp"])
