"""An interrupted `wcd collect` (a worker killed mid-run) resumes to exactly the requested set."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from wcd.data import DemoDataset
from wcd.data.collection import episode_seed

pytestmark = pytest.mark.integration  # real simulators, sweeps, trainings


def _children(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of the processes whose parent is `pid`."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid:
            out.append((int(entry), cmd))
    return out


def test_killed_worker_then_rerun_gives_exactly_the_requested_episodes(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    tasks, per_task = ["reach", "window-close"], 4
    cmd = [
        sys.executable,
        "-m",
        "wcd.cli",
        "collect",
        "--root",
        str(root),
        "--collect.tasks",
        ",".join(tasks),
        "--collect.episodes",
        str(per_task),
        "--collect.seed",
        "5",
        "--workers",
        "2",
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        staged: list[Path] = []
        while time.monotonic() < deadline and len(staged) < 2:
            time.sleep(0.1)
            staged = list((root / "staging").glob("*/*.parquet"))
        assert len(staged) >= 2, "collection did not start"
        workers = [pid for pid, c in _children(proc.pid) if "spawn_main" in c]
        assert workers, _children(proc.pid)
        os.kill(workers[0], signal.SIGKILL)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, out
    assert "worker process died" in out and "again to resume" in out
    partial = list((root / "staging").glob("*/*.parquet"))
    assert 2 <= len(partial) < len(tasks) * per_task, "the kill came too late to test resuming"
    assert not (root / "meta" / "info.json").exists()

    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    ds = DemoDataset(root)
    assert len(ds) == len(tasks) * per_task
    slots = [(ds.meta(i)["wcd.task"], ds.meta(i)["wcd.slot"]) for i in range(len(ds))]
    assert sorted(slots) == sorted((t, k) for t in tasks for k in range(per_task))
    for i, (task, slot) in enumerate(slots):
        allowed = {episode_seed(5, task, slot, j) for j in range(20)}
        assert ds.meta(i)["wcd.seed"] in allowed
    # a third run has nothing left to do
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "already complete" in again.stdout


def test_ctrl_c_stops_promptly_and_the_rerun_completes(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    cmd = [
        sys.executable,
        "-m",
        "wcd.cli",
        "collect",
        "--root",
        str(root),
        "--collect.tasks",
        "reach,button-press-topdown",
        "--collect.episodes",
        "3",
        "--workers",
        "2",
        "--no-progress",
    ]
    # a session of its own, so that SIGINT can go to the whole group, as Ctrl-C in a terminal;
    # and SIGINT's default disposition, as in a terminal: a job started in the background
    # (nohup, `&` in a script, some CI runners) inherits an ignored SIGINT
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list((root / "staging").glob("*/*.parquet")):
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        sent = time.monotonic()
        out, _ = proc.communicate(timeout=60)
        assert time.monotonic() - sent < 20, "Ctrl-C waited for the queue to drain"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130 and "run the same command again to resume" in out, out
    assert len(list((root / "staging").glob("*/*.parquet"))) < 6

    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert len(DemoDataset(root)) == 6
