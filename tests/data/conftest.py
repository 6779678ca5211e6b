"""A tiny dataset collected once per session with the real simulator."""

from __future__ import annotations

from pathlib import Path

import pytest

from wcd.data.collection import CollectConfig, collect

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
