"""Slow headers (slowloris): a client dribbling its request line and headers is dropped.

uvicorn's h11 protocol has no timeout of its own before the headers are parsed (the body has
BodyDeadline); service.api.protocol.HeaderDeadlineProtocol adds one. A real server (subprocess,
GRASPDB_HEADER_TIMEOUT=1) gets a few connections that send one header byte every 0.2 s (each byte
resets uvicorn's keep-alive timer, so without the deadline they stay open for ever) and one that
sends nothing; each must be answered 408 and closed, while an ordinary client is served
throughout. The 20 s bound is twenty times the configured deadline (a loaded machine), far below
"never".
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.reliability.conftest import start
from tests.reliability.server import Server

BOUND = 20.0
DRIBBLE = 0.2


@pytest.fixture(scope="module")
def header_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start(tmp_path_factory.mktemp("headers"), GRASPDB_HEADER_TIMEOUT="1")
    try:
        yield s
    finally:
        s.stop()


def _dribble(server: Server, first: bytes, out: dict[str, object]) -> None:
    """Send ``first`` and then one header byte every DRIBBLE s until the server closes the
    connection or BOUND passes; record how it ended and what the server sent."""
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=BOUND)
    sock.settimeout(DRIBBLE)
    t0 = time.monotonic()
    received = b""
    closed = False
    try:
        if first:
            sock.sendall(first)
        header = b"X-Slow: " + b"a" * 10_000
        i = 0
        while time.monotonic() - t0 < BOUND:
            try:
                chunk = sock.recv(4096)
                if not chunk:
                    closed = True
                    break
                received += chunk
                continue
            except TimeoutError:
                pass
            if first:  # the silent client sends nothing, ever
                try:
                    sock.sendall(header[i % len(header):i % len(header) + 1])
                except OSError:  # reset by the server
                    closed = True
                    break
                i += 1
    except ConnectionResetError:
        closed = True
    finally:
        sock.close()
    out.update(closed=closed, received=received, seconds=time.monotonic() - t0)


def test_clients_dribbling_headers_are_closed_while_others_are_served(
        header_server: Server) -> None:
    results: list[dict[str, object]] = [{} for _ in range(5)]
    firsts = [b"POST /demos HTTP/1.1\r\nHost: x\r\n", b"GET /livez HTTP/1.1\r\n", b"G",
              b"GET /demos HTTP/1.1\r\nHost: x\r\nAccept: */*\r\n", b""]
    threads = [threading.Thread(target=_dribble, args=(header_server, f, r))
               for f, r in zip(firsts, results, strict=True)]
    for t in threads:
        t.start()
    served = []
    with httpx.Client(base_url=header_server.base, timeout=30) as c:
        while any(t.is_alive() for t in threads):
            served.append(c.get("/livez").status_code)
            time.sleep(0.2)
    for t in threads:
        t.join()
    assert served and set(served) == {200}
    for first, r in zip(firsts, results, strict=True):
        assert r["closed"], f"{first!r}: still open after {BOUND} s"
        received = r["received"]
        assert isinstance(received, bytes)
        assert received.startswith(b"HTTP/1.1 408 "), (first, received[:80])
    assert header_server.alive()


def _read_response(sock: socket.socket) -> bytes:
    """One whole response (headers and its content-length body: the server may send them in
    two segments, and the rest must not be taken for the answer to the next request)."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(4096)
        assert chunk, data
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(int(line.split(b":", 1)[1]) for line in head.split(b"\r\n")
                  if line.lower().startswith(b"content-length:"))
    while len(body) < length:
        chunk = sock.recv(4096)
        assert chunk, data
        body += chunk
    assert len(body) == length, (head, body)
    return head + b"\r\n\r\n" + body


def test_a_kept_alive_connection_is_timed_again_for_its_next_request(
        header_server: Server) -> None:
    """The deadline of a later request on the same connection counts from its first byte."""
    sock = socket.create_connection(("127.0.0.1", header_server.port), timeout=BOUND)
    try:
        sock.sendall(b"GET /livez HTTP/1.1\r\nHost: x\r\n\r\n")
        first = _read_response(sock)
        assert first.startswith(b"HTTP/1.1 200 ")
        sock.sendall(b"GET /livez HTTP/1.1\r\n")  # the next request, never finished
        sock.settimeout(DRIBBLE)
        t0, received, closed = time.monotonic(), b"", False
        while time.monotonic() - t0 < BOUND and not closed:
            try:
                chunk = sock.recv(4096)
                closed = not chunk
                received += chunk
            except TimeoutError:
                sock.sendall(b"x")  # resets uvicorn's keep-alive timer, not the deadline
            except ConnectionResetError:
                closed = True
        assert closed and received.startswith(b"HTTP/1.1 408 "), received[:80]
    finally:
        sock.close()


def test_the_deadline_is_the_setting(tmp_path: Path) -> None:
    from service.settings import Settings

    assert Settings(header_timeout=3).header_timeout == 3
    with pytest.raises(ValueError):
        Settings(header_timeout=0)


def test_an_early_answer_reaches_a_client_still_sending_its_body(header_server: Server) -> None:
    """A 413 sent before the body is read: the server shuts its side and drains what still
    arrives instead of closing with unread data (which resets the connection and loses the
    answer for a client still sending; seen as 'connection reset' in the hostile corpus)."""
    size = 10_000_000  # over the server's 4 MB upload limit: refused on Content-Length
    head = (f"POST /quality HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; "
            f"boundary=b\r\nContent-Length: {size}\r\n\r\n").encode()
    sock = socket.create_connection(("127.0.0.1", header_server.port), timeout=BOUND)
    try:
        sock.sendall(head)
        sock.sendall(b"--b\r\n" + b"x" * 2_000_000)  # the client goes on sending meanwhile
        time.sleep(0.5)  # the answer is out and the server has closed or shut its side
        received = b""
        while True:
            chunk = sock.recv(65536)  # a reset here: the answer was lost
            if not chunk:
                break
            received += chunk
        assert received.startswith(b"HTTP/1.1 413 "), received[:200]
        assert b"problem+json" in received.split(b"\r\n\r\n", 1)[0].lower()
    finally:
        sock.close()
    assert header_server.alive()
