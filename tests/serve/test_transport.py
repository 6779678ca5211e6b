"""The server's transport on loopback: nothing blocks the event loop, every wait is bounded, the
connection cap, the handshake's edge cases, a graceful stop and where the API key comes from.

Slow work is simulated with sleeps patched into the decoder, the encoder or the session, so that
each test shows where that work runs (on the event loop or beside it) in a few seconds. Raw
sockets stand in for clients that misbehave on purpose (trickle a frame, never answer a ping).
"""

from __future__ import annotations

import argparse
import base64
import logging
import os
import socket
import struct
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus

import wcd.serve.server as server_module
from tests.serve.conftest import TASK, planner_config
from wcd.serve import BackgroundServer, PolicyClient, ServerConfig, packb
from wcd.serve.session import Session

FRAME = np.zeros((64, 64, 3), np.uint8)
STATE = np.zeros(4, np.float32)
SLOW = 3.0
"""Seconds a patched step sleeps; the other clients must be answered well within it."""
FAST = 1.5
"""Longest an answer beside the slow step may take (a loaded 2-core machine included)."""


# -- helpers ------------------------------------------------------------------------------------
def healthz(port: int, timeout: float = FAST) -> float:
    """Seconds `GET /healthz` took (raises if it took longer than `timeout`)."""
    t0 = time.monotonic()
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=timeout) as r:
        assert r.status == 200
    return time.monotonic() - t0


