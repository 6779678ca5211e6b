"""Budgets a hostile peer cannot exhaust, each against a real server on 127.0.0.1 and real
clients: per-peer connection slots, a rate-limited log of refusals, task-state files on disk."""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from tests.serve.conftest import planner_config
from wcd.serve import BackgroundServer, PolicyClient, ServerConfig
from wcd.serve.client import ServerError
from wcd.serve.wire import unpackb


def open_ws(port: int, source: str = "127.0.0.1") -> ClientConnection:
    """A websocket to the server at 127.0.0.1 from the loopback address `source`, metadata read."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind((source, 0))
    sock.settimeout(5)
    sock.connect(("127.0.0.1", port))
    ws = connect(f"ws://127.0.0.1:{port}", sock=sock, compression=None, open_timeout=5).__enter__()
    unpackb(ws.recv(timeout=5))
    return ws


@pytest.fixture
def records() -> Iterator[list[logging.LogRecord]]:
    """Every log record of the server's and websockets' loggers while the test runs."""
    got: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            got.append(record)

    handler = Keep(level=logging.DEBUG)
    loggers = [logging.getLogger(n) for n in ("wcd.serve", "websockets")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(logging.INFO)
    yield got
    for lg, level in zip(loggers, levels, strict=True):
        lg.removeHandler(handler)
        lg.setLevel(level)


# -- per-peer slots ----------------------------------------------------------------------------


def test_one_peer_cannot_hold_every_slot(wam) -> None:
    """Idle clients that answer pings take at most the per-peer slots (8 by default); the
    connection cap (32) is left to other peers, and a freed slot can be taken again."""
    cfg = ServerConfig(port=0)
    assert cfg.max_connections_per_peer == 8 < cfg.max_connections
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:
        held = [open_ws(srv.port) for _ in range(cfg.max_connections_per_peer)]
        with pytest.raises(InvalidStatus) as refused:
            open_ws(srv.port)
        assert refused.value.response.status_code == 503
        assert b"max_connections_per_peer" in refused.value.response.body
        assert srv.server.open_connections == cfg.max_connections_per_peer
        try:  # another peer (a second loopback address) still gets in
            other = open_ws(srv.port, source="127.0.0.2")
        except OSError:
            other = None  # no 127.0.0.2 here: the rest still holds
        if other is not None:
            other.close()
        held.pop().close()
        deadline = time.monotonic() + 10
        while True:  # the slot is free once the server has seen the TCP connection go
            try:
                held.append(open_ws(srv.port))
                break
            except InvalidStatus:
                assert time.monotonic() < deadline
                time.sleep(0.1)
        for ws in held:
            ws.close()


# -- the refusal log ---------------------------------------------------------------------------


def test_a_flood_of_refused_connections_writes_a_bounded_log(wam, records) -> None:
    """200 handshakes refused at the cap log `refusal_log_burst` lines and one summary that
    counts the rest; websockets' own lines per connection are not written."""
    cfg = ServerConfig(port=0, max_connections=1, refusal_log_burst=3)
    flood = 200
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:
        hold = open_ws(srv.port)
        before = len(records)
        for _ in range(flood):
            with pytest.raises(InvalidStatus):
                open_ws(srv.port)
        assert srv.server.refused == flood
        hold.close()
    lines = [r.getMessage() for r in records[before:]]
    refusals = [m for m in lines if "refused" in m]
    assert len(refusals) == 3 + 1, lines[:10]  # the burst, then the summary at stop
    assert f"{flood - 3} more refused connection(s)" in refusals[-1]
    assert "max_connections" in refusals[-1]
    assert not [m for m in lines if m.startswith("connection ")], lines[:10]
    assert len(lines) <= 3 + 1 + 2, lines  # + the server's own closing lines


# -- task-state files on disk ------------------------------------------------------------------


def test_new_tasks_beyond_the_file_budget_are_refused_and_the_others_keep_working(
    wam, tmp_path: Path
) -> None:
    tasks = list(wam.net.cfg.tasks)[:8]
    cfg = ServerConfig(port=0, state_dir=str(tmp_path), max_task_files=3)
    refused = []
    with BackgroundServer(wam, cfg, planner_config(2)) as srv, PolicyClient(port=srv.port) as c:
        for task in tasks:  # resets alone, no feedback: each new task would leave a file
            try:
                c.reset(task)
            except ServerError as err:
                assert err.code == "bad_request"
                assert "max_task_files" in str(err)
                refused.append(task)
        assert refused == tasks[3:]
        c.reset(tasks[0])  # a task with its state is never refused
    assert len(list(tmp_path.glob("*.safetensors"))) == 3


def test_a_byte_budget_refuses_new_tasks_once_the_files_hold_it(wam, tmp_path: Path) -> None:
    cfg = ServerConfig(port=0, state_dir=str(tmp_path), max_task_bytes=1)
    tasks = list(wam.net.cfg.tasks)[:2]
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:
        with PolicyClient(port=srv.port) as c:
            c.reset(tasks[0])  # the folder is empty: admitted, saved when the session ends
        with PolicyClient(port=srv.port) as c:
            with pytest.raises(ServerError, match="max_task_bytes"):
                c.reset(tasks[1])
            c.reset(tasks[0])
    assert len(list(tmp_path.glob("*.safetensors"))) == 1
