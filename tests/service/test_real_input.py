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


def test_upright_auto_is_refused_as_unknown_elsewhere(client, mug_demo):
    assert_problem(_adapt(client, NEW_MUG.read_bytes(), upright="turned"), 422,
                   "validation-error")