def in_thread(fn: Callable[[], Any]) -> tuple[threading.Thread, dict[str, Any]]:
    """Run `fn` in a daemon thread; the dict gets its "result" or "error"."""
    out: dict[str, Any] = {}

    def target() -> None:
        try:
            out["result"] = fn()
        except BaseException as exc:  # surfaced by the test
            out["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, out


def raw_connect(
    port: int, headers: list[tuple[str, str]] | None = None
) -> tuple[socket.socket, bytes]:
    """A websocket handshake by hand: the socket and the response head (status line, headers)."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    key = base64.b64encode(os.urandom(16)).decode()
    lines = [
        "GET / HTTP/1.1",
        f"Host: 127.0.0.1:{port}",
        "Upgrade: websocket",
        "Connection: Upgrade",
        f"Sec-WebSocket-Key: {key}",
        "Sec-WebSocket-Version: 13",
        *(f"{name}: {value}" for name, value in headers or []),
    ]
    sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = sock.recv(1)
        if not chunk:
            break
        head += chunk
    return sock, head


def client_frame_header(length: int, opcode: int = 0x2) -> bytes:
    """The header of a masked client frame (FIN set) announcing `length` payload bytes."""
    if length < 126:
        size = bytes([0x80 | length])
    elif length < 2**16:
        size = bytes([0x80 | 126]) + struct.pack("!H", length)
    else:
        size = bytes([0x80 | 127]) + struct.pack("!Q", length)
    return bytes([0x80 | opcode]) + size + b"\0\0\0\0"  # an all-zero mask: payload as is


def read_frames(sock: socket.socket, seconds: float) -> tuple[list[tuple[int, bytes]], bool]:
    """The server's frames (opcode, payload) read for up to `seconds`, and whether the server
    closed the TCP connection by then."""
    deadline = time.monotonic() + seconds
    data, eof = b"", False
    while time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            break
        except ConnectionResetError:
            eof = True
            break
        if not chunk:
            eof = True
            break
        data += chunk
    frames, i = [], 0
    while i + 2 <= len(data):
        opcode, length = data[i] & 0x0F, data[i + 1] & 0x7F
        i += 2
        if length == 126:
            (length,) = struct.unpack("!H", data[i : i + 2])
            i += 2
        elif length == 127:
            (length,) = struct.unpack("!Q", data[i : i + 8])
            i += 8
        frames.append((opcode, data[i : i + length]))
        i += length
    return frames, eof


def close_code(frames: list[tuple[int, bytes]]) -> int | None:
    for opcode, payload in frames:
        if opcode == 0x8 and len(payload) >= 2:
            return int(struct.unpack("!H", payload[:2])[0])
    return None


@contextmanager
def slow_session(monkeypatch: pytest.MonkeyPatch, kinds: set[str]) -> Iterator[threading.Event]:
    """Planner requests of these ``type``s sleep SLOW seconds first; the event is set when one
    starts."""
    started = threading.Event()
    real = Session.handle

    def handle(self: Session, msg: Any) -> dict[str, Any]:
        if isinstance(msg, dict) and msg.get("type") in kinds:
            started.set()
            time.sleep(SLOW)
        return real(self, msg)

    monkeypatch.setattr(Session, "handle", handle)
    yield started


# -- defect: work on the event loop ---------------------------------------------------------------
@pytest.mark.integration
def test_a_slow_decode_blocks_neither_healthz_nor_other_clients(wam, monkeypatch) -> None:
    started = threading.Event()
    real = server_module.unpackb

    def slow_unpackb(data: Any, *args: Any, **kwargs: Any) -> Any:
        if len(data) > 100_000:
            started.set()
            time.sleep(SLOW)
        return real(data, *args, **kwargs)

    monkeypatch.setattr(server_module, "unpackb", slow_unpackb)
    with BackgroundServer(wam, ServerConfig(port=0), planner_config(2)) as srv:
        big = PolicyClient(port=srv.port)
        thread, out = in_thread(
            lambda: big.send_raw(packb({"type": "metadata", "pad": b"\0" * 200_000}))
        )
        assert started.wait(10)
        t0 = time.monotonic()
        healthz(srv.port)
        with PolicyClient(port=srv.port, connect_timeout=FAST) as other:
            assert other.request({"type": "metadata"})["server"] == "wcd"
        assert time.monotonic() - t0 < FAST
        assert thread.is_alive()  # all of that happened while the big message was decoded
        thread.join(30)
        assert out["result"]["type"] == "metadata"
        big.close()


@pytest.mark.integration
def test_encoding_a_big_reply_blocks_no_other_client(wam, monkeypatch) -> None:
    started = threading.Event()
    real = server_module.packb

    def slow_packb(obj: Any) -> bytes:
        if isinstance(obj, dict) and "latents" in obj:
            started.set()
            time.sleep(SLOW)
        return real(obj)

    monkeypatch.setattr(server_module, "packb", slow_packb)
    with BackgroundServer(wam, ServerConfig(port=0), planner_config(2)) as srv:
        busy = PolicyClient(port=srv.port)
        busy.reset(TASK, seed=0)
        thread, out = in_thread(lambda: busy.infer(FRAME, STATE, return_latents=True))
        assert started.wait(30)
        t0 = time.monotonic()
        healthz(srv.port)
        with PolicyClient(port=srv.port, connect_timeout=FAST) as other:
            other.request({"type": "metadata"})
        assert time.monotonic() - t0 < FAST and thread.is_alive()
        thread.join(30)
        assert out["result"]["latents"].shape[0] == 2
        busy.close()


@pytest.mark.integration
def test_connect_metadata_and_status_do_not_wait_for_inference(wam, monkeypatch) -> None:
    with (
        slow_session(monkeypatch, {"infer"}) as started,
        BackgroundServer(wam, ServerConfig(port=0), planner_config(2)) as srv,
    ):
        busy = PolicyClient(port=srv.port)
        busy.reset(TASK, seed=0)
        thread, out = in_thread(lambda: busy.infer(FRAME, STATE))
        assert started.wait(30)
        t0 = time.monotonic()
        with PolicyClient(port=srv.port, connect_timeout=FAST) as other:  # a new session
            assert other.request({"type": "metadata"})["n_candidates"] == 2
            assert other.status(TASK)["episodes"] == 1
        assert time.monotonic() - t0 < FAST and thread.is_alive()
        thread.join(30)
        assert out["result"]["actions"].shape == (8, 4)
        busy.close()


@pytest.mark.integration
def test_status_of_a_task_waits_for_a_change_to_it_and_only_to_it(wam, monkeypatch) -> None:
    """A feedback being learned holds its task: a status of that task comes after it (never a
    half-trained predictor), a status of another task comes at once."""
    with BackgroundServer(wam, ServerConfig(port=0), planner_config(2)) as srv:
        learner, other = PolicyClient(port=srv.port), PolicyClient(port=srv.port)
        other.reset("reach", seed=0)
        learner.reset(TASK, seed=0)
        learner.infer(FRAME, STATE)
        with slow_session(monkeypatch, {"feedback"}) as started:
            thread, out = in_thread(lambda: learner.feedback(np.stack([FRAME, FRAME])))
            assert started.wait(30)
            t0 = time.monotonic()
            assert other.status("reach")["buffer"] == 0
            assert time.monotonic() - t0 < FAST and thread.is_alive()
            assert other.status(TASK)["buffer"] == 1  # after the feedback's row was added
            assert time.monotonic() - t0 > SLOW - 0.5
            thread.join(30)
        assert out["result"]["step"] == 0
        learner.close()
        other.close()


# -- defect: unbounded connections ------------------------------------------------------------
def test_the_connection_cap_refuses_with_503_and_frees_slots(wam) -> None:
    cfg = ServerConfig(port=0, max_connections=2)
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:
        a, b = PolicyClient(port=srv.port), PolicyClient(port=srv.port)
        with pytest.raises(InvalidStatus) as refused:
            PolicyClient(port=srv.port, connect_timeout=2)
        assert refused.value.response.status_code == 503
        assert b"too many connections" in refused.value.response.body
        healthz(srv.port)  # health checks are no websocket connections: still answered
        a.close()
        deadline = time.monotonic() + 10
        while True:  # the slot is free once the server has seen the TCP connection go
            try:
                with PolicyClient(port=srv.port, connect_timeout=2) as c:
                    assert c.request({"type": "metadata"})["server"] == "wcd"
                break
            except InvalidStatus:
                assert time.monotonic() < deadline
                time.sleep(0.1)
        b.close()
        assert srv.server.refused >= 1


@pytest.mark.integration
def test_a_trickled_request_is_dropped_after_read_timeout(wam) -> None:
    cfg = ServerConfig(port=0, read_timeout=1.0)
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:
        sock, head = raw_connect(srv.port)
        assert head.startswith(b"HTTP/1.1 101")
        frames, _ = read_frames(sock, 1.0)
        assert frames and frames[0][0] == 0x2  # the metadata
        t0 = time.monotonic()
        sock.sendall(client_frame_header(100_000))
        eof = False
        while not eof and time.monotonic() - t0 < 6:  # 100 bytes every 0.1 s: 1000 s to finish
            try:
                sock.sendall(b"\0" * 100)
            except OSError:
                break
            frames, eof = read_frames(sock, 0.1)
            if close_code(frames) is not None:
                break
        elapsed = time.monotonic() - t0
        if close_code(frames) is None:
            frames, eof = read_frames(sock, 2.0)
        assert close_code(frames) == 1008, frames
        assert elapsed < 4.0
        sock.close()
        with PolicyClient(port=srv.port) as c:  # the server itself is unaffected
            c.request({"type": "metadata"})


@pytest.mark.integration
def test_keepalive_neither_starts_the_read_clock_nor_drops_a_live_client(wam, monkeypatch) -> None:
    """Pings every 0.2 s, answered by the client's library while it waits for a long decision
    and while it sleeps between requests; a read timeout of 0.5 s is never hit by them."""
    cfg = ServerConfig(port=0, ping_interval=0.2, ping_timeout=0.5, read_timeout=0.5)
    with (
        slow_session(monkeypatch, {"infer"}),
        BackgroundServer(wam, cfg, planner_config(2)) as srv,
        PolicyClient(port=srv.port) as client,
    ):
        client.reset(TASK, seed=0)
        time.sleep(1.5)
        assert client.infer(FRAME, STATE)["actions"].shape == (8, 4)  # SLOW s of pings
        assert client.request({"type": "metadata"})["server"] == "wcd"


@pytest.mark.integration
def test_an_idle_connection_is_closed_after_idle_timeout(wam) -> None:
    cfg = ServerConfig(port=0, idle_timeout=1.0)
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:
        with PolicyClient(port=srv.port) as client:
            client.request({"type": "metadata"})
            time.sleep(2.5)
            with pytest.raises(ConnectionClosed) as closed:
                client.request({"type": "metadata"})
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1000
        deadline = time.monotonic() + 5
        while srv.server.open_connections and time.monotonic() < deadline:
            time.sleep(0.05)
        assert srv.server.open_connections == 0  # its slot under the cap is free again


def test_a_peer_that_never_answers_pings_is_dropped(wam) -> None:
    cfg = ServerConfig(port=0, ping_interval=0.3, ping_timeout=0.3)
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:
        sock, head = raw_connect(srv.port)  # reads nothing it is sent, answers nothing
        assert head.startswith(b"HTTP/1.1 101")
        frames, eof = read_frames(sock, 4.0)
        assert 0x9 in [opcode for opcode, _ in frames]  # pinged
        assert close_code(frames) == 1011 and eof  # then closed: keepalive ping timeout
        sock.close()


def test_a_frame_above_max_message_bytes_is_refused_from_its_header(wam) -> None:
    limit = 64 * 1024
    cfg = ServerConfig(port=0, max_message_bytes=limit)
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:
        sock, _ = raw_connect(srv.port)
        read_frames(sock, 0.5)  # the metadata
        sock.sendall(client_frame_header(limit + 1))  # the header alone, no payload
        frames, eof = read_frames(sock, 3.0)
        assert close_code(frames) == 1009 and eof
        sock.close()
        with PolicyClient(port=srv.port) as client:  # exactly the limit is still read
            msg = {"type": "metadata", "pad": b""}
            for _ in range(3):  # the bin header grows with the pad's length
                msg["pad"] = b"\0" * (len(msg["pad"]) + limit - len(packb(msg)))
            assert len(packb(msg)) == limit
            assert client.request(msg)["server"] == "wcd"


# -- handshake edge cases -----------------------------------------------------------------------
@pytest.mark.parametrize(
    "headers",
    [
        [("Authorization", "Api-Key k"), ("Authorization", "Api-Key k")],
        [("Api-Key", "k"), ("Api-Key", "other")],
    ],
)
def test_repeated_key_headers_get_400_not_a_server_error(wam, caplog, headers) -> None:
    with (
        caplog.at_level(logging.INFO),
        BackgroundServer(wam, ServerConfig(port=0, api_key="k"), planner_config(2)) as srv,
    ):
        sock, head = raw_connect(srv.port, headers)
        sock.close()
        assert head.startswith(b"HTTP/1.1 400"), head
        sock, head = raw_connect(srv.port, [("Api-Key", "k")])
        sock.close()
        assert head.startswith(b"HTTP/1.1 101")
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR or r.exc_info]


@pytest.mark.parametrize("how", ["close", "reset"])
def test_a_client_leaving_right_after_the_handshake_logs_one_line(
    wam, caplog, monkeypatch, how: str
) -> None:
    from websockets.sync.client import connect

    real_init = Session.__init__

    def slow_init(self: Session, *args: Any, **kwargs: Any) -> None:
        time.sleep(0.3)  # the client is gone before the metadata can be sent
        real_init(self, *args, **kwargs)

    monkeypatch.setattr(Session, "__init__", slow_init)
    with (
        caplog.at_level(logging.INFO),
        BackgroundServer(wam, ServerConfig(port=0), planner_config(2)) as srv,
    ):
        if how == "close":  # a closing handshake right after the opening one
            with connect(f"ws://127.0.0.1:{srv.port}", compression=None):
                pass
        else:  # a TCP reset
            sock, head = raw_connect(srv.port)
            assert head.startswith(b"HTTP/1.1 101")
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            sock.close()
        deadline = time.monotonic() + 5
        while "closed before the metadata" not in caplog.text and time.monotonic() < deadline:
            time.sleep(0.05)
        healthz(srv.port)
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR or r.exc_info]
    assert caplog.text.count("closed before the metadata") == 1


# -- graceful stop ------------------------------------------------------------------------------
@pytest.mark.integration
def test_stop_lets_the_request_under_way_finish_and_then_closes(wam, monkeypatch) -> None:
    with slow_session(monkeypatch, {"infer"}) as started:
        srv = BackgroundServer(wam, ServerConfig(port=0), planner_config(2)).start()
        idle = PolicyClient(port=srv.port)
        busy = PolicyClient(port=srv.port)
        busy.reset(TASK, seed=0)
        thread, out = in_thread(lambda: busy.infer(FRAME, STATE))
        assert started.wait(30)
        t0 = time.monotonic()
        srv.stop()  # graceful: waits for the infer, then closes with 1001
        thread.join(30)
        assert "error" not in out, out
        assert out["result"]["actions"].shape == (8, 4)
        assert time.monotonic() - t0 < SLOW + 10
        for client in (idle, busy):
            with pytest.raises(ConnectionClosed) as closed:
                client.request({"type": "metadata"})
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1001
            client.close()


# -- configuration and the API key ------------------------------------------------------------
def test_transport_options_come_from_the_command_line() -> None:
    from wcd.commands.serve import add_arguments, server_config

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(
        [
            "--server.max_connections",
            "3",
            "--server.idle_timeout",
            "0",
            "--server.read_timeout",
            "5",
            "--server.ping_interval",
            "7.5",
        ]
    )
    cfg = server_config(args, {})
    assert cfg.max_connections == 3 and cfg.idle_timeout == 0  # 0: no limit
    assert cfg.read_timeout == 5.0 and cfg.ping_interval == 7.5
    for bad in ({"max_connections": 0}, {"read_timeout": -1.0}, {"ping_timeout": float("nan")}):
        with pytest.raises(ValueError):
            ServerConfig(**bad)  # type: ignore[arg-type]


def test_the_api_key_comes_from_a_file_or_the_environment(wam, tmp_path, caplog) -> None:
    from wcd.cli import UserError
    from wcd.commands.serve import API_KEY_ENV, add_arguments, server_config

    key_file = tmp_path / "key"
    key_file.write_text("from-file\n")
    key_file.chmod(0o600)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    env = {API_KEY_ENV: "from-env"}
    assert server_config(parser.parse_args([]), env).api_key == "from-env"
    cfg = server_config(parser.parse_args(["--server.api_key_file", str(key_file)]), env)
    assert cfg.api_key is None and cfg.api_key_file == str(key_file)  # the file wins
    with caplog.at_level(logging.WARNING):
        on_line = server_config(parser.parse_args(["--server.api_key", "visible"]), env)
    assert on_line.api_key == "visible" and "process list" in caplog.text
    with pytest.raises(UserError):
        server_config(
            parser.parse_args(["--server.api_key", "a", "--server.api_key_file", str(key_file)]),
            env,
        )
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:
        with pytest.raises(InvalidStatus):
            PolicyClient(port=srv.port, api_key="from-env", connect_timeout=2)
        with PolicyClient(port=srv.port, api_key="from-file") as client:
            assert client.metadata["server"] == "wcd"
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ValueError, match="empty"):
        server_module.PolicyServer(wam, ServerConfig(api_key_file=str(tmp_path / "empty")))


@pytest.mark.integration
def test_a_request_running_past_the_shutdown_timeout_loses_its_connection(
    wam, monkeypatch, caplog
) -> None:
    """Stopping waits `shutdown_timeout` for a running request, then drops its connection; the
    save still waits for the planner (the request finishes on the worker)."""
    with slow_session(monkeypatch, {"infer"}) as started:
        srv = BackgroundServer(wam, ServerConfig(port=0, shutdown_timeout=0.5), planner_config(2))
        srv.start()
        busy = PolicyClient(port=srv.port)
        busy.reset(TASK, seed=0)
        thread, out = in_thread(lambda: busy.infer(FRAME, STATE))
        assert started.wait(30)
        t0 = time.monotonic()
        with caplog.at_level(logging.WARNING, logger="wcd.serve.server"):
            srv.stop()
        stopped = time.monotonic() - t0
        thread.join(30)
    assert "still running after 0.5 s" in caplog.text
    # the worker finished the slow request before the save; the client never got its reply
    assert SLOW - 0.5 <= stopped < SLOW + 10
    assert isinstance(out.get("error"), ConnectionClosed | OSError)
