"""ASGI middleware of the application (request-body limit and deadline, HEAD).

:class:`BodyLimit` refuses a request whose body is larger than the limit with 413 before the
application reads it: at once from ``Content-Length``, or, for a chunked body, as soon as the
bytes received pass the limit (the rest is never read).

:class:`BodyDeadline` answers 408 ``request-timeout`` and closes the connection when a request
body has not fully arrived within ``seconds`` of the request (a client trickling its body a
byte at a time holds a connection and an upload buffer otherwise); a response sent before the
body arrived (e.g. 401) also closes the connection, instead of the server draining the body.

:class:`HeadAsGet` answers ``HEAD`` on every ``GET`` route: the ``GET`` response's status and
headers, without its body.
"""

from __future__ import annotations

import asyncio
import time

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.problems import problem_response
from service.problems import Problem


class BodyLimit:
    """ASGI middleware: 413 ``payload-too-large`` for bodies over ``max_bytes``."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    def _problem(self) -> Problem:
        return Problem("payload-too-large",
                       f"the request body is larger than the limit of {self.max_bytes} bytes")

    async def _refuse(self, scope: Scope, receive: Receive, send: Send) -> None:
        await problem_response(self._problem(), scope.get("path"))(scope, receive, send)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.max_bytes:
                    await self._refuse(scope, receive, send)
                    return
        received = 0
        refused = False  # we answered 413; whatever the app sends afterwards is dropped

        async def limited_receive() -> Message:
            nonlocal received, refused
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    refused = True
                    await self._refuse(scope, receive, send)
                    return {"type": "http.disconnect"}  # the app stops reading here
            return message

        async def guarded_send(message: Message) -> None:
            if not refused:
                await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except Exception:
            if not refused:
                raise


class BodyDeadline:
    """ASGI middleware: 408 ``request-timeout`` for a body not received within ``seconds``."""

    def __init__(self, app: ASGIApp, seconds: float) -> None:
        self.app = app
        self.seconds = seconds

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        deadline = time.monotonic() + self.seconds
        done = False  # the whole body arrived
        expired = False  # we answered 408; whatever the app sends afterwards is dropped
        started = False  # the app began its response

        async def timed_receive() -> Message:
            nonlocal done, expired
            if done or expired:
                return await receive()  # after the body: wait for the disconnect as usual
            try:
                message = await asyncio.wait_for(receive(), max(deadline - time.monotonic(), 0))
            except TimeoutError:
                expired = True
                if not started:
                    problem = Problem("request-timeout", f"the request body did not arrive "
                                      f"within {self.seconds:g} s (GRASPDB_BODY_TIMEOUT)")
                    problem.headers["Connection"] = "close"
                    await problem_response(problem, scope.get("path"))(scope, receive, send)
                return {"type": "http.disconnect"}
            if message["type"] == "http.request" and not message.get("more_body", False):
                done = True
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if expired:
                return
            if message["type"] == "http.response.start" and not done and _has_body(scope):
                # answered before the body arrived (401, 404, ...): close the connection, or
                # the server would go on draining a trickling body for as long as it lasts
                headers = [(k, v) for k, v in message.get("headers", [])
                           if k.lower() != b"connection"]
                message = {**message, "headers": [*headers, (b"connection", b"close")]}
            started = True
            await send(message)

        try:
            await self.app(scope, timed_receive, guarded_send)
        except Exception:
            if not expired:
                raise


def _has_body(scope: Scope) -> bool:
    """The request declares a body (Content-Length > 0 or chunked)."""
    for name, value in scope.get("headers", []):
        if name == b"content-length":
            return value.strip() not in (b"0", b"")
        if name == b"transfer-encoding":
            return True
    return False


class HeadAsGet:
    """ASGI middleware: ``HEAD`` runs the ``GET`` route and sends no body."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return

        async def headers_only(message: Message) -> None:
            if message["type"] == "http.response.body":
                if not message.get("more_body", False):
                    await send({"type": "http.response.body", "body": b""})
                return
            await send(message)

        await self.app({**scope, "method": "GET"}, receive, headers_only)
