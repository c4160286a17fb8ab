"""POST /adapt gripper=..., the stored gripper grasp and its exports (grasp.json, grasp.npy)."""

from __future__ import annotations

import io
import typing

import numpy as np
import pytest

from graspcore.grippers import GRIPPERS
from service.jobs.requests import GripperName
from tests.service.conftest import assert_problem
from tests.service.test_adapt import _adapt, demos  # noqa: F401  (the fixture)


def test_the_gripper_enums_are_the_registry() -> None:
    from service.schemas import GripperIn

    assert set(typing.get_args(GripperName)) == set(GRIPPERS)
    assert set(typing.get_args(GripperIn.model_fields["model"].annotation)) == set(GRIPPERS)


@pytest.fixture
def adapted(client, demos):  # noqa: F811
    r = _adapt(client, k=2, gripper="parallel_jaw")
    assert r.status_code == 200, r.text
    return r.json()


def test_adapt_with_a_gripper_stores_its_configuration(client, adapted) -> None:
    assert adapted["options"]["gripper"] == "parallel_jaw"
    result = adapted["result"]
    g = result["gripper"]
    assert g is not None and g["model"] == "parallel_jaw" and g["frame"] == "object"
    if result["success"]:
        assert g["valid"] and g["failure"] is None
    pose = np.array(g["pose"])
    np.testing.assert_allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-9)
    # as_is: the object frame is the upload's
    np.testing.assert_allclose(g["upload"]["pose"], g["pose"], atol=1e-12)
    assert client.get(f"/adaptations/{adapted['id']}").json() == adapted


def test_grasp_json_and_npy_export_the_upload_frame(client, adapted) -> None:
    g = adapted["result"]["gripper"]
    if not g["valid"]:
        pytest.skip("this machine's adaptation found no valid gripper grasp")
    r = client.get(f"/adaptations/{adapted['id']}/grasp.json")
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["frame"] == "upload" and doc["model"] == "parallel_jaw"
    assert doc["pose"] == g["upload"]["pose"] and doc["width"] == g["width"]
    row = doc["graspnet"]
    pose = np.array(doc["pose"])
    # graspnetAPI's frame: x approach, y closing, z = x x y
    rot = np.array(row["rotation"])
    np.testing.assert_allclose(rot[:, 0], pose[:3, 2])
    np.testing.assert_allclose(rot[:, 1], pose[:3, 0])
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-9)
    assert row["translation"] == pose[:3, 3].tolist() and row["width"] == doc["width"]
    assert row["score"] == doc["epsilon"] and len(row["array"]) == 16
    r = client.get(f"/adaptations/{adapted['id']}/grasp.npy")
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    poses = np.load(io.BytesIO(r.content), allow_pickle=False)
    assert poses.shape == (2, 4, 4) and poses.dtype == np.float64
    np.testing.assert_allclose(poses[0], doc["pose"])
    np.testing.assert_allclose(poses[1], doc["pre_grasp"])


def test_no_gripper_grasp_is_a_404(client, demos) -> None:  # noqa: F811
    out = _adapt(client, k=1).json()
    assert out["result"]["gripper"] is None
    assert out["options"]["gripper"] is None
    for ext in ("json", "npy"):
        assert_problem(client.get(f"/adaptations/{out['id']}/grasp.{ext}"), 404, "not-found")
    assert_problem(client.get(f"/adaptations/{'0' * 32}/grasp.json"), 404, "not-found")


def test_an_unknown_gripper_is_a_422(client, demos) -> None:  # noqa: F811
    assert_problem(_adapt(client, gripper="vacuum"), 422, "validation-error")


def test_openapi_declares_the_field_and_the_exports(client) -> None:
    spec = client.get("/openapi.json").json()
    form = spec["paths"]["/adapt"]["post"]["requestBody"]["content"]["multipart/form-data"]
    ref = form["schema"]["$ref"].rsplit("/", 1)[1]
    field = spec["components"]["schemas"][ref]["properties"]["gripper"]
    assert all(repr(name) in str(field) for name in GRIPPERS)  # every name in the enum
    for ext, media in (("json", "application/json"), ("npy", "application/octet-stream")):
        op = spec["paths"][f"/adaptations/{{adaptation_id}}/grasp.{ext}"]["get"]
        assert media in op["responses"]["200"]["content"]
        assert "application/problem+json" in op["responses"]["404"]["content"]
    assert "gripper" in spec["components"]["schemas"]["AdaptationResult"]["properties"]
    assert "GripperGraspResult" in spec["components"]["schemas"]


def test_the_view_draws_the_gripper(client, adapted) -> None:
    if not adapted["result"]["gripper"]["valid"]:
        pytest.skip("this machine's adaptation found no valid gripper grasp")
    r = client.get(f"/adaptations/{adapted['id']}/view")
    assert r.status_code == 200 and "gripper (closed)" in r.text
    assert "gripper pre-grasp" in r.text
