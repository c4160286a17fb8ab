"""Property-based run over /openapi.json: no 5xx, and every response matches the schema.

File fields get a mesh generator: small valid PLY spheres (so that the grasp examples in the
schema can succeed), truncated or corrupted ones, and arbitrary bytes.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import checks

from tests.service.conftest import sphere_ply

MESHES = [sphere_ply(0.05, 1), sphere_ply(0.03, 1)]
mesh_bytes = st.one_of(
    st.sampled_from(MESHES),
    st.sampled_from(MESHES).flatmap(lambda m: st.integers(0, len(m)).map(lambda n: m[:n])),
    st.binary(max_size=300),
)
schemathesis.openapi.format("binary", mesh_bytes)


def _without_lifespan(app):
    """The app for schemathesis's own client: the test's lifespan is already running."""

    async def wrapped(scope, receive, send):
        if scope["type"] == "lifespan":
            while (await receive())["type"] != "lifespan.shutdown":
                await send({"type": "lifespan.startup.complete"})
            await send({"type": "lifespan.shutdown.complete"})
            return
        await app(scope, receive, send)

    return wrapped


def _operations(app) -> dict[str, object]:
    schema = schemathesis.openapi.from_asgi("/openapi.json", _without_lifespan(app))
    return {op.label: op for op in (r.ok() for r in schema.get_all_operations())}


def _labels() -> list[str]:
    from service.api.app import create_app
    from service.settings import Settings

    return sorted(_operations(create_app(Settings(seed_dir=None))))


@pytest.mark.parametrize("label", _labels())
def test_api_conforms_to_its_schema(client, label):
    operation = _operations(client.app)[label]

    @given(case=operation.as_strategy())
    @settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck),
              database=None)
    def run(case):
        case.call_and_validate(checks=[
            checks.not_a_server_error,
            checks.status_code_conformance,
            checks.content_type_conformance,
            checks.response_schema_conformance,
            checks.response_headers_conformance,
        ])

    run()
