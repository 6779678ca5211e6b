"""The WCD policy server: a WCD planner per websocket connection over one shared backbone.

    server = PolicyServer(load_model(), ServerConfig(port=8000, state_dir="runs/state"))
    server.serve_forever()                       # or: async with server: ...

Transport (openpi's): asyncio `websockets`, no compression, binary msgpack frames (`wcd.serve.wire`).
On connect the server sends its metadata map; then every request gets exactly one reply, with
``server_timing`` (``infer_ms``, and ``prev_total_ms`` from the second request on). A refused
request gets ``{"type": "error", "error": {"code", "message"}}`` and the connection stays open.
HTTP ``GET /healthz`` answers ``OK``.

Concurrency: requests of all connections run one at a time on a single worker thread. The
backbone is shared and torch already uses every core for one request, and one worker makes the
shared per-task state (predictor, buffer) safe without locks. After every feedback the task's
state is saved atomically to ``state_dir`` (when set), and a restarted server picks it up.

Security: binds to 127.0.0.1 by default; with an API key every websocket handshake must carry
``Authorization: Api-Key <key>`` (openpi's header) or ``Api-Key: <key>``; payloads above
``max_message_bytes`` are refused with an error reply, and frames above four times that close the
connection (websockets' own limit, so that nothing larger is ever buffered).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import hmac
import http
import logging
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from wcd.online.state import TaskState, TaskStateStore
from wcd.planner import PlannerConfig
from wcd.scores.features import feature_dims
from wcd.serve.config import SessionConfig
from wcd.serve.errors import ProtocolError
from wcd.serve.session import Session
from wcd.serve.wire import WireError, packb, unpackb
from wcd.wam.protocol import WorldActionModel

log = logging.getLogger("wcd.serve")


@dataclass(frozen=True)
class ServerConfig:
    """Where the server listens and what it accepts."""

    host: str = "127.0.0.1"
    """Interface to bind; 127.0.0.1 keeps the server local (use 0.0.0.0 only behind a firewall)."""
    port: int = 8000
    """TCP port (0: any free port, see `PolicyServer.port`)."""
    api_key: str | None = None
    """Required in every handshake as `Authorization: Api-Key <key>` when set."""
    max_message_bytes: int = 64 * 2**20
    """Largest request accepted; larger ones get a payload_too_large error reply."""
    state_dir: str | None = None
    """Folder of the per-task online state (saved after every feedback, restored on restart)."""
    save_every: int = 1
    """Save a task's state every this many feedbacks (0: only when a session ends)."""
    session: SessionConfig = field(default_factory=SessionConfig)
    """Observation keys and reply options of every session."""

    def __post_init__(self) -> None:
        if not 0 <= self.port < 65536:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")
        if self.max_message_bytes < 1024:
            raise ValueError("max_message_bytes must be at least 1024")
        if self.save_every < 0:
            raise ValueError("save_every must be >= 0")
        if self.api_key is not None and not self.api_key:
            raise ValueError("api_key must be non-empty when set")


def _error(code: str, message: str, dialect_wcd: bool = True) -> dict[str, Any]:
    reply: dict[str, Any] = {"error": {"code": code, "message": message}}
    if dialect_wcd:
        reply["type"] = "error"
    return reply


