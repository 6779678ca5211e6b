"""Backbones for the server tests: the reference TinyWAM when shipped, else a seeded random one.

The protocol tests compare a run through the socket with the same run in process, so the
backbone only has to be deterministic; a random TinyWAM is as good for that as a trained one
(it just rarely solves a task).
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import queue
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

# the `torch_free` tests of this folder run in venvs without torch (see tests/conftest.py)
if importlib.util.find_spec("torch") is not None:
    import torch

    from wcd.planner import PlannerConfig
    from wcd.wam.tiny import REFERENCE_DIR, TinyWAM, TinyWAMConfig, TinyWAMNet, load_model

TASK = "drawer-close"


def tiny_wam() -> TinyWAM:
    """The reference checkpoint, or a small TinyWAM with seeded random weights."""
    if (REFERENCE_DIR / "model.safetensors").exists():
        return load_model()
    torch.manual_seed(0)
    cfg = TinyWAMConfig(
        tasks=(TASK, "reach", "button-press-topdown"),
        ae_widths=(8, 16, 16, 32),
        video_width=32,
        video_blocks=1,
        action_width=64,
        action_blocks=1,
        video_steps=4,
        action_steps=4,
    )
    return TinyWAM(TinyWAMNet(cfg).eval(), name="tiny-wam:random")


@pytest.fixture(scope="session")
def wam() -> Iterator[TinyWAM]:
    # one torch thread: in-process and served runs then do the same arithmetic in the same order
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield tiny_wam()
    torch.set_num_threads(threads)


def planner_config(n: int = 4, warmup: int = 3) -> PlannerConfig:
    """WCD with a short warm-up, so that episodes of a few steps reach the predictor phase."""
    from wcd.online.predictor import PredictorConfig

    return PlannerConfig(
        n_candidates=n,
        selector="wcd",
        seed=7,
        predictor=PredictorConfig(warmup=warmup, train_steps=3, hidden=16),
    )


class ServeProcess:
    """A real `wcd serve` subprocess on a free loopback port, as a robot's host runs it.

    with ServeProcess(wam, tmp_path, ["--server.save_every", "0"]) as srv:
        client = PolicyClient(port=srv.port)
        srv.proc.send_signal(signal.SIGTERM)

    `wam` other than the shipped reference is saved to a folder and passed as ``--checkpoint``.
    On exit a still running server is killed; `output()` is everything it printed.
    """

    def __init__(self, wam: Any, tmp_path: Path, args: list[str]) -> None:
        from wcd.wam.tiny import save_model

        self.cmd = [sys.executable, "-m", "wcd.cli", "serve", "--server.port", "0", "--threads"]
        self.cmd += ["1", *args]
        if wam.spec.name != "tiny-wam:reference":  # the test backbone, whatever it is
            save_model(wam.net, tmp_path / "ckpt")
            self.cmd += ["--checkpoint", str(tmp_path / "ckpt")]
        self._lines: queue.Queue[str] = queue.Queue()
        self._output: list[str] = []
        self.port = 0

    def __enter__(self) -> ServeProcess:
        env = {k: v for k, v in os.environ.items() if k != "WCD_API_KEY"}
        self.proc = subprocess.Popen(
            self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
        )
        out = self.proc.stdout
        self._reader = threading.Thread(
            target=lambda: [self._lines.put(x) for x in out or []], daemon=True
        )
        self._reader.start()
        deadline = time.monotonic() + 120
        while not self.port and time.monotonic() < deadline and self.proc.poll() is None:
            with contextlib.suppress(queue.Empty):
                self._output.append(self._lines.get(timeout=0.5))
                found = re.search(r"listening on ws://127\.0\.0\.1:(\d+)", self._output[-1])
                self.port = int(found.group(1)) if found else 0
        if not self.port:
            self.__exit__()
            raise AssertionError("wcd serve did not start:\n" + self.output())
        return self

    def output(self) -> str:
        while not self._lines.empty():
            self._output.append(self._lines.get())
        return "".join(self._output)

    def __exit__(self, *exc: object) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=30)
        self._reader.join(timeout=10)


def session(model: Any, config: Any = None, n: int = 3) -> Any:
    """A `wcd.serve.session.Session` over `model` with a fresh task-state store."""
    from wcd.online.store import TaskStateStore
    from wcd.scores.features import feature_dims
    from wcd.serve.session import Session

    cfg = planner_config(n)
    return Session(model, cfg, TaskStateStore(cfg.predictor, feature_dims(model.spec)), config)


def observation(seed: int = 0, frames: int | None = None) -> dict[str, Any]:
    """A random observation map (image uint8 [*, 64, 64, 3], state [*, 4])."""
    import numpy as np

    rng = np.random.default_rng(seed)
    lead = () if frames is None else (frames,)
    return {
        "image": rng.integers(0, 256, (*lead, 64, 64, 3), dtype=np.uint8),
        "state": rng.uniform(-1, 1, (*lead, 4)).astype(np.float32),
    }
