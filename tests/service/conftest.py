"""Service fixtures: an app with its lifespan running, on SQLite and on PostgreSQL.

Every test that uses ``client`` runs twice, on SQLite and on the PostgreSQL named by
``GRASPDB_TEST_DATABASE_URL`` (e.g. ``postgresql+psycopg://postgres@127.0.0.1:5432/test``; its
schema is dropped and rebuilt first). Without that URL, or when nothing answers there, the
PostgreSQL runs are skipped, or fail under ``GRASPDB_TEST_STRICT=1`` (``tests.conftest.require``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from fastapi.testclient import TestClient
from sqlalchemy import delete, text

from service.api.app import create_app
from service.settings import Settings
from service.storage.models import Adaptation, Demo, ServiceState, StoredDecomposition
from tests.conftest import BACKEND_PARAMS, require_postgres

REPO = Path(__file__).resolve().parents[2]
BALL_PLY = (REPO / "examples" / "ball.ply").read_bytes()
BALL_GRASP = json.loads((REPO / "examples" / "ball.grasp.json").read_text())
PG_URL = os.environ.get("GRASPDB_TEST_DATABASE_URL", "")


def sphere_ply(radius: float = 0.05, subdivisions: int = 2) -> bytes:
    """A watertight icosphere as PLY bytes; each radius is a different mesh (content hash)."""
    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return tm.export(file_type="ply")


def sphere_grasp(radius: float = 0.05, label: str = "pinch") -> dict[str, Any]:
    """Three contacts 120 degrees apart on the equator (epsilon_L1 = 0.3401 on a sphere)."""
    contacts = []
    for k in range(3):
        a = 2 * np.pi * k / 3
        n = [float(np.cos(a)), float(np.sin(a)), 0.0]
        contacts.append({"position": [radius * x for x in n], "normal": n})
    return {"label": label, "contacts": contacts}


def reset_postgres(url: str) -> None:
    from service.storage.db import make_engine

    engine = make_engine(url)
    with engine.begin() as c:
        c.execute(text("DROP SCHEMA public CASCADE"))
        c.execute(text("CREATE SCHEMA public"))
    engine.dispose()


def make_settings(tmp: Path, backend: str = "sqlite", **overrides: Any) -> Settings:
    url = PG_URL if backend == "postgresql" else f"sqlite:///{(tmp / 'test.sqlite3').as_posix()}"
    base: dict[str, Any] = {"data_dir": tmp, "database_url": url, "seed_dir": None,
                            "pool_size": 1, "queue_size": 4, "cpu_timeout": 30.0}
    base.update(overrides)
    return Settings(**base)


@pytest.fixture(scope="session", params=BACKEND_PARAMS)
def backend(request: pytest.FixtureRequest) -> str:
    """``sqlite`` or ``postgresql`` (the latter needs the server: see ``require_postgres``)."""
    if request.param == "postgresql":
        require_postgres(PG_URL)
    return str(request.param)


@pytest.fixture(scope="session")
def shared_client(backend: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    """One running app per backend for the whole session (worker start-up is paid once)."""
    if backend == "postgresql":
        reset_postgres(PG_URL)
    settings = make_settings(tmp_path_factory.mktemp(f"db-{backend}"), backend)
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def client(shared_client: TestClient) -> Iterator[TestClient]:
    """The shared app with an empty database and default settings."""
    runtime = shared_client.app.state.graspdb  # type: ignore[attr-defined]
    original = runtime.settings
    with runtime.db.write_session() as s:
        for model in (Adaptation, Demo, ServiceState, StoredDecomposition):
            s.execute(delete(model))
    runtime.load_index()
    try:
        yield shared_client
    finally:
        runtime.settings = original


def configure(client: TestClient, **changes: Any) -> None:
    """Change settings of the running app for one test (restored by the ``client`` fixture)."""
    runtime = client.app.state.graspdb  # type: ignore[attr-defined]
    runtime.settings = runtime.settings.model_copy(update=changes)


def post_demo(client: TestClient, *, mesh: bytes = BALL_PLY, filename: str = "ball.ply",
              grasps: Any = None, name: str = "ball", category: str = "ball",
              headers: dict[str, str] | None = None, **data: str) -> Any:
    form = {"grasps": json.dumps(BALL_GRASP if grasps is None else grasps), "name": name,
            "category": category, **data}
    return client.post("/demos", files={"mesh": (filename, mesh)}, data=form,
                       headers=headers or {})


def assert_problem(response: Any, status: int, kind: str) -> dict[str, Any]:
    """The response is an RFC 9457 problem of the given status and stable type."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["type"] == f"https://graspdb.dev/problems/{kind}", body
    assert body["status"] == status
    assert body["title"] and body["detail"]
    return body


def route_server(client: TestClient, monkeypatch: Any, base: str = "http://svc") -> None:
    """Send the requests of :class:`service.client.Client` (the CLI's ``--server``) for ``base``
    to the in-process app of ``client`` (its transport), for the rest of the test."""
    import httpx

    real = httpx.Client

    def make(*args: Any, base_url: str = "", transport: Any = None, **kwargs: Any) -> Any:
        if base_url.rstrip("/") == base:
            return real(*args, base_url="http://testserver", transport=client._transport,
                        **kwargs)
        return real(*args, base_url=base_url, transport=transport, **kwargs)

    monkeypatch.setattr(httpx, "Client", make)
