"""/openapi.json: operation ids a generated client can use, errors typed as problem documents."""

from __future__ import annotations

import re

from service.api.problems import ProblemDetail
from service.problems import MEDIA_TYPE
from tests.service.conftest import assert_problem

WORKFLOW = {("post", "/demos"): "create_demo", ("get", "/demos"): "list_demos",
            ("get", "/demos/{demo_id}"): "get_demo", ("delete", "/demos/{demo_id}"): "delete_demo",
            ("post", "/quality"): "quality", ("post", "/retrieve"): "retrieve",
            ("post", "/adapt"): "adapt", ("get", "/jobs/{adaptation_id}"): "get_job",
            ("get", "/adaptations/{adaptation_id}"): "get_adaptation"}


def _operations(doc):
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            yield method, path, op


def test_operation_ids_are_the_route_names(client):
    doc = client.get("/openapi.json").json()
    ids = {(m, p): op["operationId"] for m, p, op in _operations(doc)}
    assert {k: ids.get(k) for k in WORKFLOW} == WORKFLOW
    assert len(set(ids.values())) == len(ids)  # unique
    for op_id in ids.values():  # a method name, not FastAPI's path-derived default
        assert re.fullmatch(r"[a-z][a-z0-9_]*", op_id) and not op_id.endswith(("_get", "_post"))


def test_every_error_is_a_typed_problem(client):
    doc = client.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]
    assert "HTTPValidationError" not in schemas
    assert set(schemas["ProblemDetail"]["required"]) == {"type", "title", "status", "detail"}
    n = 0
    for _, _, op in _operations(doc):
        for code, response in op["responses"].items():
            if int(code) >= 400:
                assert response["content"] == {
                    MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/ProblemDetail"}}}
                n += 1
    assert n > 20


def test_error_bodies_parse_as_the_declared_schema(client):
    missing = assert_problem(client.get("/demos/999999"), 404, "not-found")
    ProblemDetail.model_validate(missing)
    bad = assert_problem(client.get("/demos?limit=0"), 422, "validation-error")
    parsed = ProblemDetail.model_validate(bad)
    assert parsed.errors and parsed.errors[0].loc == ["query", "limit"]


def test_binary_answers_declare_a_binary_body(client):
    """A mesh, PNG or .npy answer has a schema (string/binary), so generated clients keep it."""
    doc = client.get("/openapi.json").json()
    binary = {}
    for method, path, op in _operations(doc):
        for code, response in op["responses"].items():
            for media, body in response.get("content", {}).items():
                if code.startswith("2") and not (media.startswith("text/")
                                                 or media.endswith("json")):
                    binary[(method, path, media)] = body.get("schema")
    assert ("get", "/demos/{demo_id}/mesh", "application/x-ply") in binary
    assert ("get", "/demos/{demo_id}/image.png", "image/png") in binary
    assert ("get", "/adaptations/{adaptation_id}/grasp.npy", "application/octet-stream") in binary
    assert all(s == {"type": "string", "format": "binary"} for s in binary.values()), binary


def test_attempt_reasons_are_explained_in_the_schema(client):
    """Every reason the pipeline's judge and the gripper solver can give is explained in words
    in the OpenAPI description of ``AttemptResult.reason``."""
    from graspcore.adaptation import STOP_REASONS
    from graspcore.grippers import FAILURE_REASONS

    doc = client.get("/openapi.json").json()
    text = doc["components"]["schemas"]["AttemptResult"]["properties"]["reason"]["description"]
    for reason in ("ok", "epsilon_not_reached", "low_confidence", "drifted", "off_region",
                   "unobserved_contact", "no_matching_grasp", *STOP_REASONS, *FAILURE_REASONS):
        assert reason in text, reason
