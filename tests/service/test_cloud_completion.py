"""POST /adapt ``complete``: completion by revolution of a partial cloud, and the honesty of
the result about contacts on inferred surface (issue 18)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.service.conftest import REPO, assert_problem, post_demo

pc = pytest.importorskip("graspcore.pointcloud")

BOTTLES = REPO / "seed_data" / "library" / "bottle"
TOLERANCE = 0.005


def _open3d_or_skip() -> None:
    try:
        pc.open3d()
    except Exception:  # noqa: BLE001
        pytest.skip("the pointcloud extra (Open3D) is not installed")


@pytest.fixture
def bottle_demo(client) -> int:
    name = "bottle_2007_00"
    r = post_demo(client, mesh=(BOTTLES / f"{name}.ply").read_bytes(), filename="d.ply",
                  grasps=json.loads((BOTTLES / f"{name}.grasp.json").read_text()),
                  name=f"bottle/{name}", category="bottle")
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _one_view(view: int = 0):
    """One 640x480 depth image (1 mm noise, seeded) of a new bottle, its camera, and the
    observed points back-projected independently of the service."""
    from graspcore.mesh_io import load_mesh

    mesh = load_mesh((BOTTLES / "bottle_2007_01.ply").read_bytes(), "ply")
    pose = pc.ring_poses(mesh.area_centroid, distance=0.5, n=8, elevation_deg=30.0)[view]
    cam = pc.BENCH_CAMERA
    png = pc.encode_depth_png(pc.render_depth(mesh, cam, pose, noise=0.001, seed=view))
    seen = pc.cloud_from_depth(pc.read_depth(png, "png"), cam, pose).points
    intr = json.dumps({"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy})
    return mesh, png, intr, json.dumps(pose.tolist()), seen


def _post(client, png, intr, pose, **data):
    return client.post("/adapt", files=[("depth", ("v.png", png, "image/png"))],
                       data={"intrinsics": intr, "camera_pose": pose,
                             **{k: str(v) for k, v in data.items()}})


def test_complete_bad_value_is_a_422_problem(client, bottle_demo):
    _, png, intr, pose, _ = _one_view()
    r = _post(client, png, intr, pose, complete="mirror", demo_id=bottle_demo)
    assert_problem(r, 422, "validation-error")
    assert "complete" in r.text
    # a mesh upload has nothing to complete
    mesh = client.post("/adapt", files={"mesh": ("m.ply", (BOTTLES / "bottle_2007_01.ply")
                                                 .read_bytes())},
                       data={"complete": "revolution", "demo_id": str(bottle_demo)})
    assert_problem(mesh, 422, "validation-error")


def test_openapi_declares_complete_and_the_honesty_fields(client):
    spec = client.get("/openapi.json").json()
    body = spec["paths"]["/adapt"]["post"]["requestBody"]["content"]["multipart/form-data"]
    ref = body["schema"]["$ref"].rsplit("/", 1)[-1]
    field = spec["components"]["schemas"][ref]["properties"]["complete"]
    assert field["enum"] == ["none", "revolution"] and field["default"] == "none"
    assert "inferred" in field["description"] and "observed" in field["description"]
    schemas = spec["components"]["schemas"]
    contact = schemas["AdaptedContactResult"]["properties"]
    assert {"distance_to_observed", "observed"} <= set(contact)
    completion = schemas["CompletionResult"]["properties"]
    assert {"method", "axis", "revolved_share", "contacts_inferred",
            "observed_tolerance", "axis_tilt_deg", "axis_fitted"} <= set(completion)
    assert "completion" in schemas["AdaptationResult"]["properties"]


def _check_flags(result, seen):
    """Every contact's observed flag and distance agree with a direct nearest-point
    computation against the back-projected depth image."""
    from scipy.spatial import cKDTree

    tree = cKDTree(seen)
    n = 0
    for g in [result["grasp"], *result["grasps"]]:
        for c in g["contacts"]:
            d = float(tree.query(c["position"])[0])
            assert c["distance_to_observed"] == pytest.approx(d, abs=1e-9)
            assert c["observed"] == (d <= TOLERANCE)
            n += 1
    return n


def test_one_depth_view_completed_by_revolution_adapts_and_says_where_it_touches(
        client, bottle_demo):
    _open3d_or_skip()
    mesh, png, intr, pose, seen = _one_view()
    # the neck grasp: a single view sees half of the neck; the demo's neck contacts go round it
    r = _post(client, png, intr, pose, complete="revolution", demo_id=bottle_demo, k=1,
              seed=3, label="neck")
    assert r.status_code == 200, r.text
    assert r.json()["options"]["complete"] == "revolution"  # the job's options say it
    result = r.json()["result"]
    assert result["success"], [a["reason"] for a in result["attempts"]]
    comp = result["completion"]
    assert comp["method"] == "revolution" and comp["observed_tolerance"] == TOLERANCE
    assert comp["axis"] == pytest.approx([0.0, 0.0, 1.0], abs=1e-9)
    # the camera pose stands the bottle upright: the axis check agrees with +z
    assert comp["axis_fitted"] is False and comp["axis_tilt_deg"] < 10.0
    assert not [w for w in result["warnings"] if "fitted axis" in w]
    # the fitted axis passes through the bottle's own axis (its area centroid's x, y)
    assert np.hypot(*(np.array(comp["center"][:2]) - mesh.area_centroid[:2])) < 0.005
    assert 0.0 < comp["revolved_share"] <= 1.0 and comp["added_points"] > 1000
    assert _check_flags(result, seen) >= len(result["grasp"]["contacts"])
    flags = [c["observed"] for c in result["grasp"]["contacts"]]
    assert comp["contacts"] == len(flags)
    assert comp["contacts_inferred"] == flags.count(False)
    assert comp["contacts_inferred"] >= 1  # it touches the unseen side, and says so
    assert [w for w in result["warnings"] if "inferred surface completed by revolution" in w]
    # wherever it touches, it touches the real bottle (within 5 mm of its true surface)
    p = np.array([c["position"] for c in result["grasp"]["contacts"]])
    assert mesh.closest_points(p).distance.max() < 0.005
    # the attempts' and the summary's distances are to the observed points too
    assert result["observed"]["distance_to_observed"] == pytest.approx(
        [c["distance_to_observed"] for c in result["grasp"]["contacts"]], abs=1e-9)
    # same seed, same answer
    again = _post(client, png, intr, pose, complete="revolution", demo_id=bottle_demo, k=1,
                  seed=3, label="neck").json()["result"]
    assert again["grasp"]["contacts"] == result["grasp"]["contacts"]
    assert again["completion"] == comp


def test_without_completion_contacts_are_flagged_too(client, bottle_demo):
    _open3d_or_skip()
    _, png, intr, pose, seen = _one_view()
    r = _post(client, png, intr, pose, demo_id=bottle_demo, k=1, label="neck")
    assert r.status_code == 200, r.text
    assert r.json()["options"]["complete"] == "none"
    result = r.json()["result"]
    # without completion no contact may be on the unseen half of the neck: an accepted grasp
    # touches observed surface only (since the snapping respects the observed mask it can be
    # found on the seen half; before, a contact snapped onto the unseen half and was refused)
    assert result["completion"]["method"] == "none"
    assert result["completion"]["axis"] is None
    observed = result["observed"]
    if result["success"]:
        assert max(observed["distance_to_observed"]) <= observed["support"]
    if result["grasp"] is not None:
        _check_flags(result, seen)


def test_a_tilted_completion_is_reported_and_warned():
    """When the completion found the object tilted (it revolved about a fitted axis, not
    +z), the result says so (axis_fitted, axis_tilt_deg) and warns."""
    from graspcore.mesh_io import mesh_from_arrays
    from service.jobs.uploads import LoadedUpload, annotate_result

    cloud = pc.PointCloud.from_arrays(np.random.default_rng(0).random((30, 3)))
    mesh = mesh_from_arrays(np.eye(3), np.array([[0, 1, 2]]))
    axis = np.array([0.0, np.sin(np.radians(25)), np.cos(np.radians(25))])
    for fitted in (True, False):
        fit = pc.Revolution(center=np.zeros(3), axis=axis if fitted else np.array([0, 0, 1.0]),
                            residual=0.001, inlier_share=0.4, tilt_deg=25.0, fitted=fitted)
        loaded = LoadedUpload(mesh, cloud, complete="revolution", revolution=fit)
        out = annotate_result({"grasp": None, "grasps": [], "warnings": []}, loaded)
        assert out["completion"]["axis_fitted"] is fitted
        assert out["completion"]["axis_tilt_deg"] == 25.0
        warned = [w for w in out["warnings"] if "25 degrees from +z" in w]
        assert bool(warned) is fitted


def test_stored_options_without_complete_read_as_none():
    """Jobs stored before ``complete`` was in the options read back as ``none``."""
    from service.jobs.requests import AdaptRequest

    old = AdaptRequest().to_options()
    del old["complete"]
    assert AdaptRequest.from_options(old).complete == "none"
    assert AdaptRequest(complete="revolution").to_options()["complete"] == "revolution"


# -- graspdb adapt --complete ---------------------------------------------------------------------
def _cli(tmp_path, *extra: str):
    from typer.testing import CliRunner

    from service.cli import app

    _, png, intr, pose, _ = _one_view()
    (tmp_path / "v.png").write_bytes(png)
    return CliRunner().invoke(app, [
        "adapt", "--depth", str(tmp_path / "v.png"), "--intrinsics", intr, "--camera-pose",
        pose, "--demo-mesh", str(BOTTLES / "bottle_2007_00.ply"), "--grasp",
        str(BOTTLES / "bottle_2007_00.grasp.json"), "-k", "1", "--seed", "3", *extra])


def test_cli_complete_revolution_json_and_text(tmp_path):
    _open3d_or_skip()
    _, _, _, _, seen = _one_view()
    r = _cli(tmp_path, "--complete", "revolution", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["completion"]["method"] == "revolution"
    assert _check_flags(out, seen) > 0
    assert out["completion"]["contacts_inferred"] == [
        c["observed"] for c in out["grasp"]["contacts"]].count(False)
    text = _cli(tmp_path, "--complete", "revolution")
    assert text.exit_code == 0, text.output
    assert "completion revolution: axis" in text.stdout
    n_marked = text.stdout.count(" observed (") + text.stdout.count(" INFERRED (")
    assert n_marked == len(out["grasp"]["contacts"])


def test_cli_complete_bad_value_is_exit_2(tmp_path):
    r = _cli(tmp_path, "--complete", "mirror")
    assert r.exit_code == 2 and "--complete" in r.output


def test_cli_server_sends_complete_and_prints_the_flags(tmp_path, monkeypatch):
    """``--server``: the option goes into the form, and the served flags are printed."""
    import service.cli.adapt as cli_adapt

    sent = {}
    contact = {"vertex": 1, "position": [0.0, 0.0, 0.1], "normal": [1.0, 0.0, 0.0],
               "distance_to_observed": 0.02, "observed": False}
    served = {"id": "a" * 32, "status": "succeeded", "result": {
        "attempts": [], "grasp": {"final_epsilon": 0.1, "contacts": [contact]}, "demo_id": 1,
        "warnings": ["1 of 1 contacts lie on inferred surface completed by revolution"],
        "completion": {"method": "revolution", "axis": [0.0, 0.0, 1.0], "revolved_share": 0.9,
                       "contacts": 1, "contacts_inferred": 1, "observed_tolerance": 0.005}}}

    def fake_call(server, method, path, **kw):
        if method == "POST":
            sent.update(kw["data"])
        return served

    monkeypatch.setattr(cli_adapt, "call", fake_call)
    monkeypatch.setattr(cli_adapt, "server_figures", lambda *a, **k: None)
    _, png, intr, pose, _ = _one_view()
    (tmp_path / "v.png").write_bytes(png)
    from typer.testing import CliRunner

    from service.cli import app

    r = CliRunner().invoke(app, ["adapt", "--depth", str(tmp_path / "v.png"), "--intrinsics",
                                 intr, "--camera-pose", pose, "--server", "http://x",
                                 "--complete", "revolution"])
    assert r.exit_code == 0, r.output
    assert sent["complete"] == "revolution"
    assert "INFERRED (0.0200 to nearest observed point)" in r.stdout
    assert "completion revolution: axis" in r.stdout and "warning    1 of 1" in r.stdout
