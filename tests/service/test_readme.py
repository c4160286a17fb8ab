"""Every shell and Python example in README.md runs, as written, against a live ``graspdb serve``.

The test reads the README's fenced ``bash`` and ``python`` blocks in order and runs each command
in a scratch folder that holds the repository's ``examples/`` and ``seed_data/``. Only two things
are replaced: the port (``127.0.0.1:8000`` becomes the test server's) and the placeholders
``<demo_id>`` and ``<id>``, by the ids earlier answers gave (the demo that the first ``POST
/demos`` created, the job of the ``wait=false`` adaptation). ``curl`` runs with a ``.curlrc``
(``CURL_HOME``) that adds ``--fail-with-body`` and prints the status, so a 4xx or 5xx fails the
test; ``python -m webbrowser`` runs with ``BROWSER`` set to a script that fetches the page.

The two blocks that install the package are not run here (this test runs inside that install):
the first one's ``graspdb serve`` is the server under test, the second one is this test suite.
A README block the test does not know how to run fails it, so a new example cannot go untested.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.conftest import REPO
from tests.reliability.server import free_port

pytestmark = pytest.mark.sqlite

README = REPO / "README.md"
SERVE_BLOCK = "pip install -e . && graspdb serve"
NOT_RUN = {"pip install -e '.[test]' && python -m pytest -q": "the test suite itself"}
SEED_CATEGORIES = ("mug", "cup", "glass")
"""The server seeds from these library categories only (seeding all 30 demos costs ~20 s);
``new_mug.ply`` is a mug, so retrieval and adaptation have their own family to work with."""
CURLRC = 'fail-with-body\nsilent\nshow-error\nwrite-out = "\\n%{http_code}\\n"\n'


def blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of every fenced code block of ``text``, in order."""
    return [(m.group(1), m.group(2)) for m in
            re.finditer(r"^```(\w*)\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)]


def commands(body: str) -> list[str]:
    """The shell commands of a block: continuation lines joined, comments and blanks dropped."""
    out: list[str] = []
    for line in body.replace("\\\n", " ").splitlines():
        line = line.split(" #", 1)[0].strip() if not line.lstrip().startswith("#") else ""
        if line:
            out.append(line)
    return out


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory):
    """A ``graspdb serve`` on a free port, seeded from part of the library, and a work folder."""
    root = tmp_path_factory.mktemp("readme")
    work = root / "work"
    work.mkdir()
    (work / "examples").symlink_to(REPO / "examples")
    (work / "seed_data").symlink_to(REPO / "seed_data")
    seed = root / "seed"
    for category in SEED_CATEGORIES:
        shutil.copytree(REPO / "seed_data" / "library" / category, seed / category)
    (root / ".curlrc").write_text(CURLRC)
    browser = root / "browser"
    browser.write_text('#!/bin/sh\ncurl -o "$GRASPDB_README_OPENED" "$1"\n')
    browser.chmod(0o755)
    port = free_port()
    bindir = str(Path(sys.executable).parent)
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("GRASPDB_")},
           "PATH": bindir + os.pathsep + os.environ.get("PATH", ""),
           "PYTHONPATH": str(REPO), "GRASPDB_PORT": str(port),
           "GRASPDB_DATA_DIR": str(root / "data"),
           "GRASPDB_DATABASE_URL": "", "GRASPDB_SEED_DIR": str(seed), "GRASPDB_POOL_SIZE": "1",
           "CURL_HOME": str(root), "BROWSER": str(browser),
           "GRASPDB_README_OPENED": str(root / "opened.html"),
           "XDG_CACHE_HOME": str(root / "cache")}
    serve = SERVE_BLOCK.split(" && ", 1)[1]
    log = (root / "server.log").open("wb")
    proc = subprocess.Popen(serve.split(), cwd=work, env=env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            assert proc.poll() is None, (root / "server.log").read_text()[-3000:]
            try:
                if httpx.get(base + "/readyz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        else:
            pytest.fail("graspdb serve was not ready in 180 s: "
                        + (root / "server.log").read_text()[-3000:])
        yield {"port": port, "work": work, "env": env, "root": root}
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        log.close()


def _substitute(command: str, port: int, ids: dict[str, str]) -> str:
    command = command.replace("127.0.0.1:8000", f"127.0.0.1:{port}")
    for name in re.findall(r"<(\w+)>", command):
        if name not in ids:
            pytest.fail(f"README command uses <{name}> before an answer gave it: {command}")
        command = command.replace(f"<{name}>", ids[name])
    return command


def _curl_answer(stdout: str) -> tuple[int, str]:
    """(status, body) of a curl run with the test's ``write-out``; the body without headers."""
    body, _, code = stdout.rstrip("\n").rpartition("\n")
    if body.startswith("HTTP/"):  # -i: headers first (newlines normalised by text mode)
        body = body.split("\n\n", 1)[1]
    return int(code), body


def test_every_readme_example_runs(live) -> None:
    assert shutil.which("curl"), "curl is needed to run the README's examples"
    port, work, env = live["port"], live["work"], live["env"]
    ids: dict[str, str] = {}
    ran: list[str] = []
    found = blocks(README.read_text())
    assert any(body.strip() == SERVE_BLOCK for _, body in found), "the serve block moved"
    for lang, body in found:
        text = body.strip()
        if lang in ("", "json", "text") or text == SERVE_BLOCK or text in NOT_RUN:
            continue
        if lang == "python":
            code = _substitute(body, port, ids)
            r = subprocess.run([sys.executable, "-c", code], cwd=work, env=env,
                               capture_output=True, text=True, timeout=600)
            assert r.returncode == 0, f"README python block failed:\n{code}\n{r.stderr[-3000:]}"
            assert r.stdout.strip(), "the python example printed nothing"
            ran.append("python block")
            continue
        assert lang in ("bash", "sh"), f"README block in {lang!r} is not run by this test"
        for command in commands(body):
            line = _substitute(command, port, ids)
            r = subprocess.run(line, shell=True, cwd=work, env=env, capture_output=True,
                               text=True, timeout=600)
            assert r.returncode == 0, (f"README command failed ({r.returncode}): {line}\n"
                                       f"{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
            ran.append(command)
            if not command.startswith("curl"):
                continue
            status, answer = _curl_answer(r.stdout)
            assert 200 <= status < 300, f"{line}: {status} {answer[:500]}"
            if "/demos" in command and " -F " in command and "demo_id" not in ids:
                ids["demo_id"] = str(json.loads(answer)["id"])
            if "-X DELETE" in command:  # it deleted the demo the first example added
                gone = httpx.get(f"http://127.0.0.1:{port}/demos/{ids['demo_id']}")
                assert gone.status_code == 404, gone.text
                ids["deleted"] = ids["demo_id"]
            if "wait=false" in command:
                ids["id"] = json.loads(answer)["id"]
                _wait_for_job(port, ids["id"])
            if "/adapt " in command + " " and "wait=false" not in command:
                assert json.loads(answer)["status"] in ("succeeded", "failed")
    # what the examples claim happened, happened
    assert ids.keys() >= {"demo_id", "id"}, ids
    assert (work / "new_mug.ply").stat().st_size > 0 and (work / "ball-copy.ply").read_bytes() \
        == (REPO / "examples" / "ball.ply").read_bytes()
    assert "plotly" in Path(env["GRASPDB_README_OPENED"]).read_text()  # the view was opened
    assert "deleted" in ids, "no DELETE example ran"
    assert len(ran) >= 15, ran


def _wait_for_job(port: int, job: str) -> None:
    """Wait for the job so that the next example (GET /adaptations/<id>) finds it finished."""
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        status = httpx.get(f"http://127.0.0.1:{port}/jobs/{job}", timeout=10).json()["status"]
        if status not in ("queued", "running"):
            return
        time.sleep(0.5)
    pytest.fail(f"job {job} did not finish in 300 s")


def test_commands_parse_continuations_and_comments() -> None:
    body = "# a comment\ncurl -F a=1 \\\n     -F b=2 http://x/y   # trailing\n\nls\n"
    assert commands(body) == ["curl -F a=1       -F b=2 http://x/y", "ls"]
    assert blocks("x\n```bash\necho 1\n```\n```python\nprint(2)\n```\n") == [
        ("bash", "echo 1\n"), ("python", "print(2)\n")]
