"""The WCD policy server: a WCD planner per websocket connection over one shared backbone.

    server = PolicyServer(load_model(), ServerConfig(port=8000, state_dir="runs/state"))
    await server.serve_forever()                 # or: async with server: ...

Transport (openpi's): asyncio `websockets`, no compression, binary msgpack frames (`wcd_client.wire`).
On connect the server sends its metadata map; then every request gets exactly one reply, with
``server_timing`` (``infer_ms``, and ``prev_total_ms`` from the second request on). A refused
request gets ``{"type": "error", "error": {"code", "message"}}`` (a text frame for an openpi
message, as openpi's server sends its failures) and the connection stays open.
HTTP ``GET /healthz`` answers ``OK``.

Concurrency: the event loop only moves bytes. Planner requests (reset, infer, feedback) of all
connections run one at a time on a single worker thread: the backbone is shared, torch already
uses every core for one request, and one worker makes the shared per-task state (predictor,
buffer) safe without locks. Decoding and encoding run on a small codec pool, so that one large
message never stalls the other connections, and ``metadata``, ``status`` and new sessions are
answered beside the worker, not behind it (``status`` of a task waits only for a request that
is changing that task's state). After every feedback the task's state is saved atomically to
``state_dir`` (when set), and a restarted server picks it up.

Limits: a connection cap (HTTP 503 beyond it), a frame limit equal to ``max_message_bytes``
(close code 1009 beyond it), keepalive pings, an idle timeout between requests and a read
timeout for one request to arrive (close codes 1000 and 1008). `stop` is graceful: it stops
listening, lets every request under way finish and send its reply, closes the connections with
1001 and saves every task's state.

Security: binds to 127.0.0.1 by default; with an API key every websocket handshake must carry
``Authorization: Api-Key <key>`` (openpi's header) or ``Api-Key: <key>``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import functools
import logging
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.frames import CloseCode

from wcd.online.persist import CorruptStateError, read_header
from wcd.planner import PlannerConfig, progress_head_for
from wcd.scores.features import feature_dims
from wcd.serve.admission import Admission, quiet_websockets_logger
from wcd.serve.connection import TimedConnection, peer
from wcd.serve.errors import ProtocolError
from wcd.serve.server_config import ServerConfig, read_api_key_file
from wcd.serve.session import Session
from wcd.serve.task_budget import BudgetedTaskStore
from wcd.wam.protocol import WorldActionModel
from wcd_client.wire import WireError, packb, unpackb

log = logging.getLogger("wcd.serve")

T = TypeVar("T")

INLINE_DECODE_BYTES = 64 * 1024
"""Requests up to this size are decoded on the event loop: a hop to the codec pool would cost
more than decoding them."""
CODEC_THREADS = 2
"""Threads that decode requests and encode replies."""
CONTROL_THREADS = 2
"""Threads that create sessions and answer ``status`` beside the planner worker."""
MAX_QUEUED_FRAMES = 2
"""Received frames buffered while a request is being answered before reading pauses: the
protocol is request/reply, so a client never has more than one request in flight."""


def _error(code: str, message: str, dialect_wcd: bool = True) -> dict[str, Any]:
    reply: dict[str, Any] = {"error": {"code": code, "message": message}}
    if dialect_wcd:
        reply["type"] = "error"
    return reply


def _writes_task_state(msg: dict[str, Any]) -> bool:
    """Whether a planner request may change a task's shared state (reset, feedback) and not only
    read it (infer). When unsure, True: the price is a ``status`` that waits a little. Only our
    ``infer`` and LingBot-VA's plain ``obs`` only read; an openpi observation may start an
    episode or be the feedback of the chunk before it."""
    kind = msg.get("type")
    if kind is not None:
        return kind != "infer"
    lingbot_infer = "obs" in msg and not (msg.get("reset") or msg.get("compute_kv_cache"))
    return not lingbot_infer


def _tasks_touched(session: Session, msg: dict[str, Any], known: set[str]) -> list[str]:
    """The tasks whose state a writing request may change: the session's, and the one a reset
    or a prompt names where `known` (the store's tasks) holds it: a ``status`` reads a task on
    a control thread only once the store has it (a new task's first reset makes it on the
    worker), and a name from a message is not yet checked."""
    named = [n for n in (msg.get("task"), msg.get("prompt")) if isinstance(n, str) and n in known]
    return sorted({t for t in (session.task, *named) if t is not None})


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
        # loaded and checked once, before any connection: shared by every session's planner
        self.progress_head = progress_head_for(model, self.planner_config)
        api_key = self.config.api_key
        if self.config.api_key_file is not None:
            api_key = read_api_key_file(self.config.api_key_file)
        self.admission = Admission(self.config, api_key)
        """Health checks, the API key and the connection caps of every handshake."""
        self.store = BudgetedTaskStore(
            self.planner_config.predictor,
            feature_dims(model.spec),
            directory=self.config.state_dir,
            seed=self.planner_config.seed,
            max_files=self.config.max_task_files,
            max_bytes=self.config.max_task_bytes,
            backbone_sha256=getattr(model, "weights_sha256", None),
        )
        # every connection builds a session from these settings: one built now refuses a
        # setting no connection could be served with (image keys that cannot split the frame)
        # at start, with its ValueError, not with a closed socket on every connection
        Session(model, self.planner_config, self.store, self.config.session, self.progress_head)
        self.restored: list[str] = []
        """Tasks whose saved state was found at start (loaded when first used)."""
        if self.config.state_dir is not None:
            Path(self.config.state_dir).mkdir(parents=True, exist_ok=True)
            self.restored = self._restore()
        # one planner worker: the backbone and the task states are changed by one thread at a time
        self._executor = concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="wcd-planner"
        )
        self._codec = concurrent.futures.ThreadPoolExecutor(
            max_workers=CODEC_THREADS, thread_name_prefix="wcd-codec"
        )
        self._control = concurrent.futures.ThreadPoolExecutor(
            max_workers=CONTROL_THREADS, thread_name_prefix="wcd-control"
        )
        # held by the worker while a request changes a task's state, and by `status` of that
        # task, so that a status never reads a half-trained predictor
        self._task_locks: dict[str, threading.Lock] = {}
        self._task_locks_guard = threading.Lock()
        self._server: Server | None = None
        self._admitted = self.admission.admitted
        self.refusals = self.admission.refusals
        """Refused handshakes by reason, logged at a bounded rate (`wcd.serve.admission`)."""
        self._summaries: asyncio.Task[None] | None = None
        self._stopping = False
        self.connections = 0
        """Websocket connections served so far."""
        self.errors = 0
        """Error replies sent so far (all connections)."""
        self.crashes = 0
        """Requests that raised an unexpected exception (answered with internal_error)."""

    def _restore(self) -> list[str]:
        """The tasks with a saved state in the state directory, read from the files' headers.

        Their tensors are loaded by the store when a session first resets to the task, so that
        a folder of many tasks opens at once; an unreadable file is moved aside by the store then
        (and skipped here), a file of another backbone refuses that task's reset.
        """
        tasks = []
        for path in sorted(Path(self.config.state_dir or ".").glob("*.safetensors")):
            try:
                task = read_header(path).get("task")
            except CorruptStateError:
                continue
            if isinstance(task, str) and self.store.path(task) == path:
                tasks.append(task)
        if tasks:  # task names are free text: a few, cut short, are enough for a log line
            shown = ", ".join(repr(t[:40]) for t in tasks[:8]) + (", ..." if len(tasks) > 8 else "")
            log.info("wcd serve: found %d saved task state(s): %s", len(tasks), shown)
        return tasks

    # -- lifecycle ------------------------------------------------------------------------------
    async def start(self) -> None:
        """Bind and start accepting connections (returns once listening)."""
        cfg = self.config
        self._stopping = False
        self._server = await serve(
            self._handler,
            cfg.host,
            cfg.port,
            compression=None,
            max_size=cfg.max_message_bytes,
            max_queue=MAX_QUEUED_FRAMES,
            process_request=self.admission.process_request,
            process_response=self.admission.process_response,
            # websockets spells "no limit" None; our configs spell it 0 (settable on a command line)
            open_timeout=cfg.handshake_timeout or None,
            ping_interval=cfg.ping_interval or None,
            ping_timeout=cfg.ping_timeout or None,
            create_connection=TimedConnection,
            logger=quiet_websockets_logger(),
        )
        self._summaries = asyncio.get_running_loop().create_task(self._summarize_refusals())
        log.info("wcd serve: listening on ws://%s:%d", cfg.host, self.port)

    async def _summarize_refusals(self) -> None:
        """One summary line of the refusals not logged, per `refusal_log_interval`."""
        while True:
            await asyncio.sleep(self.config.refusal_log_interval)
            self.refusals.flush()

    @property
    def port(self) -> int:
        """The bound port (useful with port 0)."""
        if self._server is None:
            return self.config.port
        return int(next(iter(self._server.sockets)).getsockname()[1])

    @property
    def refused(self) -> int:
        """Handshakes refused because `ServerConfig.max_connections` were open, or
        `max_connections_per_peer` from the same address."""
        return self.admission.refused

    @property
    def open_connections(self) -> int:
        """Websocket connections open now (counted against `ServerConfig.max_connections`)."""
        return len(self._admitted)

    async def stop(self) -> None:
        """Stop gracefully: stop listening, let every request under way finish and send its
        reply, close every connection (code 1001) and save every task's state.

        Idle connections are closed at once. A request still running after
        `ServerConfig.shutdown_timeout` loses its connection, but the save waits for it, so
        what it acknowledged to the planner is saved too.
        """
        server = self._server
        if server is not None:
            self._stopping = True
            server.close(close_connections=False)  # handshakes under way now get HTTP 503
            for conn in list(self._admitted):
                if not conn.busy:  # a busy one closes itself once its reply is sent
                    conn.close_soon(CloseCode.GOING_AWAY, "server shutting down")
            try:
                # shielded: on a timeout the wait goes on below, after the connections are dropped
                closed = asyncio.shield(server.wait_closed())
                await asyncio.wait_for(closed, self.config.shutdown_timeout)
            except asyncio.TimeoutError:  # TimeoutError from 3.11 on; its own class on 3.10
                busy = [conn for conn in self._admitted if conn.busy]
                log.warning(
                    "wcd serve: %d request(s) still running after %g s; dropping their connections",
                    len(busy),
                    self.config.shutdown_timeout,
                )
                for conn in list(self._admitted):
                    conn.transport.abort()
                await server.wait_closed()  # the handlers return once the worker is done
            self._server = None
        if self._summaries is not None:
            self._summaries.cancel()
            self._summaries = None
            self.refusals.flush()
        await self._on(self._executor, self.store.save)

    async def __aenter__(self) -> PolicyServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def serve_forever(self, until: asyncio.Event | None = None) -> None:
        """Serve until `until` is set (or forever), then `stop`."""
        await self.start()
        try:
            if until is None:
                await asyncio.Future()
            else:
                await until.wait()
        finally:
            await self.stop()

    def close(self) -> None:
        """Release the worker threads (after `stop`)."""
        for pool in (self._executor, self._codec, self._control):
            pool.shutdown(wait=True)

    # -- websocket ------------------------------------------------------------------------------
    async def _on(self, pool: concurrent.futures.Executor, fn: Callable[..., T], *args: Any) -> T:
        return await asyncio.get_running_loop().run_in_executor(pool, fn, *args)

    def _task_lock(self, task: str | None) -> contextlib.AbstractContextManager[Any]:
        if task is None:
            return contextlib.nullcontext()
        with self._task_locks_guard:
            return self._task_locks.setdefault(task, threading.Lock())

    async def _decode(self, data: Any) -> Any:
        limit = self.config.max_message_bytes
        if not isinstance(data, bytes | bytearray) or len(data) <= INLINE_DECODE_BYTES:
            return unpackb(data, max_bytes=limit)
        return await self._on(self._codec, functools.partial(unpackb, max_bytes=limit), data)

    async def _handler(self, ws: ServerConnection) -> None:
        assert isinstance(ws, TimedConnection)
        self.connections += 1
        client = _Client(
            await self._on(
                self._control,
                functools.partial(Session, progress_head=self.progress_head),
                self.model,
                self.planner_config,
                self.store,
                self.config.session,
            )
        )
        try:
            try:
                await ws.send(packb(client.session.metadata()))
            except ConnectionClosed:
                self.refusals.refused(
                    "closed_before_metadata",
                    "wcd serve: %s closed before the metadata was sent",
                    peer(ws),
                )
                return
            prev_total: float | None = None
            while not self._stopping:
                ws.expect_request()
                try:
                    data = await ws.recv()
                except ConnectionClosed:
                    break
                ws.request_received()
                t0 = time.monotonic()
                reply, infer_ms = await self._answer(client, data)
                if isinstance(reply, str):  # an openpi refusal: text, as openpi's server sends
                    self.errors += 1
                    try:
                        await ws.send(reply)
                    except ConnectionClosed:
                        break
                    prev_total = time.monotonic() - t0
                    continue
                if "error" in reply:
                    self.errors += 1
                timing = {"infer_ms": infer_ms}
                if prev_total is not None:
                    timing["prev_total_ms"] = prev_total * 1000
                reply["server_timing"] = timing
                try:
                    payload = await self._on(self._codec, packb, reply)
                except WireError as exc:  # a reply the wire cannot carry is a bug of ours
                    self.crashes += 1
                    log.error("wcd serve: cannot encode a reply\n%s", traceback.format_exc())
                    error = _error("internal_error", str(exc))
                    error["server_timing"] = timing
                    payload = packb(error)
                try:
                    await ws.send(payload)
                except ConnectionClosed:
                    break
                prev_total = time.monotonic() - t0
            if self._stopping:
                ws.busy = False
                await ws.close(CloseCode.GOING_AWAY, "server shutting down")
        finally:
            ws.busy = False
            await self._on(self._executor, self._end_session, client.session)

    def _end_session(self, session: Session) -> None:
        """On the planner worker, once a connection has closed: the trainings its episode
        still owes (a deferred update trains at the next step, which will not come; openpi's
        and LingBot-VA's clients never ask for them), then its task's state saved, so every
        acknowledged feedback is learned and kept."""
        task = session.task
        if task is None:
            return
        try:
            with self._task_lock(task):
                session.planner.finish_episode()
        except Exception as exc:  # a failed training; the rows it was given are kept
            log.error("wcd serve: the session's last training failed: %s", exc)
        if self.config.state_dir is not None:
            try:
                self.store.save(task)
            except Exception as exc:  # e.g. a full disk; `stop` tries every task again
                log.error("wcd serve: could not save the task state at session end: %s", exc)

    async def _answer(self, client: _Client, data: Any) -> tuple[dict[str, Any] | str, float]:
        """The reply to one frame and the milliseconds spent computing it; a refusal of an
        openpi message is its text (`Session.text_errors`)."""
        wcd_dialect = True
        text = False
        try:
            msg = await self._decode(data)
            wcd_dialect = isinstance(msg, dict) and "type" in msg
            text = client.session.text_errors(msg)
            kind = msg.get("type") if isinstance(msg, dict) else None
            t1 = time.monotonic()
            if not isinstance(msg, dict) or kind == "metadata":
                # no planner behind these: a refusal of a non-map, or the metadata map
                reply = client.session.handle(msg)
            elif kind == "status":
                task = msg.get("task", client.session.task)
                if isinstance(task, str) and task in self.store.tasks():
                    reply = await self._on(self._control, self._status, client, msg, task)
                else:  # may load a state from disk: only the worker adds states to the store
                    reply = await self._on(self._executor, client.session.handle, msg)
            else:
                reply = await self._on(self._executor, self._plan, client, msg)
            return reply, (time.monotonic() - t1) * 1000
        except WireError as exc:
            return _error(exc.code, str(exc)), 0.0
        except ProtocolError as exc:
            if text:
                return f"wcd serve refused the request ({exc.code}): {exc.message}", 0.0
            return _error(exc.code, exc.message, wcd_dialect), 0.0
        except Exception as exc:  # a bug: answer, log, keep serving
            self.crashes += 1
            log.error("wcd serve: internal error\n%s", traceback.format_exc())
            if text:
                return f"wcd serve failed (internal_error): {type(exc).__name__}: {exc}", 0.0
            return _error("internal_error", f"{type(exc).__name__}: {exc}", wcd_dialect), 0.0

    def _status(self, client: _Client, msg: dict[str, Any], task: str) -> dict[str, Any]:
        """On a control thread: a task's status, never in the middle of a change to it."""
        with self._task_lock(task):
            return client.session.handle(msg)

    def _plan(self, client: _Client, msg: dict[str, Any]) -> dict[str, Any]:
        """On the planner worker: one planner request, and the save it calls for."""
        session = client.session
        with contextlib.ExitStack() as locks:
            if _writes_task_state(msg):
                known = set(self.store.tasks())
                for task in _tasks_touched(session, msg, known):  # in one order: no deadlock
                    locks.enter_context(self._task_lock(task))
            reply = session.handle(msg)
        if "record" in reply and session.task is not None:
            client.feedbacks += 1
            every = self.config.save_every
            if self.config.state_dir is not None and every and client.feedbacks % every == 0:
                # saved before the reply leaves: an acknowledged feedback is on disk
                self.store.save(session.task)
        return reply


class _Client:
    """What the server keeps per connection: its session and its feedback count."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self.feedbacks = 0
