"""A server connection that times its client's requests (idle and read timeouts)."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from websockets.asyncio.server import ServerConnection
from websockets.frames import DATA_OPCODES, CloseCode, Frame
from websockets.protocol import State

log = logging.getLogger("wcd.serve")


class TimedConnection(ServerConnection):
    """A server connection that times its client's requests and says when it is gone.

    Between a reply and the next request two clocks run: the idle clock until the first byte of
    the next request arrives, then the read clock until its last byte has. Keepalive traffic
    (pings, pongs) moves neither. `PolicyServer` sets the timeouts when it admits the connection.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.idle_timeout: float | None = None
        self.read_timeout: float | None = None
        self.on_lost: Callable[[TimedConnection], None] | None = None
        """Called once when the TCP connection is gone (frees its slot under the cap)."""
        self.busy = False
        """A request was received and its reply is not sent yet."""
        self.timed_out: str | None = None
        """Why the server closed this connection on a timeout ("idle" or "read")."""
        self._waiting = False
        self._idle_deadline: float | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_kind: str | None = None
        self._closing: asyncio.Task[None] | None = None

    # -- the two clocks -------------------------------------------------------------------------
    def expect_request(self) -> None:
        """Start the idle clock: the previous reply is sent, the next request may come."""
        self.busy = False
        self._waiting = True
        self._idle_deadline = None
        if self.idle_timeout is not None:
            self._idle_deadline = self.loop.time() + self.idle_timeout
        self._rearm()

    def request_received(self) -> None:
        """Stop both clocks: a whole request is here and is being answered."""
        self.busy = True
        self._waiting = False
        self._cancel_timer()

    def _request_started(self) -> bool:
        # Bytes of a frame that is not complete yet, or the first fragments of a message. Control
        # frames are small and complete within one read, so keepalive leaves both unset.
        proto = self.protocol
        return bool(proto.reader.buffer) or proto.current_size is not None

    def _rearm(self) -> None:
        if not self._waiting or self.protocol.state is not State.OPEN:
            self._cancel_timer()
            return
        if self._request_started():
            if self._timer_kind != "read":
                self._cancel_timer()
                if self.read_timeout is not None:
                    self._timer = self.loop.call_later(self.read_timeout, self._read_expired)
                    self._timer_kind = "read"
        elif self._timer_kind != "idle":
            self._cancel_timer()
            if self._idle_deadline is not None:
                self._timer = self.loop.call_at(self._idle_deadline, self._idle_expired)
                self._timer_kind = "idle"

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._timer, self._timer_kind = None, None

    def _read_expired(self) -> None:
        self._timer, self._timer_kind = None, None
        if self.protocol.state is not State.OPEN:
            return
        self.timed_out = "read"
        log.info(
            "wcd serve: %s: a request took more than %g s to arrive; closing",
            peer(self),
            self.read_timeout,
        )
        # fail, not close: a client that trickles a frame would not answer a closing handshake,
        # and what it still sends is dropped at once instead of being buffered
        self.protocol.fail(CloseCode.POLICY_VIOLATION, "request not received in time")
        self.send_data()
        self.transport.close()

    def _idle_expired(self) -> None:
        self._timer, self._timer_kind = None, None
        if self.protocol.state is not State.OPEN:
            return
        self.timed_out = "idle"
        log.info("wcd serve: %s: idle for %g s; closing", peer(self), self.idle_timeout)
        self.close_soon(CloseCode.NORMAL_CLOSURE, f"idle for more than {self.idle_timeout:g} s")

    def close_soon(self, code: int, reason: str) -> None:
        """Start the closing handshake without waiting for it."""
        if self._closing is None and self.protocol.state is State.OPEN:
            self._closing = self.loop.create_task(self.close(code, reason))

    # -- websockets' hooks ----------------------------------------------------------------------
    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        self._rearm()

    def process_event(self, event: Any) -> None:
        super().process_event(event)
        # the last frame of a message: the request is complete, even before recv() returns it
        if isinstance(event, Frame) and event.opcode in DATA_OPCODES and event.fin:
            self._waiting = False
            self._cancel_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        super().connection_lost(exc)
        self._cancel_timer()
        if self.on_lost is not None:
            on_lost, self.on_lost = self.on_lost, None
            on_lost(self)


def peer_host(ws: ServerConnection) -> str:
    """The peer's IP address without its port: what the per-peer slots count."""
    try:
        addr = ws.remote_address
    except Exception:  # the transport is already gone
        return "client"
    if isinstance(addr, tuple) and addr:
        return str(addr[0])
    return str(addr)


def peer(ws: ServerConnection) -> str:
    try:
        addr = ws.remote_address
    except Exception:  # the transport is already gone
        return "client"
    if isinstance(addr, tuple) and len(addr) >= 2:
        return f"{addr[0]}:{addr[1]}"
    return str(addr)
