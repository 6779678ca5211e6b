"""Training the demonstration-progress head: it learns where in a demonstration a latent lies."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.wam.tiny.test_model import random_wam
from wcd.scores.demo_progress import (
    ProgressHeadConfig,
    load_progress_head,
    save_progress_head,
)
from wcd.scores.demo_progress_train import train_progress_head
from wcd.wam.tiny.batches import DemoArrays


def ramp_demos(episodes: int = 16, seed: int = 0, tasks=("left", "right")) -> DemoArrays:
    """Demonstrations whose scene brightens as they go on (each of its own length, so the step
    index alone does not give the progress away), for the tasks of `random_wam`."""
    rng = np.random.default_rng(seed)
    frames, offsets, lengths, row = [], [], [], 0
    for _ in range(episodes):
        t = int(rng.integers(12, 30))
        level = np.linspace(20, 235, t + 1)[:, None, None, None]
        noise = rng.normal(0, 6, size=(t + 1, 64, 64, 3))
        frames.append(np.clip(level + noise, 0, 255).astype(np.uint8))
        offsets.append(row)
        lengths.append(t)
        row += t + 1
    return DemoArrays(
        frames=np.concatenate(frames),
        states=np.zeros((row, 4), np.float32),
        actions=[np.zeros((t, 4), np.float32) for t in lengths],
        targets=[np.zeros((t, 4), np.float32) for t in lengths],
        offsets=np.asarray(offsets),
        lengths=np.asarray(lengths),
        task_index=np.arange(episodes) % 2,
        hard=np.zeros(episodes, bool),
        tasks=tasks,
    )


@pytest.mark.integration
def test_the_head_ranks_held_out_frames_by_their_progress() -> None:
    wam, demos = random_wam(), ramp_demos()
    cfg = ProgressHeadConfig(steps=300, batch=64, validation=0.25, seed=1)
    head, report = train_progress_head(wam, demos, cfg)
    assert report["val_episodes"] > 0
    # frames order by progress on episodes the head never saw
    assert report["val_spearman"] > 0.9
    assert report["val_mse"] < 1 / 12 / 4  # far better than a constant 0.5 on uniform progress
    first, last = demos.offsets[0], demos.offsets[0] + demos.lengths[0]
    p = head.score(wam.encode(demos.frames[[first, last]]), 0)
    assert p[1] > p[0]
    # seeded: the same config trains the same head
    again, _ = train_progress_head(wam, demos, cfg)
    z = wam.encode(demos.frames[:3])
    assert torch.equal(head.score(z, 1), again.score(z, 1))


def test_the_head_takes_the_backbones_task_order_and_loads_against_it(tmp_path) -> None:
    wam = random_wam()
    # the demonstrations list their tasks in another order than the backbone
    demos = ramp_demos(episodes=4, tasks=("right", "left"))
    cfg = ProgressHeadConfig(steps=2, batch=8, validation=0.0)
    head, report = train_progress_head(wam, demos, cfg)
    assert head.tasks == wam.tasks == ("left", "right") and report["val_episodes"] == 0
    path = tmp_path / "head.safetensors"
    save_progress_head(head, path, cfg, report)
    assert load_progress_head(path, wam).tasks == wam.tasks
    # a backbone loaded from a file: the head names its weights, and other weights refuse it
    wam.weights_sha256 = "e" * 64
    trained, _ = train_progress_head(wam, demos, cfg)
    save_progress_head(trained, path, cfg, report)
    assert load_progress_head(path, wam).backbone_sha256 == "e" * 64
    wam.weights_sha256 = "f" * 64
    with pytest.raises(ValueError, match="train one on this backbone"):
        load_progress_head(path, wam)
    with pytest.raises(ValueError, match="not on"):
        train_progress_head(wam, ramp_demos(episodes=2, tasks=("left", "up")), cfg)
