"""uvicorn's h11 protocol with a deadline for the request line and headers (slowloris).

uvicorn has no timeout covering the arrival of a request: ``timeout_keep_alive`` runs only
between requests and is cancelled by every received byte, and a connection that sends nothing
at all is never timed. ASGI middleware cannot help either (it runs once the headers are parsed;
:class:`service.api.middleware.BodyDeadline` bounds the body after that). So
:class:`HeaderDeadlineProtocol` arms a timer when a connection opens, and again at the first byte
of each further request on a kept-alive connection, and disarms it as soon as h11 has parsed the
request's headers. A client still sending its request line or headers when the timer fires gets
``408 Request Timeout`` with ``Connection: close`` and the connection is closed, without touching
any other connection.

``graspdb serve`` passes this class to uvicorn (``http=``); the bound is
``GRASPDB_HEADER_TIMEOUT`` (:attr:`service.settings.Settings.header_timeout`).

It also closes a connection *lingering* when the answer went out before the request body was
read (a 400 for an oversized form field, a 413, a 401 before the body): closing a socket with
unread data makes the kernel send a reset, and the client, still sending, loses the answer it
was about to read. So the write side is shut first (the client reads the answer and end of
file), what still arrives is discarded, and the socket is closed when the client closes it,
after ``LINGER_SECONDS`` or after ``LINGER_BYTES``, whichever comes first (as nginx's
``lingering_close``).
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from service.settings import get_settings

log = logging.getLogger("graspdb.service")

LINGER_SECONDS = 2.0
"""Longest a closing connection keeps discarding a request body the answer did not need."""
LINGER_BYTES = 8 * 1024 * 1024
"""Most bytes it discards before it closes anyway."""

TIMEOUT_RESPONSE = (b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain\r\n"
                    b"connection: close\r\ncontent-length: 41\r\n\r\n"
                    b"request line and headers took too long.\r\n")


class _LingeringTransport:
    """The connection's transport, whose :meth:`close` lingers while the request body is unread
    (everything else is the transport's own)."""

    def __init__(self, transport: asyncio.Transport, protocol: HeaderDeadlineProtocol) -> None:
        self._transport, self._protocol = transport, protocol
        self.lingering = False
        self._discarded = 0
        self._timer: asyncio.TimerHandle | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._transport, name)

    def is_closing(self) -> bool:
        return self.lingering or self._transport.is_closing()

    def close(self) -> None:
        t = self._transport
        if self.lingering or t.is_closing():
            return
        if self._protocol.conn.their_state is not h11.SEND_BODY or not t.can_write_eof():
            t.close()
            return
        self.lingering = True
        try:
            t.write_eof()  # after what is buffered: the client reads the answer, then EOF
            t.resume_reading()
        except (OSError, RuntimeError):
            t.close()
            return
        self._timer = self._protocol.loop.call_later(LINGER_SECONDS, self.abandon)

    def discard(self, n: int) -> None:
        self._discarded += n
        if self._discarded > LINGER_BYTES:
            self.abandon()

    def cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def abandon(self) -> None:
        self.cancel_timer()
        self._transport.close()


class HeaderDeadlineProtocol(H11Protocol):
    """:class:`H11Protocol` that closes a connection whose request headers do not arrive within
    ``header_timeout`` seconds (from the connection's start, or from the first byte of a later
    request on the same connection)."""

    header_timeout: float | None = None
    """Seconds; None: ``get_settings().header_timeout`` (read when the first connection opens)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._header_timer: asyncio.TimerHandle | None = None

    @property
    def _seconds(self) -> float:
        if self.header_timeout is None:
            type(self).header_timeout = get_settings().header_timeout
        assert self.header_timeout is not None
        return self.header_timeout

    def _arm(self) -> None:
        if self._header_timer is None:
            self._header_timer = self.loop.call_later(self._seconds, self._headers_late)

    def _disarm(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _awaiting_headers(self) -> bool:
        """True while the client has begun (or owes) a request whose headers are incomplete."""
        return self.conn.their_state is h11.IDLE and self.conn.our_state is h11.IDLE

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        self._lingering = _LingeringTransport(transport, self)
        super().connection_made(self._lingering)  # type: ignore[arg-type]
        self._arm()  # a connection that sends nothing is timed too

    def data_received(self, data: bytes) -> None:
        if self._lingering.lingering:  # the answer is out: what still arrives is dropped
            self._lingering.discard(len(data))
            return
        super().data_received(data)
        if self.transport.is_closing() or not self._awaiting_headers():
            self._disarm()
        else:
            self._arm()  # from the first byte of this request (no-op when already armed)

    def eof_received(self) -> bool | None:
        if self._lingering.lingering:  # the client has read the answer and closed its side
            self._lingering.abandon()
            return None
        return super().eof_received()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        self._lingering.cancel_timer()
        super().connection_lost(exc)

    def _headers_late(self) -> None:
        self._header_timer = None
        if self.transport.is_closing() or not self._awaiting_headers():
            return
        log.info("closing a connection from %s: no complete request headers within %g s "
                 "(GRASPDB_HEADER_TIMEOUT)", self.client, self._seconds)
        try:
            self.transport.write(TIMEOUT_RESPONSE)
        finally:
            self.transport.close()
