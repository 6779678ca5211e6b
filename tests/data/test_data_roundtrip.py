"""Dataset round trip: what is written is read back exactly (frames are lossless PNG)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import wcd.envs as E
from tests.data.conftest import random_episode
from wcd.data import DemoDataset
from wcd.data.collection import CollectConfig, is_hard
from wcd.data.writer import finalize, write_staged


def test_layout_and_metadata(tiny_dataset: Path) -> None:
    info = json.loads((tiny_dataset / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 80
    assert info["total_episodes"] == 4 and info["total_tasks"] == 2
    for rel in (
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
    ):
        assert (tiny_dataset / rel).is_file()
    frames = pq.read_table(tiny_dataset / "data/chunk-000/file-000.parquet")
    assert frames.num_rows == info["total_frames"]
    assert frames.column("index").to_pylist() == list(range(frames.num_rows))
    tasks = pq.read_table(tiny_dataset / "meta/tasks.parquet").to_pylist()
    assert [t["task"] for t in tasks] == [E.instruction("reach"), E.instruction("drawer-close")]
    stats = json.loads((tiny_dataset / "meta" / "stats.json").read_text())
    assert np.asarray(stats["observation.images.corner3"]["mean"]).shape == (3, 1, 1)
    assert not (tiny_dataset / "staging").exists()


@pytest.mark.integration
def test_episode_api_and_replay_reproduces_every_frame(
    tiny_dataset: Path, tiny_config: CollectConfig
) -> None:
    ds = DemoDataset(tiny_dataset)
    assert len(ds) == 4 and ds.tasks == ["reach", "drawer-close"]
    for i in range(len(ds)):
        ep = ds.episode(i)
        T = ep.length
        assert ep.frames.shape == (T + 1, 64, 64, 3) and ep.frames.dtype == np.uint8
        assert ep.states.shape == (T + 1, 4) and ep.states.dtype == np.float32
        assert ep.actions.shape == (T, 4) and np.abs(ep.actions).max() <= 1.0
        assert ep.successes[-1] and ep.scene == ("hard" if is_hard(i % 2, 0.5) else "easy")
        # replaying the recorded actions from the recorded seed gives the recorded frames
        env = E.MetaWorldEnv(ep.task, config=tiny_config.env)
        obs, info = env.reset(seed=ep.seed, options={"scene": ep.scene})
        assert info["randomization"] == ep.randomization
        assert np.array_equal(obs["image"], ep.frames[0])
        for t in range(T):
            obs = env.step(ep.actions[t])[0]
            assert np.array_equal(obs["image"], ep.frames[t + 1])
            assert np.array_equal(obs["state"], ep.states[t + 1])
        env.close()


def test_writer_reader_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    eps = []
    for task, T in (("reach", 5), ("push", 3)):
        eps.append(random_episode(task, T, rng, (8, 6), {"scene": "x", "values": [1.5, 2]}))
        write_staged(tmp_path, 0, eps[-1], "corner3", attempts=2, failures=1)
    summary = finalize(tmp_path, ["reach", "push"], 1, "corner3", 8, 6)
    assert (
        summary.episodes == 2
        and summary.frames == 8
        and summary.failures == {"reach": 1, "push": 1}
    )
    ds = DemoDataset(tmp_path)
    for i, want in enumerate(eps):
        got = ds.episode(i)
        for name in ("frames", "states", "actions", "expert_actions", "rewards", "successes"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), name
        assert (got.task, got.instruction, got.scene, got.seed) == (
            want.task,
            want.instruction,
            want.scene,
            want.seed,
        )
        assert got.randomization == want.randomization
