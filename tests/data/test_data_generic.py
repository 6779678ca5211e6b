"""Reading LeRobot v3.0 datasets that wcd did not write: image and video cameras, other keys."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.data.lerobot_layout import make_episodes, write_lerobot
from wcd.data import DataConfig, DatasetError, DemoDataset, WindowDataset
from wcd.wam.tiny.batches import load_demos

TASKS = ["pick up the cube", "open the door", "pick up the cube"]


def test_an_image_dataset_reads_as_episodes(tmp_path: Path) -> None:
    eps = make_episodes([5, 3, 4])
    ds = DemoDataset(write_lerobot(tmp_path / "ds", eps, TASKS))
    assert len(ds) == 3 and ds.tasks == ["pick up the cube", "open the door"]
    assert ds.episodes_of("pick up the cube") == [0, 2]
    for i, want in enumerate(eps):
        ep = ds.episode(i)
        n = len(want["frames"])
        # N rows: N observations and the N - 1 actions whose outcome was observed
        assert np.array_equal(ep.frames, want["frames"])
        assert np.array_equal(ep.states, want["state"])
        assert np.array_equal(ep.actions, want["action"][: n - 1])
        assert ep.length == n - 1 == ds.n_actions(i)
        assert (ep.task, ep.instruction, ep.scene, ep.seed) == (TASKS[i], TASKS[i], "easy", -1)
        assert ep.rewards.shape == (n - 1,) and not ep.successes.any()
        assert ep.expert_actions.shape == (0, 2)
    win = WindowDataset(ds, history=2, chunk=3)
    assert len(win) == sum(len(e["frames"]) - 1 for e in eps)
    w = win[0]
    assert w["actions"].shape == (3, 2) and w["state"].shape == (3,)
    assert np.array_equal(w["future"], eps[0]["frames"][1:4])


def test_a_video_dataset_decodes_each_row_at_its_timestamp(tmp_path: Path) -> None:
    eps = make_episodes([6, 4, 5], size=32)
    ds = DemoDataset(write_lerobot(tmp_path / "ds", eps, TASKS, video=True))
    assert ds.video
    for i, want in enumerate(eps):
        frames = ds.episode(i).frames
        assert frames.shape == want["frames"].shape
        # lossy, but each decoded frame is nearest its own source frame, not a neighbour's
        everything = np.concatenate([e["frames"] for e in eps]).astype(np.float64)
        first = sum(len(e["frames"]) for e in eps[:i])
        for t, frame in enumerate(frames.astype(np.float64)):
            err = np.abs(everything - frame).mean(axis=(1, 2, 3))
            assert err.argmin() == first + t, (i, t, err.argmin())
            assert err[first + t] < 4.0


def test_training_reads_a_generic_dataset_and_resizes_its_frames(tmp_path: Path) -> None:
    eps = make_episodes([9, 7], size=24)
    ds = DemoDataset(write_lerobot(tmp_path / "ds", eps, TASKS[:2]))
    demos = load_demos(ds, image_size=16)
    assert demos.frames.shape == (16, 16, 16, 3)
    assert demos.states.shape == (16, 3) and [a.shape for a in demos.actions] == [(8, 2), (6, 2)]
    assert demos.tasks == ("open the door", "pick up the cube")
    # a flat 24x24 frame stays flat at 16x16, with its brightness
    assert np.abs(demos.frames[0, -1].astype(int) - int(eps[0]["frames"][0, -1, 0, 0])).max() <= 1


def test_other_feature_names_through_the_config(tmp_path: Path) -> None:
    root = write_lerobot(
        tmp_path / "ds",
        make_episodes([4, 4]),
        TASKS[:2],
        image_key="observation.images.wrist",
        state_key="observation.joints",
        action_key="action.delta",
    )
    with pytest.raises(DatasetError, match=r"no state feature 'observation\.state'.*state_key"):
        DemoDataset(root)
    config = DataConfig(state_key="observation.joints", action_key="action.delta")
    ds = DemoDataset(root, config=config)  # the image key is found: observation.images.*
    assert ds.image_key == "observation.images.wrist"
    assert ds.episode(1).actions.shape == (3, 2)
    with pytest.raises(DatasetError, match=r"no action feature 'action'.*--dataset\.action_key"):
        DemoDataset(root, config=DataConfig(state_key="observation.joints"))
    with pytest.raises(DatasetError, match=r"no image feature 'observation\.images\.top'"):
        DemoDataset(root, config=DataConfig(image_key="observation.images.top", **_keys(config)))
    with pytest.raises(DatasetError, match="not image or video"):
        DemoDataset(root, config=DataConfig(image_key="observation.joints", **_keys(config)))


def test_a_dataset_without_a_camera_or_task_strings_is_refused(tmp_path: Path) -> None:
    import json

    root = write_lerobot(tmp_path / "ds", make_episodes([3]), TASKS[:1])
    info = json.loads((root / "meta/info.json").read_text())
    del info["features"]["observation.image"]
    (root / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=r"no image feature \(looked for observation\.image"):
        DemoDataset(root)

    import pyarrow.parquet as pq

    root = write_lerobot(tmp_path / "ds2", make_episodes([3]), TASKS[:1])
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    pq.write_table(pq.read_table(path).drop_columns(["tasks"]), path)
    with pytest.raises(DatasetError, match="episode 0 has no task string"):
        DemoDataset(root)


def _keys(config: DataConfig) -> dict[str, str]:
    return {"state_key": config.state_key, "action_key": config.action_key}
