"""Backbones for the server tests: the reference TinyWAM when shipped, else a seeded random one.

The protocol tests compare a run through the socket with the same run in process, so the
backbone only has to be deterministic; a random TinyWAM is as good for that as a trained one
(it just rarely solves a task).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from typing import Any

import pytest

# the `torch_free` tests of this folder run in venvs without torch (see tests/conftest.py)
if importlib.util.find_spec("torch") is not None:
    import torch

    from wcd.planner import PlannerConfig
    from wcd.testing.tiny import random_tiny_wam
    from wcd.wam.tiny import REFERENCE_DIR, TinyWAM, load_model

TASK = "drawer-close"


def tiny_wam() -> TinyWAM:
    """The reference checkpoint, or a small TinyWAM with seeded random weights."""
    if (REFERENCE_DIR / "model.safetensors").exists():
        return load_model()
    return random_tiny_wam((TASK, "reach", "button-press-topdown"), video_steps=4, action_steps=4)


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
