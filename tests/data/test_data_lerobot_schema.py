"""The files `wcd collect` writes against the LeRobot v3.0 schema that LeRobot's tools read.

What LeRobot 0.4.4 reads (and scripts/check_lerobot.py checks with LeRobot itself): the episode
rows' ``meta/episodes/chunk_index`` / ``file_index`` and ``stats/<feature>/<stat>`` columns,
statistics with quantiles for every numeric feature, counted in frames, and one row per
(observation, action). These tests check the same files without LeRobot installed.
"""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.data.conftest import random_episode
from wcd.data import DemoDataset
from wcd.data import format as fmt
from wcd.data import stats as S
from wcd.data.rollout import EpisodeData
from wcd.data.writer import finalize, write_staged

# the top-level keys of LeRobot's info.json template (create_empty_dataset_info)
LEROBOT_INFO_KEYS = (
    "codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks",
    "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits",
    "data_path", "video_path", "features",
)  # fmt: skip
CAMERA = "corner3"
IMAGE = fmt.image_key(CAMERA)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[EpisodeData]]:
    root = tmp_path_factory.mktemp("schema") / "ds"
    rng = np.random.default_rng(1)
    eps = []
    for task, lengths in (("reach", (6, 4)), ("push", (5, 7))):
        for slot, n in enumerate(lengths):
            eps.append(random_episode(task, n, rng))
            write_staged(root, slot, eps[-1], CAMERA, attempts=1, failures=0)
    finalize(root, ["reach", "push"], 2, CAMERA, 8, 8, extra_info={"noise_scale": 0.2})
    return root, eps


def _episode_rows(root: Path) -> list[dict]:
    return pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()


def _numeric_features(info: dict) -> list[str]:
    return [k for k, f in info["features"].items() if f["dtype"] not in ("string",)]


def test_episode_rows_have_lerobots_location_and_stats_columns(written) -> None:
    root, eps = written
    info = json.loads((root / "meta/info.json").read_text())
    rows = _episode_rows(root)
    assert [r["length"] for r in rows] == [e.length for e in eps]
    for r in rows:
        assert (r["meta/episodes/chunk_index"], r["meta/episodes/file_index"]) == (0, 0)
        assert r["dataset_to_index"] - r["dataset_from_index"] == r["length"]
        for feature in _numeric_features(info):
            for stat in S.STAT_KEYS:
                assert f"stats/{feature}/{stat}" in r, (feature, stat)
        assert r[f"stats/{IMAGE}/count"] == [r["length"]]  # frames, not pixels
        assert np.asarray(r[f"stats/{IMAGE}/mean"]).shape == (3, 1, 1)


def test_per_episode_stats_are_those_of_the_rows(written) -> None:
    root, eps = written
    rows = _episode_rows(root)
    for r, ep in zip(rows, eps, strict=True):
        got = S.from_episode_columns(r)
        T = ep.length
        want_action = S.vector_stats(ep.actions)
        for k in S.STAT_KEYS:
            assert np.allclose(got["action"][k], want_action[k]), k
        assert np.allclose(got["observation.state"]["max"], ep.states[:T].max(0))
        assert np.allclose(got[IMAGE]["mean"][:, 0, 0], ep.frames[:T].mean((0, 1, 2)) / 255)
        assert got["next.success"]["max"][0] == 1.0 and got["frame_index"]["max"][0] == T - 1


def test_stats_json_covers_every_feature_with_ordered_quantiles(written) -> None:
    root, eps = written
    info = json.loads((root / "meta/info.json").read_text())
    stats = S.from_json(json.loads((root / "meta/stats.json").read_text()))
    assert set(stats) == set(_numeric_features(info))
    total = sum(e.length for e in eps)
    assert info["total_frames"] == total
    for feature, s in stats.items():
        assert set(S.STAT_KEYS) <= set(s), feature
        assert s["count"].tolist() == [total], feature
        chain = [s["min"], *(s[q] for q in S.QUANTILE_KEYS), s["max"]]
        for lo, hi in itertools.pairwise(chain):
            assert (lo <= hi + 1e-12).all(), feature
    assert stats[IMAGE]["q01"].shape == (3, 1, 1)
    # the dataset's statistics are the merge of the episodes' (what LeRobot recomputes)
    merged = S.merge_all([S.from_episode_columns(r) for r in _episode_rows(root)])
    for feature, s in stats.items():
        for k in S.STAT_KEYS:
            assert np.allclose(s[k], merged[feature][k]), (feature, k)
    pooled = np.concatenate([e.actions for e in eps])
    assert np.allclose(stats["action"]["mean"], pooled.mean(0))
    assert np.allclose(stats["action"]["std"], pooled.std(0))


