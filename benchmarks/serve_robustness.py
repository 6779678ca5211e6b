"""The policy server's robustness targets, each measured in one run: soak, fuzz and stop signals.

    python benchmarks/serve_robustness.py [--soak-requests 1000] [--fuzz-messages 10000]
        [--kills 20] [--save-every 3] [--seed 0]
    python benchmarks/serve_robustness.py --soak-requests 20 --fuzz-messages 200 --kills 1  # smoke

Every part starts `wcd serve` as a subprocess (the reference TinyWAM, `--planner.n_candidates 2`,
`--threads 1`, port 0 on 127.0.0.1) and talks to it over loopback only. Every part is bounded in
count and in time (`--part-seconds`), and the script stops by itself.

1. **Soak.** 8 concurrent sessions, each on its own task, send `--soak-requests` requests each:
   episodes of infers and feedbacks in three dialects (`wcd`; LingBot-VA's reset, `obs` and
   `compute_kv_cache`; openpi's flat `observation/...` infer, one session without any reset via
   `--server.session.default_task`), with about 5 % hostile messages between them
   (`wcd.testing.fuzz`). Meanwhile a prober in its own process times `GET /healthz` and a fresh
   connection's `metadata` map. Counted: rows crossed or lost (each task's buffer from `status`
   against the feedbacks its session got a record for), non-finite actions received, internal
   errors, server deaths (the process alive and `/healthz` answering at the end), and the
   probes' p99.
2. **Fuzz.** `--fuzz-messages` new messages over one connection (a new one after a 1009 close):
   `wcd.testing.fuzz.mutate` of valid messages and of the server's defect payloads
   (`wcd.testing.fuzz.defect_payload`: many small elements, deep nesting, huge names,
   NaN/inf/1e300/int64-max states and actions, extension types, array markers other than
   true, numbers as text, camera shapes), with valid episode steps between them. After every
   message the session's `status` is read. Counted: crashes (an `internal_error` reply, a
   dropped connection, a non-map reply, a dead server), refusals without a known error code,
   and refusals after which the status differs from the one before.
3. **Signals.** `--kills` SIGTERMs and as many SIGKILLs, in a seeded order and at seeded random
   moments, while two sessions stream feedbacks to `wcd serve --server.state_dir D
   --server.save_every K` (K = `--save-every`, 3 by default). The state folder is kept across
   the restarts. After each stop every file in it is loaded with `wcd.online.persist.load_state`.
   Counted: acknowledged rows missing after a SIGTERM, rows missing after a SIGKILL beyond the
   save window (the server saves a task on every K-th feedback of a connection, before its
   reply, so at most K - 1 acknowledged rows per session may be lost), and corrupt files.

Output: one line `target NAME VALUE` per target (machine-readable), then a human summary.
The exit status is 0 (`--strict`: 1 when a target is missed).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import multiprocessing as mp
import random
import re
import signal
import sys
import tempfile
import threading
import time
import urllib.request
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from wcd.serve.client import PolicyClient, ServerError
from wcd.serve.errors import ERROR_CODES
from wcd.serve.wire import packb, unpackb
from wcd.testing.fuzz import DEFECT_KINDS, defect_payload, mutate
from wcd.testing.serve_process import ServeProcess

SOAK_SESSIONS = 8
LATENCY_TARGET_MS = 50.0
EPISODE_STEPS = 12  # decision steps per episode before the next reset
FUZZ_MAX_BYTES = 2 * 2**20  # the fuzz server's --server.max_message_bytes: larger frames get 1009
STATUS_KEYS = ("task", "episodes", "buffer", "added", "updates", "predictor_checksum", "step")


# -- the server under test ----------------------------------------------------------------------


def Server(extra: list[str], n: int = 2) -> ServeProcess:
    """`wcd serve` started on 127.0.0.1, port 0, with N = `n` and `extra` arguments.

    Every session and probe of the soak comes from the one loopback address, so the per-peer
    slots are lifted (the connection cap still holds)."""
    args = ["--planner.n_candidates", str(n), "--server.max_connections_per_peer", "0", *extra]
    return ServeProcess(args).start()


TEXT_REFUSAL = re.compile(r"wcd serve refused the request \((\w+)\): (.*)", re.S)


def as_reply(raw: Any) -> Any:
    """A reply as a map: a text refusal (how openpi-style messages are refused) becomes the
    error map it stands for; text of any other form becomes an error without a code."""
    if isinstance(raw, str):
        found = TEXT_REFUSAL.fullmatch(raw)
        code, message = (found.group(1), found.group(2)) if found else (None, raw)
        return {"error": {"code": code, "message": message}}
    return raw


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def arrays(reply: Any) -> Iterator[np.ndarray]:
    """Every action array of a reply."""
    if isinstance(reply, dict):
        for key in ("actions", "action", "candidates"):
            if isinstance(reply.get(key), np.ndarray):
                yield reply[key]


# -- 1. soak ------------------------------------------------------------------------------------


def probe(port: int, stop: Any, out: Any, interval: float) -> None:
    """Prober process: time GET /healthz and a fresh connection's metadata until `stop` is set."""
    healthz: list[float] = []
    metadata: list[float] = []
    request: list[float] = []
    failures = 0
    url = f"http://127.0.0.1:{port}/healthz"
    while not stop.is_set():
        t0 = time.perf_counter()
        try:
            with urllib.request.urlopen(url, timeout=30) as r:
                r.read()
            healthz.append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            with connect(f"ws://127.0.0.1:{port}", compression=None, open_timeout=30) as ws:
                unpackb(ws.recv(timeout=30))
                metadata.append((time.perf_counter() - t0) * 1e3)
                t0 = time.perf_counter()
                ws.send(packb({"type": "metadata"}))
                unpackb(ws.recv(timeout=30))
                request.append((time.perf_counter() - t0) * 1e3)
        except (OSError, ConnectionClosed, TimeoutError):
            failures += 1
        time.sleep(interval)
    out.put({"healthz": healthz, "metadata": metadata, "request": request, "failures": failures})