class PolicyServer:
    """Serves a `WorldActionModel` wrapped in WCD planners over websockets.

    Args:
        model: the backbone, shared by every session.
        config: network and persistence settings.
        planner: planner settings of every session (N, selector, ...).
    """

    def __init__(
        self,
        model: WorldActionModel,
        config: ServerConfig | None = None,
        planner: PlannerConfig | None = None,
    ) -> None:
        self.model = model
        self.config = config or ServerConfig()
        self.planner_config = planner or PlannerConfig()
        self.store = TaskStateStore(
            self.planner_config.predictor,
            feature_dims(model.spec),
            directory=self.config.state_dir,
            seed=self.planner_config.seed,
        )
        self.restored: list[str] = []
        """Tasks whose saved state was loaded at start."""
        if self.config.state_dir is not None:
            Path(self.config.state_dir).mkdir(parents=True, exist_ok=True)
            self.restored = self._restore()
        # one worker: the backbone and the task states are touched by one thread at a time
        self._executor = concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="wcd-planner"
        )
        self._server: Server | None = None
        self.connections = 0
        self.errors = 0
        """Error replies sent so far (all connections)."""
        self.crashes = 0
        """Requests that raised an unexpected exception (answered with internal_error)."""

    def _restore(self) -> list[str]:
        """Load every task state in the state directory now, so that a corrupt or mismatched
        file stops the server at start (a ValueError naming it), not a session later."""
        tasks = []
        for path in sorted(Path(self.config.state_dir or ".").glob("*.safetensors")):
            task = TaskState.load(path, expected_dims=self.store.dims).task
            if self.store.path(task) != path:
                raise ValueError(f"{path} holds task {task!r}, expected in {self.store.path(task)}")
            self.store.get(task)
            tasks.append(task)
        if tasks:
            log.info("wcd serve: restored %d task state(s): %s", len(tasks), ", ".join(tasks))
        return tasks

    # -- lifecycle ------------------------------------------------------------------------------
    async def start(self) -> None:
        """Bind and start accepting connections (returns once listening)."""
        cfg = self.config
        self._server = await serve(
            self._handler,
            cfg.host,
            cfg.port,
            compression=None,
            max_size=4 * cfg.max_message_bytes,
            process_request=self._process_request,
            ping_interval=None,  # a long decision must not look like a dead peer
            ping_timeout=None,
        )
        log.info("wcd serve: listening on ws://%s:%d", cfg.host, self.port)

    @property
    def port(self) -> int:
        """The bound port (useful with port 0)."""
        if self._server is None:
            return self.config.port
        return int(next(iter(self._server.sockets)).getsockname()[1])

    async def stop(self) -> None:
        """Close every connection, save every task's state, and stop."""
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
        await asyncio.get_running_loop().run_in_executor(self._executor, self.store.save)

    async def __aenter__(self) -> PolicyServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def serve_forever(self) -> None:
        await self.start()
        try:
            await asyncio.Future()
        finally:
            await self.stop()

    def close(self) -> None:
        self._executor.shutdown(wait=True)

    # -- HTTP: health and authentication ------------------------------------------------------
    def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        key = self.config.api_key
        if key is not None:
            header = request.headers.get("Authorization", "")
            given = header[len("Api-Key ") :] if header.startswith("Api-Key ") else None
            given = given if given is not None else request.headers.get("Api-Key")
            if given is None or not hmac.compare_digest(given.encode(), key.encode()):
                return connection.respond(
                    http.HTTPStatus.UNAUTHORIZED, "missing or wrong API key\n"
                )
        return None

    # -- websocket ------------------------------------------------------------------------------
    async def _run(self, fn: Any, *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(self._executor, fn, *args)

    async def _handler(self, ws: ServerConnection) -> None:
        self.connections += 1
        session = await self._run(
            Session, self.model, self.planner_config, self.store, self.config.session
        )
        await ws.send(packb(session.metadata()))
        prev_total: float | None = None
        feedbacks = 0
        try:
            while True:
                try:
                    data = await ws.recv()
                except ConnectionClosed:
                    break
                t0 = time.monotonic()
                wcd_dialect = True
                try:
                    msg = unpackb(data, max_bytes=self.config.max_message_bytes)
                    wcd_dialect = isinstance(msg, dict) and "type" in msg
                    t1 = time.monotonic()
                    reply = await self._run(session.handle, msg)
                    infer_ms = (time.monotonic() - t1) * 1000
                    if "record" in reply and session.task is not None:
                        feedbacks += 1
                        every = self.config.save_every
                        if self.config.state_dir is not None and every and feedbacks % every == 0:
                            await self._run(self.store.save, session.task)
                except WireError as exc:
                    code = (
                        "payload_too_large"
                        if "exceeds the limit" in str(exc)
                        else "malformed_message"
                    )
                    reply, infer_ms = _error(code, str(exc)), 0.0
                except ProtocolError as exc:
                    reply, infer_ms = _error(exc.code, exc.message, wcd_dialect), 0.0
                except Exception as exc:  # a bug: answer, log, keep serving
                    self.crashes += 1
                    log.error("wcd serve: internal error\n%s", traceback.format_exc())
                    reply = _error("internal_error", f"{type(exc).__name__}: {exc}", wcd_dialect)
                    infer_ms = 0.0
                if "error" in reply:
                    self.errors += 1
                timing = {"infer_ms": infer_ms}
                if prev_total is not None:
                    timing["prev_total_ms"] = prev_total * 1000
                reply["server_timing"] = timing
                try:
                    await ws.send(packb(reply))
                except ConnectionClosed:
                    break
                prev_total = time.monotonic() - t0
        finally:
            if self.config.state_dir is not None and session.task is not None:
                await self._run(self.store.save, session.task)


class BackgroundServer:
    """A `PolicyServer` on its own event loop in a daemon thread (tests, notebooks, benchmarks).

    with BackgroundServer(model, ServerConfig(port=0)) as srv:
        client = PolicyClient(port=srv.port)
    """

    def __init__(
        self,
        model: WorldActionModel,
        config: ServerConfig | None = None,
        planner: PlannerConfig | None = None,
    ) -> None:
        self.server = PolicyServer(model, config, planner)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)

    @property
    def port(self) -> int:
        return self.server.port

    def start(self) -> BackgroundServer:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self.server.start(), self._loop).result(timeout=30)
        return self

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self.server.stop(), self._loop).result(timeout=60)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=30)
        self.server.close()
        self._loop.close()

    def __enter__(self) -> BackgroundServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
