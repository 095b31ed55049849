"""uvicorn's HTTP protocol with a deadline for a request's line and headers.

uvicorn times out idle keep-alive connections and (here, app/service/main.py BodyLimit)
slow bodies, but not a client that sends its headers a byte at a time (slowloris): such
connections would otherwise stay open for good. Here the request line and headers must
arrive within ``header_timeout_s`` of the connection (or of a request's first byte), or
the connection is closed.

It also sends a response in one piece: uvicorn writes the status line and headers, then
the body, as two socket sends (two TCP segments with TCP_NODELAY); the writes of one
event-loop iteration are joined into one send here (:class:`CoalescingTransport`). On
loopback the kernel's share of a send is a large part of a small request's cost.
"""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol


class CoalescingTransport:
    """A transport whose small writes within one event-loop iteration leave in one send
    (at the end of the iteration, or before a large write or a close); everything else
    is the wrapped transport's."""

    #: Writes at least this large go out at once (after what is pending): no extra copy.
    DIRECT = 65536

    def __init__(self, transport: asyncio.Transport, loop: asyncio.AbstractEventLoop) -> None:
        self._transport = transport
        self._loop = loop
        self._pending: list[bytes] = []

    def write(self, data: bytes) -> None:
        if len(data) >= self.DIRECT:
            self.flush()
            self._transport.write(data)
            return
        if not self._pending:
            self._loop.call_soon(self.flush)
        self._pending.append(bytes(data))

    def flush(self) -> None:
        if self._pending:
            data = b"".join(self._pending)
            self._pending.clear()
            if not self._transport.is_closing():
                self._transport.write(data)

    def close(self) -> None:
        self.flush()
        self._transport.close()

    def get_write_buffer_size(self) -> int:
        return self._transport.get_write_buffer_size() + sum(len(b) for b in self._pending)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._transport, name)


class HeaderDeadlineProtocol(HttpToolsProtocol):
    """HttpToolsProtocol that closes connections whose headers are late (and sends each
    response in one piece)."""

    header_timeout_s = 10.0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        joined = CoalescingTransport(transport, self.loop)
        super().connection_made(joined)  # type: ignore[arg-type]
        self._deadline: asyncio.TimerHandle | None = None
        self._arm()

    def _arm(self) -> None:
        if self._deadline is None:
            self._deadline = self.loop.call_later(self.header_timeout_s, self._expire)

    def _disarm(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None

    def _expire(self) -> None:
        self._deadline = None
        if not self.transport.is_closing():
            self.transport.close()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._arm()

    def on_headers_complete(self) -> None:
        self._disarm()
        super().on_headers_complete()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)


class SettingsHeaderDeadline(HeaderDeadlineProtocol):
    """The protocol named by import string for ``serve --workers N`` (uvicorn imports it
    in each worker): the deadline is ``Settings().header_timeout_s`` from the environment
    the workers inherit, read once per worker."""

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        cls = type(self)
        if "header_timeout_s" not in cls.__dict__:
            from app.service.settings import Settings

            cls.header_timeout_s = Settings().header_timeout_s
        super().connection_made(transport)


#: ``uvicorn.run(http=...)`` of several workers: an import string, not a class.
WORKERS_PROTOCOL = "app.service.protocol:SettingsHeaderDeadline"


def protocol(header_timeout_s: float) -> Any:
    """The protocol class for ``uvicorn.run(http=...)`` with this deadline [s]."""
    return type("HeaderDeadline", (HeaderDeadlineProtocol,), {"header_timeout_s": header_timeout_s})