@dataclass
class SoakStats:
    sent: int = 0
    acked: int = 0
    hostile: int = 0
    nonfinite: int = 0
    internal_errors: int = 0
    dropped: int = 0
    reconnects: int = 0
    unexpected_errors: Counter[str] = field(default_factory=Counter)
    hostile_codes: Counter[str] = field(default_factory=Counter)
    expected_rows: int = 0
    status_rows: int = -1
    status_added: int = -1
    status_task: str = ""
    error: str = ""


class SoakSession:
    """One soak session: episodes of one task in one dialect, with hostile messages between."""

    def __init__(
        self, index: int, task: str, dialect: str, port: int, meta: dict[str, Any], args: Any
    ) -> None:
        self.index, self.task, self.dialect, self.port = index, task, dialect, port
        self.rng = random.Random(args.seed * 1000 + index)
        self.nprng = np.random.default_rng(args.seed * 1000 + index)
        self.requests = args.soak_requests
        self.deadline = time.monotonic() + args.part_seconds
        self.length, self.dim = meta["chunk_length"], meta["action_dim"]
        self.frames_k = meta["frames_per_chunk"]
        self.frame_shape = tuple(meta["observation"]["image"]["shape"])
        self.state_dim = meta["observation"]["state"]["shape"][0]
        self.stats = SoakStats()
        self.pending: np.ndarray | None = None  # the chunk in the dialect's layout
        self.first = True  # next infer is the episode's first
        self.steps = 0
        self.implicit_start = dialect == "openpi-default"  # no reset: default_task starts it

    # frames and states the planner cannot tell from a camera's: random, seeded
    def frame(self, n: int | None = None) -> np.ndarray:
        shape = self.frame_shape if n is None else (n, *self.frame_shape)
        return self.nprng.integers(0, 256, shape, dtype=np.uint8)

    def state(self, n: int | None = None) -> np.ndarray:
        shape = (self.state_dim,) if n is None else (n, self.state_dim)
        return self.nprng.uniform(-1, 1, shape).astype(np.float32)

    def send(self, client: PolicyClient, data: bytes) -> dict[str, Any]:
        self.stats.sent += 1
        reply = as_reply(client.send_raw(data))
        if not isinstance(reply, dict):
            raise RuntimeError(f"a reply that is not a map: {type(reply).__name__}")
        reply.pop("server_timing", None)
        for arr in arrays(reply):
            if not np.isfinite(arr).all():
                self.stats.nonfinite += 1
        err = reply.get("error")
        if isinstance(err, dict) and err.get("code") == "internal_error":
            self.stats.internal_errors += 1
        return reply

    def reset(self, client: PolicyClient) -> None:
        seed = self.rng.randrange(2**31)
        if self.dialect == "lingbot":
            msg: dict[str, Any] = {"reset": True, "prompt": self.task, "seed": seed}
        else:
            msg = {"type": "reset", "task": self.task, "seed": seed}
        reply = self.send(client, packb(msg))
        if "error" in reply:
            self.stats.unexpected_errors[f"reset:{reply['error'].get('code')}"] += 1
        self.pending, self.first, self.steps = None, True, 0

    def infer(self, client: PolicyClient) -> None:
        if self.dialect == "lingbot":
            obs = {"observation.images.cam_high": self.frame(), "observation.state": self.state()}
            msg: dict[str, Any] = {"obs": obs, "prompt": self.task, "video_guidance_scale": 5}
            key = "action"
        elif self.dialect.startswith("openpi"):
            msg = {
                "observation/image": self.frame(),
                "observation/state": self.state(),
                "prompt": self.task,
            }
            key = "actions"
        else:
            msg = {"type": "infer"}
            if self.first:
                msg["observation"] = {"image": self.frame(), "state": self.state()}
            key = "actions"
        reply = self.send(client, packb(msg))
        if "error" in reply:
            self.stats.unexpected_errors[f"infer:{reply['error'].get('code')}"] += 1
            self.resync(client)
            return
        self.pending, self.first = reply[key], False

    def feedback(self, client: PolicyClient) -> None:
        assert self.pending is not None
        if self.dialect == "lingbot":
            per = self.pending.shape[2] // 4 or 1  # a key frame every N_per / 4 actions
            n = (self.pending.shape[1] - (1 if self.steps == 0 else 0)) * (
                self.pending.shape[2] // per
            )
            obs = [
                {"observation.images.cam_high": self.frame(), "observation.state": self.state()}
                for _ in range(n)
            ]
            msg: dict[str, Any] = {"obs": obs, "compute_kv_cache": True, "state": self.pending}
        else:
            k = self.frames_k
            msg = {
                "type": "feedback",
                "observation": {"image": self.frame(k), "state": self.state(k)},
                "executed_actions": self.pending,
            }
        reply = self.send(client, packb(msg))
        if "error" in reply:
            self.stats.unexpected_errors[f"feedback:{reply['error'].get('code')}"] += 1
            self.resync(client)
            return
        if not isinstance(reply.get("record"), dict):
            self.stats.unexpected_errors["feedback:no record"] += 1
        self.stats.acked += 1
        self.pending, self.steps = None, self.steps + 1

    def resync(self, client: PolicyClient) -> None:
        """After a surprise (a hostile message that was accepted): put the episode in order."""
        status = self.send(client, packb({"type": "status"}))
        if status.get("task") not in (None, self.task):
            self.stats.unexpected_errors["task switched"] += 1
        if status.get("pending"):  # a chunk waits: feed it back whole
            k = self.frames_k
            msg = {"type": "feedback", "observation": {"image": self.frame(k)}}
            reply = self.send(client, packb(msg))
            if "record" in reply:
                self.stats.acked += 1
        self.reset(client)

    def hostile(self, client: PolicyClient) -> None:
        """One message from `wcd.testing.fuzz`; an accepted one is accounted as what it was."""
        self.stats.hostile += 1
        if self.rng.random() < 0.5:
            kind = self.rng.choice([k for k in DEFECT_KINDS if k != "many_small_elements"])
            data = defect_payload(
                self.rng,
                kind,
                self.frame_shape,
                (self.length, self.dim),
                self.state_dim,
                self.frames_k,
            )
        else:
            k = self.frames_k
            template = self.rng.choice(
                [
                    packb(
                        {
                            "type": "infer",
                            "observation": {"image": self.frame(), "state": self.state()},
                        }
                    ),
                    packb({"type": "feedback", "observation": {"image": self.frame(k)}}),
                    packb({"obs": {"image": self.frame()}, "prompt": self.task}),
                    packb({"type": "status"}),
                ]
            )
            data = mutate(template, self.rng, max_edits=6)
        reply = self.send(client, data)
        err = reply.get("error")
        if isinstance(err, dict):
            self.stats.hostile_codes[str(err.get("code"))] += 1
            return
        self.stats.hostile_codes["accepted"] += 1
        if "record" in reply:  # a mutated feedback that was still valid: a row was added
            self.stats.acked += 1
            self.pending, self.steps = None, self.steps + 1
        elif any(True for _ in arrays(reply)) or reply.get("type") == "reset" or reply == {}:
            self.resync(client)

    def run(self) -> None:
        stats = self.stats
        try:
            client = PolicyClient(port=self.port)
            if not self.implicit_start:
                self.reset(client)
            while stats.sent < self.requests and time.monotonic() < self.deadline:
                try:
                    if self.rng.random() < 0.05:
                        self.hostile(client)
                    elif self.pending is None and self.steps >= EPISODE_STEPS:
                        self.reset(client)
                    elif self.pending is None:
                        self.infer(client)
                    else:
                        self.feedback(client)
                except ConnectionClosed as exc:
                    if exc.rcvd is None or exc.rcvd.code != 1009:
                        stats.dropped += 1
                    stats.reconnects += 1
                    client = PolicyClient(port=self.port)
                    self.implicit_start = False
                    self.reset(client)
            status = client.status(self.task)
            stats.status_rows, stats.status_added = status["buffer"], status["added"]
            stats.status_task = status["task"]
            client.close()
        except Exception as exc:  # reported, never raised past the thread
            stats.error = f"{type(exc).__name__}: {exc}"


