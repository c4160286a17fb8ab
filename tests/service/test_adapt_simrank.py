"""POST /adapt simulate_rank=N: the accepted grasps ranked by seeded MuJoCo trials."""

from __future__ import annotations

import pytest

from service.jobs.requests import SIMULATE_RANK_FORM_MAX, AdaptRequest
from tests.service.conftest import assert_problem, configure
from tests.service.test_adapt import _adapt, demos  # noqa: F401  (the fixture)

pytest.importorskip("mujoco")


@pytest.mark.parametrize("value", ["-1", str(SIMULATE_RANK_FORM_MAX + 1), "2.5", "many"])
def test_out_of_range_simulate_rank_is_422(client, value) -> None:
    body = assert_problem(_adapt(client, gripper="parallel_jaw", simulate_rank=value), 422,
                          "validation-error")
    assert any("simulate_rank" in e["loc"] for e in body["errors"]), body


@pytest.mark.parametrize("gripper", [None, "three_finger"])
def test_simulate_rank_needs_a_parallel_jaw(client, gripper) -> None:
    data = {"simulate_rank": 2} if gripper is None else {"simulate_rank": 2, "gripper": gripper}
    body = assert_problem(_adapt(client, **data), 422, "validation-error")
    assert "simulate_rank needs a parallel-jaw gripper" in body["detail"]
    assert body["errors"][0]["loc"] == ["body", "simulate_rank"]


def test_openapi_declares_simulate_rank_and_the_ranking(client) -> None:
    spec = client.get("/openapi.json").json()
    form = spec["paths"]["/adapt"]["post"]["requestBody"]["content"]["multipart/form-data"]
    ref = form["schema"]["$ref"].rsplit("/", 1)[1]
    field = spec["components"]["schemas"][ref]["properties"]["simulate_rank"]
    assert field["minimum"] == 0 and field["maximum"] == SIMULATE_RANK_FORM_MAX
    assert field["default"] == 0 and field["type"] == "integer"
    schemas = spec["components"]["schemas"]
    assert "simulation_ranking" in schemas["AdaptationResult"]["properties"]
    row = schemas["SimulationRankRow"]["properties"]
    assert {"demo_id", "label", "rate", "interval", "successes", "n_trials"} <= set(row)
    assert {"chosen", "chosen_grasp", "sim_version", "grasps", "reached_threshold"} <= set(
        schemas["SimulationRanking"]["properties"])


def test_the_adaptation_call_gets_cpu_timeout_more_with_simulate_rank(client) -> None:
    s = client.app.state.graspdb.settings
    assert s.adapt_call_timeout(0) == s.adapt_timeout
    assert s.adapt_call_timeout(3) == s.adapt_timeout + s.cpu_timeout
    assert s.longest_job == s.adapt_timeout + 4 * s.cpu_timeout
    assert AdaptRequest(gripper="parallel_jaw", simulate_rank=3).params(
        demo_samples=60, simulate_geometry="convex_hull").simulate_rank == 3


def test_adapt_with_simulate_rank_reports_the_picked_grasp(client, demos) -> None:  # noqa: F811
    configure(client, sim_decomposition="convex_hull")

    def run(seed: int):
        r = _adapt(client, k=2, gripper="parallel_jaw", simulate_rank=3, seed=seed)
        assert r.status_code == 200, r.text
        return r.json()

    out = run(0)
    assert out["options"]["simulate_rank"] == 3
    result = out["result"]
    rk = result["simulation_ranking"]
    assert rk["trials"] == 3 and rk["sim_version"] == "sim-1"
    assert rk["geometry"] == "convex_hull"
    assert rk["grasps"], rk  # the seeded library mugs always give an accepted grasp
    for row in rk["grasps"]:
        assert row["n_trials"] == 3 and row["rate"] == row["successes"] / 3
        lo, hi = row["interval"]
        assert 0 <= lo <= row["rate"] <= hi <= 1
    best = max(row["rate"] for row in rk["grasps"])
    picked = rk["chosen_grasp"]
    assert picked == rk["grasps"][rk["chosen"]] and picked["rate"] == best
    # the reported grasp is the picked one
    assert result["success"] and result["demo_id"] == picked["demo_id"]
    assert result["grasp"]["label"] == picked["label"]
    assert result["gripper"]["valid"]
    assert client.get(f"/adaptations/{out['id']}").json()["result"]["simulation_ranking"] == rk
    # the same seed gives the same answer
    again = run(0)["result"]
    assert again["simulation_ranking"] == rk
    assert again["gripper"]["pose"] == result["gripper"]["pose"]


def test_simulate_rank_stores_the_upload_decomposition_and_reads_it_back(
        client, demos) -> None:  # noqa: F811
    import numpy as np
    from sqlalchemy import select, update

    from graspcore.constants import LIMITS
    from graspcore.simulation import ConvexPart, Decomposition, decomposition_bytes
    from service.catalog import simulation as sim_catalog
    from service.jobs import compute
    from service.storage.models import StoredDecomposition
    from tests.service.test_adapt import NEW_MUG

    configure(client, sim_decomposition="convex_hull")
    db = client.app.state.graspdb.db
    h = compute.mesh_facts(data=NEW_MUG, fmt="ply", limits=LIMITS)["content_hash"]
    assert sim_catalog.count_decompositions(db) == 0

    def ranking(**extra):
        r = _adapt(client, k=2, gripper="parallel_jaw", simulate_rank=3, seed=0, **extra)
        assert r.status_code == 200, r.text
        return r.json()["result"]["simulation_ranking"]

    first = ranking()
    assert first["grasps"] and max(row["rate"] for row in first["grasps"]) > 0
    # computed in the job once a grasp was simulated, stored under the upload's content hash
    with db.read_session() as s:
        rows = s.execute(select(StoredDecomposition.mesh_hash,
                                StoredDecomposition.params_key)).all()
    assert [tuple(r) for r in rows] == [(h, "hull")]
    assert ranking() == first and sim_catalog.count_decompositions(db) == 1  # read, not added
    # the job really reads the table: a stored decomposition far from the object (a 1 mm
    # tetrahedron 1 m away) leaves the jaw nothing to hold, so every ranked trial fails
    tet = np.array([[1.0, 1.0, 1.0], [1.001, 1.0, 1.0], [1.0, 1.001, 1.0], [1.0, 1.0, 1.001]])
    far = Decomposition(parts=(ConvexPart(tet, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2],
                                                          [1, 2, 3]])),),
                        method="convex_hull", single_hull=True, reason="requested",
                        params_key="hull", mesh_hash=h)
    with db.write_session() as s:
        s.execute(update(StoredDecomposition).where(StoredDecomposition.mesh_hash == h)
                  .values(parts=decomposition_bytes(far)))
    moved = ranking()
    assert moved["grasps"] and all(row["rate"] == 0 for row in moved["grasps"])
    assert sim_catalog.count_decompositions(db) == 1
