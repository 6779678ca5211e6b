"""Backbones for the server tests: the reference TinyWAM when shipped, else a seeded random one.

The protocol tests compare a run through the socket with the same run in process, so the
backbone only has to be deterministic; a random TinyWAM is as good for that as a trained one
(it just rarely solves a task).
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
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