def soak(args: argparse.Namespace, tasks: tuple[str, ...]) -> dict[str, float]:
    dialects = ["wcd", "wcd", "wcd", "lingbot", "lingbot", "openpi", "openpi", "openpi-default"]
    default_task = tasks[SOAK_SESSIONS - 1]
    server = Server(["--server.session.default_task", default_task])
    t0 = time.perf_counter()
    with PolicyClient(port=server.port) as c:
        meta = c.metadata
    ctx = mp.get_context("spawn")
    stop, out = ctx.Event(), ctx.Queue()
    prober = ctx.Process(target=probe, args=(server.port, stop, out, 0.05), daemon=True)
    prober.start()
    sessions = [
        SoakSession(i, tasks[i], dialects[i], server.port, meta, args) for i in range(SOAK_SESSIONS)
    ]
    threads = [threading.Thread(target=s.run, daemon=True) for s in sessions]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=args.part_seconds + 120)
    stop.set()
    probes = out.get(timeout=120)
    prober.join(timeout=30)
    seconds = time.perf_counter() - t0
    alive, healthy = server.alive(), server.healthy()
    deaths = int(not (alive and healthy))
    tracebacks = server.tracebacks()
    server.stop()
    mismatch, rows = 0, 0
    for s in sessions:
        st = s.stats
        if st.error or st.status_rows != st.acked or st.status_added != st.acked:
            mismatch += 1 if st.status_rows < 0 else abs(st.status_rows - st.acked) or 1
        rows += max(st.status_rows, 0)
    sent = sum(s.stats.sent for s in sessions)
    print(
        f"soak: {sent} requests from {SOAK_SESSIONS} sessions in {seconds:.0f} s "
        f"({sent / seconds:.1f}/s), {rows} rows saved in buffers"
    )
    for s in sessions:
        st = s.stats
        print(
            f"  session {s.index} {s.dialect:14s} {s.task:22s} sent {st.sent:5d} hostile {st.hostile:3d} "
            f"acked {st.acked:4d} buffer {st.status_rows:4d} added {st.status_added:4d} "
            f"reconnects {st.reconnects} dropped {st.dropped}"
            + (f" unexpected {dict(st.unexpected_errors)}" if st.unexpected_errors else "")
            + (f" ERROR {st.error}" if st.error else "")
        )
    hostile = sum((s.stats.hostile_codes for s in sessions), Counter())
    print(f"  hostile replies: {dict(sorted(hostile.items()))}")
    for name in ("healthz", "metadata", "request"):
        v = probes[name]
        print(
            f"  probe {name}: {len(v)} samples, p50 {percentile(v, 50):.1f} ms, "
            f"p99 {percentile(v, 99):.1f} ms, max {max(v, default=math.nan):.1f} ms"
        )
    print(
        f"  probe failures {probes['failures']}; server alive {alive}, /healthz {healthy}, "
        f"tracebacks in its log {tracebacks}"
    )
    return {
        "soak_requests": sent,
        "soak_crossed_or_lost_rows": mismatch,
        "soak_nonfinite_actions": sum(s.stats.nonfinite for s in sessions),
        "soak_internal_errors": sum(s.stats.internal_errors for s in sessions) + tracebacks,
        "soak_dropped_connections": sum(s.stats.dropped for s in sessions)
        + sum(bool(s.stats.error) for s in sessions),
        "soak_server_deaths": deaths,
        "soak_healthz_p99_ms": round(percentile(probes["healthz"], 99), 2),
        "soak_metadata_p99_ms": round(percentile(probes["metadata"], 99), 2),
    }


