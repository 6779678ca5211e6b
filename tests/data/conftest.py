"""A tiny dataset collected once per session with the real simulator."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import wcd.envs as E
from wcd.data.collection import CollectConfig, collect
from wcd.data.rollout import EpisodeData

TINY = CollectConfig(tasks="reach,drawer-close", episodes=2, hard_fraction=0.5, seed=3)


@pytest.fixture(scope="session")
def tiny_config() -> CollectConfig:
    return TINY


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("tiny") / "ds"
    report = collect(TINY, root, workers=0, progress=False)
    assert report.complete and report.new_episodes == 4
    return root


def random_episode(
    task: str,
    length: int,
    rng: np.random.Generator,
    size: tuple[int, int] = (8, 8),
    randomization: dict[str, Any] | None = None,
) -> EpisodeData:
    """An episode of `length` random actions over random frames of `size` (hard scenes for
    push), succeeding at its last step."""
    return EpisodeData(
        task=task,
        instruction=E.instruction(task),
        scene="hard" if task == "push" else "easy",
        seed=int(rng.integers(1000)),
        frames=rng.integers(0, 256, size=(length + 1, *size, 3), dtype=np.uint8),
        states=rng.normal(size=(length + 1, 4)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(length, 4)).astype(np.float32),
        expert_actions=rng.uniform(-1, 1, size=(length, 4)).astype(np.float32),
        rewards=rng.normal(size=length).astype(np.float32),
        successes=np.arange(length) == length - 1,
        randomization={"scene": "x"} if randomization is None else randomization,
    )
