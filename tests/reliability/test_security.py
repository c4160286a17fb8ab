"""Keys keep writers out and never reach the logs; names and mesh files never reach the disk."""

from __future__ import annotations

import io
import json
import sys
import time
from pathlib import Path

import httpx
import pytest
import trimesh

from graspcore.errors import MeshError
from graspcore.mesh_io import load_mesh
from tests.reliability.conftest import AUTH, KEY
from tests.reliability.corpus import _patch_glb, grasp, valid_files
from tests.reliability.writes import demo_grasps, demo_mesh


def test_write_endpoints_refuse_requests_without_a_valid_key(server):
    base = server.base
    form = {"grasps": json.dumps(demo_grasps(42)), "name": "x", "category": "c"}
    files = {"mesh": ("m.ply", demo_mesh(42))}
    for headers in ({}, {"X-API-Key": "wrong"}, {"Authorization": "Bearer " + KEY[:-1]},
                    {"Authorization": "Basic " + KEY}, {"X-API-Key": ""}):
        r = httpx.post(base + "/demos", files=files, data=form, headers=headers)
        assert r.status_code == 401 and r.json()["type"].endswith("/unauthorized"), r.text
    ok = httpx.post(base + "/demos", files=files, data=form, headers=AUTH, timeout=60)
    assert ok.status_code == 201, ok.text
    demo_id = ok.json()["id"]
    assert httpx.post(f"{base}/demos/{demo_id}/grasps", json=grasp()).status_code == 401
    assert httpx.delete(f"{base}/demos/{demo_id}").status_code == 401
    assert httpx.delete(f"{base}/demos/{demo_id}", headers={"X-API-Key": "x"}).status_code == 401
    assert httpx.get(f"{base}/demos/{demo_id}").status_code == 200  # reads stay open
    assert httpx.delete(f"{base}/demos/{demo_id}", headers=AUTH).status_code == 204


def test_keys_never_appear_in_the_logs(server):
    base = server.base
    # the key in every place a client might put it, including ones that are logged
    httpx.get(base + "/demos", headers={"Authorization": f"Bearer {KEY}"})
    httpx.get(base + "/demos", headers={"X-API-Key": KEY, "X-Request-ID": KEY})
    httpx.get(base + f"/demos?api_key={KEY}")
    httpx.get(base + f"/no-such-path/{KEY}")
    httpx.post(base + "/demos", headers=AUTH, files={"mesh": ("m.ply", b"junk")},
               data={"grasps": KEY, "name": KEY, "category": KEY})
    httpx.get(base + "/livez", headers={"X-Request-ID": "last-of-the-key-test"})
    deadline = time.monotonic() + 10  # access lines are written after the response is sent
    while "last-of-the-key-test" not in server.log() and time.monotonic() < deadline:
        time.sleep(0.1)
    log = server.log()
    assert '"route": "/demos"' in log and "last-of-the-key-test" in log  # they were logged
    assert KEY not in log
    assert "other-key" not in log


@pytest.mark.parametrize("name", ["../../../../tmp/graspdb-pwned", "/etc/passwd", "a\\b\\c",
                                  "CON", "x\x00y", "$(touch pwned)", "demo\nX-Injected: 1"])
def test_names_and_labels_never_reach_the_file_system(server, name):
    before = sorted(p.name for p in server.data_dir.iterdir())
    i = 70 + len(name)
    g = dict(demo_grasps(i)[0], label=name[:100])
    with server.client(headers=AUTH) as c:
        r = c.post("/demos", files={"mesh": (name + ".ply", demo_mesh(i))},
                   data={"grasps": json.dumps([g]), "name": name, "category": name})
        assert r.status_code == 201, r.text
        body = r.json()
        assert body["name"] == name and body["grasps"][0]["label"] == name[:100]
        mesh = c.get(f"/demos/{body['id']}/mesh")
        assert mesh.headers["content-disposition"] == (
            f'attachment; filename="demo-{body["id"]}.ply"')
        assert "x-injected" not in mesh.headers
        assert c.delete(f"/demos/{body['id']}").status_code == 204
    assert sorted(p.name for p in server.data_dir.iterdir()) == before
    assert not Path("/tmp/graspdb-pwned.ply").exists() and not Path("/tmp/graspdb-pwned").exists()


_opened: list[str] | None = None


def _audit(event: str, args: tuple) -> None:
    if _opened is not None and event == "open":
        _opened.append(str(args[0]))


sys.addaudithook(_audit)


def test_mesh_parsing_never_opens_a_file(tmp_path):
    global _opened
    secret = tmp_path / "secret.mtl"
    secret.write_text("newmtl x\nKd 1 0 0\n")
    (tmp_path / "buffer.bin").write_bytes(b"\0" * 1024)
    obj = valid_files()["obj"][1]
    files = [
        ("obj", f"mtllib {secret}\nusemtl x\n".encode() + obj),
        ("obj", b"mtllib ../../../../etc/passwd\n" + obj),
        ("glb", _patch_glb(valid_files()["glb"][1], lambda g: [
            b.update(uri=str(tmp_path / "buffer.bin")) for b in g.get("buffers", [])])),
        ("glb", _patch_glb(valid_files()["glb"][1], lambda g: [
            b.update(uri="file:///etc/passwd") for b in g.get("buffers", [])])),
        *valid_files().values(),
    ]
    _opened = []
    try:  # control: the hook sees trimesh open a material library when it is given a resolver
        trimesh.load(io.BytesIO(f"mtllib {secret.name}\nusemtl x\n".encode() + obj),
                     file_type="obj", resolver=trimesh.resolvers.FilePathResolver(tmp_path))
        assert any("secret" in p for p in _opened), _opened
        _opened.clear()
        for fmt, data in files:
            try:
                load_mesh(data, fmt)
            except MeshError:
                pass
        seen = list(_opened)
    finally:
        _opened = None
    assert not [p for p in seen if "secret" in p or "passwd" in p or "buffer.bin" in p], seen
    assert not [p for p in seen if not p.endswith((".py", ".pyc", ".so")) and "/proc" not in p
                and not p.isdigit()], seen