# -- 2. fuzz ------------------------------------------------------------------------------------


def fuzz(args: argparse.Namespace, task: str) -> dict[str, float]:
    rng = random.Random(args.seed + 1)
    nprng = np.random.default_rng(args.seed + 1)
    server = Server(
        ["--server.session.default_task", task, "--server.max_message_bytes", str(FUZZ_MAX_BYTES)]
    )
    client = PolicyClient(port=server.port)
    meta = client.metadata
    length, dim, k = meta["chunk_length"], meta["action_dim"], meta["frames_per_chunk"]
    fshape = tuple(meta["observation"]["image"]["shape"])
    sdim = meta["observation"]["state"]["shape"][0]
    frame = nprng.integers(0, 256, fshape, dtype=np.uint8)
    state = nprng.uniform(-1, 1, sdim).astype(np.float32)
    frames = np.stack([frame] * k)
    valid = [
        packb({"type": "reset", "task": task, "seed": 3}),
        packb({"type": "infer", "observation": {"image": frame, "state": state}}),
        packb(
            {"type": "feedback", "observation": {"image": frames, "state": np.stack([state] * k)}}
        ),
        packb({"reset": True, "prompt": task}),
        packb({"obs": {"image": frame}, "prompt": task}),
        packb(
            {
                "obs": [{"image": frame}] * (k * 4),
                "compute_kv_cache": True,
                "state": np.zeros((dim, k, length // k), np.float32),
            }
        ),
        packb({"observation/image": frame, "observation/state": state}),
        packb({"type": "status"}),
    ]
    codes: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    crashes, no_code, changed, sent, accepted = 0, 0, 0, 0, 0
    changed_cases: list[str] = []
    crash_cases: list[str] = []
    deadline = time.monotonic() + args.part_seconds
    t0 = time.perf_counter()

    def status() -> dict[str, Any]:
        reply = client.request({"type": "status"})
        return {key: reply.get(key) for key in (*STATUS_KEYS, "pending")}

    def step() -> None:
        """A valid episode step between the fuzz: infer, or feed back the pending chunk."""
        s = client.request({"type": "status"})
        if s.get("pending"):
            client.feedback(frames)
        elif s.get("task") is None:
            client.reset(task, seed=rng.randrange(1000))
        else:
            try:
                client.infer(frame, state)
            except ServerError:
                client.reset(task, seed=rng.randrange(1000))

    client.reset(task, seed=0)
    before = status()
    while sent < args.fuzz_messages and time.monotonic() < deadline:
        op = rng.random()
        if op < 0.4:
            kind = rng.choice(DEFECT_KINDS)
            data: bytes | str = defect_payload(rng, kind, fshape, (length, dim), sdim, k)  # type: ignore[arg-type]
        elif op < 0.55:
            kind = "mutated defect"
            data = mutate(
                defect_payload(rng, rng.choice(DEFECT_KINDS), fshape, (length, dim), sdim, k), rng
            )  # type: ignore[arg-type]
        elif op < 0.9:
            kind = "mutated valid"
            data = mutate(rng.choice(valid), rng, max_edits=6)
        elif op < 0.95:
            kind = "random bytes"
            data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 64)))
        elif op < 0.97:
            kind = "text frame"
            data = "a text frame"
        else:
            kind = "oversized"
            data = packb(
                {"type": "infer", "blob": b"\0" * rng.randint(FUZZ_MAX_BYTES, 2 * FUZZ_MAX_BYTES)}
            )
        sent += 1
        kinds[kind] += 1
        try:
            reply = as_reply(client.send_raw(data))
        except ConnectionClosed as exc:
            if len(data) > FUZZ_MAX_BYTES and exc.rcvd is not None and exc.rcvd.code == 1009:
                codes["closed 1009"] += 1
            else:
                crashes += 1
                crash_cases.append(f"{kind}: connection closed {exc}")
            if not server.alive():
                crash_cases.append("server died")
                break
            client = PolicyClient(port=server.port)
            client.reset(task, seed=0)
            before = status()
            continue
        if not isinstance(reply, dict):
            crashes += 1
            crash_cases.append(f"{kind}: non-map reply {type(reply).__name__}")
            continue
        after = status()
        err = reply.get("error")
        if err is not None:
            code = err.get("code") if isinstance(err, dict) else None
            codes[str(code)] += 1
            if code == "internal_error":
                crashes += 1
                crash_cases.append(f"{kind}: {err.get('message')!s:.200}")
            elif code not in ERROR_CODES:
                no_code += 1
            if after != before:
                changed += 1
                if len(changed_cases) < 10:
                    diff = {
                        key: (before[key], after[key])
                        for key in before
                        if before[key] != after[key]
                    }
                    changed_cases.append(
                        f"{kind} ({code}): {diff} msg {bytes(data[:80]) if isinstance(data, bytes) else data!r}"
                    )
        else:
            accepted += 1
        before = after
        if rng.random() < 0.1:
            step()
            before = status()
    seconds = time.perf_counter() - t0
    alive, healthy = server.alive(), server.healthy()
    tracebacks = server.tracebacks()
    crashes += int(not (alive and healthy)) + tracebacks
    with contextlib.suppress(Exception):
        client.close()
    server.stop()
    print(f"fuzz: {sent} messages in {seconds:.0f} s ({sent / seconds:.0f}/s), {accepted} accepted")
    print(f"  by kind: {dict(sorted(kinds.items()))}")
    print(f"  refusals by code: {dict(sorted(codes.items()))}")
    print(f"  server alive {alive}, /healthz {healthy}, tracebacks in its log {tracebacks}")
    for case in crash_cases[:10]:
        print(f"  CRASH {case}")
    for case in changed_cases:
        print(f"  STATE CHANGED BY A REFUSAL {case}")
    return {
        "fuzz_messages": sent,
        "fuzz_crashes": crashes,
        "fuzz_refusals_without_code": no_code,
        "fuzz_refusals_that_changed_state": changed,
    }


