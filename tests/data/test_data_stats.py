"""Dataset statistics: LeRobot's keys, quantiles, frame counts and its merge rule."""

from __future__ import annotations

import numpy as np
import pytest

from wcd.data import stats as S


def test_the_quantile_set_is_lerobots() -> None:
    assert S.QUANTILE_KEYS == ("q01", "q10", "q50", "q90", "q99")
    assert S.STAT_KEYS[:5] == ("min", "max", "mean", "std", "count")
    assert S.STAT_KEYS[5:] == S.QUANTILE_KEYS


def test_vector_quantiles_are_the_inverted_cdf() -> None:
    x = np.arange(1, 101, dtype=np.float32)[:, None] * np.array([1.0, -2.0], np.float32)
    s = S.vector_stats(x)
    # the smallest value with at least q of the sample at or below it
    assert s["q01"].tolist() == [1.0, -200.0] and s["q99"].tolist() == [99.0, -4.0]
    assert s["q50"].tolist() == [50.0, -102.0] and s["count"].tolist() == [100]
    scalar = S.vector_stats(np.array([3.0, 1.0, 2.0]))
    assert scalar["mean"].shape == (1,) and scalar["max"].tolist() == [3.0]


def test_image_stats_count_frames_and_match_numpy() -> None:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(7, 5, 4, 3), dtype=np.uint8)
    s = S.image_stats(frames)
    assert s["count"].tolist() == [7]  # frames, not 7 * 5 * 4 pixels
    for c in range(3):
        v = frames[..., c].ravel().astype(np.float64)
        want = np.quantile(v, S.QUANTILES, method="inverted_cdf") / 255
        got = [s[k][c, 0, 0] for k in S.QUANTILE_KEYS]
        assert np.allclose(got, want)
        assert np.isclose(s["mean"][c, 0, 0], v.mean() / 255)
        assert np.isclose(s["std"][c, 0, 0], v.std() / 255)
        assert s["min"][c, 0, 0] == v.min() / 255 and s["max"][c, 0, 0] == v.max() / 255
    with pytest.raises(ValueError, match="frames"):
        S.image_stats(frames[0])


def test_merge_pools_means_and_variances_and_weights_quantiles_by_count() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(0, 1, size=(30, 2)), rng.normal(3, 2, size=(10, 2))
    m = S.merge([S.vector_stats(a), S.vector_stats(b)])
    both = np.concatenate([a, b])
    assert m["count"].tolist() == [40]
    assert np.allclose(m["mean"], both.mean(0)) and np.allclose(m["std"], both.std(0))
    assert np.array_equal(m["min"], both.min(0)) and np.array_equal(m["max"], both.max(0))
    want_q = (30 * S.vector_stats(a)["q50"] + 10 * S.vector_stats(b)["q50"]) / 40
    assert np.allclose(m["q50"], want_q)
    images = S.merge([S.image_stats(np.zeros((2, 2, 2, 3), np.uint8)),
                      S.image_stats(np.full((6, 2, 2, 3), 255, np.uint8))])  # fmt: skip
    assert images["count"].tolist() == [8] and np.allclose(images["mean"], 0.75)
    assert images["mean"].shape == (3, 1, 1)


def test_episode_columns_round_trip() -> None:
    stats = {
        "action": S.vector_stats(np.eye(3)),
        "img": S.image_stats(np.ones((2, 2, 2, 3), np.uint8)),
    }
    cols = S.episode_columns(stats)
    assert "stats/action/q99" in cols and "stats/img/count" in cols
    back = S.from_episode_columns({**cols, "length": 3})
    assert set(back) == {"action", "img"}
    for f in stats:
        for k in S.STAT_KEYS:
            assert np.allclose(back[f][k], stats[f][k])