def test_every_row_is_a_transition_and_the_last_one_succeeds(written) -> None:
    root, eps = written
    table = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert fmt.LEGACY_FINAL_FRAME not in table.column_names
    assert table.num_rows == sum(e.length for e in eps)
    actions = fmt.vec_from_column(table.column("action"))
    success = table.column("next.success").to_pylist()
    for r, ep in zip(_episode_rows(root), eps, strict=True):
        last = r["dataset_to_index"] - 1
        assert success[last] is True and np.array_equal(actions[last], ep.actions[-1])
        assert np.array_equal(fmt.decode_png(r[fmt.FINAL_IMAGE]), ep.frames[-1])
    ds = DemoDataset(root)
    for i, ep in enumerate(eps):
        got = ds.episode(i)
        assert np.array_equal(got.frames, ep.frames) and np.array_equal(got.states, ep.states)
        assert np.array_equal(got.actions, ep.actions) and got.successes[-1]


def test_metadata_survives_an_info_rewrite_that_drops_unknown_keys(written, tmp_path) -> None:
    root, eps = written
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    info = json.loads((copy / "meta/info.json").read_text())
    (copy / "meta/info.json").write_text(json.dumps({k: info[k] for k in LEROBOT_INFO_KEYS}))
    ds = DemoDataset(copy)
    assert ds.camera == CAMERA and ds.wcd["noise_scale"] == 0.2
    assert ds.tasks == ["reach", "push"] and ds.episode(3).scene == "hard"
    assert np.array_equal(ds.episode(2).frames, eps[2].frames)


def test_the_earlier_layout_still_reads(written, tmp_path) -> None:
    """info.json["wcd"], a flagged terminal row per episode, no per-episode stats."""
    root, eps = written
    old = tmp_path / "old"
    shutil.copytree(root, old)
    wcd_meta = json.loads((old / fmt.WCD_META).read_text())
    (old / fmt.WCD_META).unlink()
    info = json.loads((old / "meta/info.json").read_text())
    info["wcd"] = wcd_meta
    rows = _episode_rows(old)
    data = pq.read_table(old / "data/chunk-000/file-000.parquet")
    parts, start = [], 0
    for r in rows:
        n = r["length"]
        body = data.slice(r["dataset_from_index"], n).to_pylist()
        terminal = {**body[-1], IMAGE: {"bytes": r.pop(fmt.FINAL_IMAGE), "path": None}}
        terminal.update({"observation.state": r.pop(fmt.FINAL_STATE), "next.success": False})
        terminal["action"] = terminal["expert_action"] = [0.0] * 4
        parts += [{**x, fmt.LEGACY_FINAL_FRAME: False} for x in body]
        parts.append({**terminal, fmt.LEGACY_FINAL_FRAME: True})
        r.update({"length": n + 1, "dataset_from_index": start, "dataset_to_index": start + n + 1})
        for key in [k for k in r if k.startswith(("stats/", "meta/"))]:
            del r[key]
        start += n + 1
    for i, p in enumerate(parts):
        p["index"] = i
    pq.write_table(
        pa.Table.from_pylist(parts, schema=fmt.frame_schema(CAMERA, staged=True)),
        old / "data/chunk-000/file-000.parquet",
    )
    pq.write_table(pa.Table.from_pylist(rows), old / "meta/episodes/chunk-000/file-000.parquet")
    info["total_frames"] = start
    (old / "meta/info.json").write_text(json.dumps(info))
    ds = DemoDataset(old)
    assert ds.camera == CAMERA
    for i, ep in enumerate(eps):
        got = ds.episode(i)
        assert ds.n_actions(i) == ep.length == got.length
        assert np.array_equal(got.frames, ep.frames) and np.array_equal(got.actions, ep.actions)
        assert np.array_equal(got.successes, ep.successes)