# -- 3. signals ---------------------------------------------------------------------------------


@dataclass
class Stream:
    task: str
    baseline: int = -1
    acked: int = 0
    error: str = ""
    started: threading.Event = field(default_factory=threading.Event)


def stream(port: int, s: Stream, seed: int) -> None:
    """Feedbacks until the server goes away: infer, feedback, infer, ... (episodes of 12)."""
    nprng = np.random.default_rng(seed)
    try:
        client = PolicyClient(port=port)
        meta = client.metadata
        fshape, k = tuple(meta["observation"]["image"]["shape"]), meta["frames_per_chunk"]
        sdim = meta["observation"]["state"]["shape"][0]
        while True:
            client.reset(s.task, seed=int(nprng.integers(1000)))
            if s.baseline < 0:
                s.baseline = client.status(s.task)["buffer"]
                s.started.set()
            client.infer(nprng.integers(0, 256, fshape, dtype=np.uint8), np.zeros(sdim, np.float32))
            for _ in range(EPISODE_STEPS):
                client.feedback(
                    nprng.integers(0, 256, (k, *fshape), dtype=np.uint8),
                    np.zeros((k, sdim), np.float32),
                )
                s.acked += 1
                client.infer()
    except (ConnectionClosed, OSError):
        pass  # the signal
    except Exception as exc:
        s.error = f"{type(exc).__name__}: {exc}"
    finally:
        s.started.set()


def signals(args: argparse.Namespace, tasks: tuple[str, str]) -> dict[str, float]:
    from wcd.online.persist import load_state, task_filename

    rng = random.Random(args.seed + 2)
    order = [signal.SIGTERM] * args.kills + [signal.SIGKILL] * args.kills
    rng.shuffle(order)
    every = args.save_every
    lost_term, lost_kill, within_window, corrupt, hangs, bad_exit = 0, 0, 0, 0, 0, 0
    cases: list[str] = []
    leftovers: set[str] = set()
    t0 = time.perf_counter()
    deadline = time.monotonic() + args.part_seconds
    done = 0
    with tempfile.TemporaryDirectory(prefix="wcd-robustness-") as tmp:
        state_dir = Path(tmp) / "state"
        for i, sig in enumerate(order):
            if time.monotonic() > deadline:
                break
            server = Server(
                ["--server.state_dir", str(state_dir), "--server.save_every", str(every)]
            )
            streams = [Stream(t) for t in tasks]
            threads = [
                threading.Thread(
                    target=stream, args=(server.port, s, args.seed * 100 + i * 2 + j), daemon=True
                )
                for j, s in enumerate(streams)
            ]
            for t in threads:
                t.start()
            for s in streams:
                s.started.wait(timeout=120)
            time.sleep(rng.uniform(0.2, args.max_kill_delay))
            code = server.stop(sig, timeout=90)
            for t in threads:
                t.join(timeout=60)
            done += 1
            name = signal.Signals(sig).name
            if code is None:
                hangs += 1
                cases.append(f"kill {i} {name}: did not exit in 90 s")
            elif sig == signal.SIGTERM and code != 0:
                bad_exit += 1
                cases.append(f"kill {i} {name}: exit status {code}")
            for s in streams:
                if s.error:
                    cases.append(f"kill {i} {name} {s.task}: stream error {s.error}")
                path = state_dir / task_filename(s.task)
                try:
                    rows = len(load_state(path).buffer) if path.exists() else 0
                except Exception as exc:
                    rows = 0
                    cases.append(f"kill {i} {name} {s.task}: unreadable {path.name}: {exc}")
                acked = s.baseline + s.acked
                if sig == signal.SIGTERM:
                    lost = max(0, acked - rows)
                    lost_term += lost
                else:
                    saved = s.baseline + every * (s.acked // every) if every else s.baseline
                    lost = max(0, saved - rows)
                    lost_kill += lost
                    within_window += max(0, acked - rows) - lost
                if lost:
                    cases.append(
                        f"kill {i} {name} {s.task}: {rows} rows on disk, {s.baseline} before + "
                        f"{s.acked} acknowledged"
                    )
            for path in sorted(state_dir.iterdir()) if state_dir.exists() else []:
                if path.suffix == ".safetensors":
                    try:
                        load_state(path)
                    except Exception as exc:
                        corrupt += 1
                        cases.append(f"kill {i} {name}: corrupt {path.name}: {exc}")
                elif ".corrupt-" in path.name:
                    corrupt += 1
                    cases.append(f"kill {i} {name}: the server moved aside {path.name}")
                    path.unlink()
                else:
                    leftovers.add(path.name)
            print(
                f"  kill {i:2d} {name:7s} exit {code}: "
                + ", ".join(f"{s.task} {s.baseline}+{s.acked}" for s in streams)
            )
    seconds = time.perf_counter() - t0
    print(
        f"signals: {done} stops in {seconds:.0f} s, save_every {every}; "
        f"{within_window} acknowledged rows lost within the SIGKILL save window (allowed)"
    )
    print(
        f"  SIGTERM hangs {hangs}, SIGTERM exits other than 0 {bad_exit}; other files left: "
        f"{sorted(leftovers)[:5]}"
    )
    for case in cases[:20]:
        print(f"  CASE {case}")
    return {
        "signals_stops": done,
        "signals_sigterm_lost_rows": lost_term + 1000 * (hangs + bad_exit),
        "signals_sigkill_lost_rows_beyond_window": lost_kill,
        "signals_corrupt_files": corrupt,
    }


# -- main ---------------------------------------------------------------------------------------


ZERO_TARGETS = (
    "soak_crossed_or_lost_rows",
    "soak_nonfinite_actions",
    "soak_internal_errors",
    "soak_dropped_connections",
    "soak_server_deaths",
    "fuzz_crashes",
    "fuzz_refusals_without_code",
    "fuzz_refusals_that_changed_state",
    "signals_sigterm_lost_rows",
    "signals_sigkill_lost_rows_beyond_window",
    "signals_corrupt_files",
)
LATENCY_TARGETS = ("soak_healthz_p99_ms", "soak_metadata_p99_ms")


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--soak-requests", type=int, default=1000, help="requests per session")
    parser.add_argument("--fuzz-messages", type=int, default=10_000)
    parser.add_argument("--kills", type=int, default=20, help="SIGTERMs, and as many SIGKILLs")
    parser.add_argument("--save-every", type=int, default=3, help="--server.save_every K")
    parser.add_argument("--max-kill-delay", type=float, default=3.0, help="seconds, at most")
    parser.add_argument("--part-seconds", type=float, default=1200.0, help="time bound per part")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--strict", action="store_true", help="exit 1 when a target is missed")
    args = parser.parse_args()

    from wcd.wam.tiny import load_model

    tasks = tuple(load_model().net.cfg.tasks)
    assert len(tasks) >= SOAK_SESSIONS + 2, tasks
    t0 = time.perf_counter()
    results: dict[str, float] = {}
    results.update(soak(args, tasks[:SOAK_SESSIONS]))
    results.update(fuzz(args, tasks[SOAK_SESSIONS]))
    results.update(signals(args, (tasks[SOAK_SESSIONS], tasks[SOAK_SESSIONS + 1])))
    for name, value in results.items():
        print(f"target {name} {value}")
    print(f"zero_targets {' '.join(ZERO_TARGETS)}")
    missed = [n for n in ZERO_TARGETS if results[n] != 0]
    missed += [n for n in LATENCY_TARGETS if not results[n] < LATENCY_TARGET_MS]
    print(
        f"summary: {len(ZERO_TARGETS) + len(LATENCY_TARGETS) - len(missed)} of "
        f"{len(ZERO_TARGETS) + len(LATENCY_TARGETS)} targets met in {time.perf_counter() - t0:.0f} s"
        f" (zero targets: {', '.join(ZERO_TARGETS)}; below {LATENCY_TARGET_MS:.0f} ms: "
        f"{', '.join(LATENCY_TARGETS)})" + (f"; MISSED: {', '.join(missed)}" if missed else "")
    )
    return 1 if args.strict and missed else 0


if __name__ == "__main__":
    sys.exit(main())
