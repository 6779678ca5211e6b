"""Intervals and rank correlations of the analyses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wcd.base.stats import cluster_bootstrap, newcombe_paired, rankdata, spearman


def test_newcombe_counts_difference_and_symmetry() -> None:
    x = [True] * 8 + [True] * 5 + [False] * 4 + [False] * 9
    y = [True] * 8 + [False] * 5 + [True] * 4 + [False] * 9
    r = newcombe_paired(x, y)
    assert (r["a"], r["b"], r["c"], r["d"], r["n"]) == (8, 5, 4, 9, 26)
    assert r["diff"] == pytest.approx(1 / 26)
    assert r["lo"] < r["diff"] < r["hi"]
    swapped = newcombe_paired(y, x)
    assert swapped["diff"] == pytest.approx(-r["diff"])
    assert swapped["lo"] == pytest.approx(-r["hi"]) and swapped["hi"] == pytest.approx(-r["lo"])


def test_newcombe_identical_outcomes_and_extremes() -> None:
    same = newcombe_paired([True, False] * 10, [True, False] * 10)
    assert same["diff"] == 0 and same["lo"] < 0 < same["hi"]  # no discordant pair: not a point
    # perfectly correlated pairs give a narrower interval than independent outcomes would
    indep = newcombe_paired([True, False] * 10, [True] * 5 + [False] * 5 + [True] * 5 + [False] * 5)
    assert same["hi"] - same["lo"] < indep["hi"] - indep["lo"]
    allwin = newcombe_paired([True] * 20, [False] * 20)
    assert allwin["diff"] == 1 and allwin["hi"] == pytest.approx(1.0) and allwin["lo"] > 0.7
    with pytest.raises(ValueError):
        newcombe_paired([True], [True, False])


def test_newcombe_covers_the_true_difference_about_95_percent() -> None:
    """A wrong formula (e.g. a sign error in the correlation term) misses this badly."""
    rng = np.random.default_rng(0)
    n, sims, hits = 40, 1500, 0
    # correlated pairs: P(x) = 0.6, P(y) = 0.45, positively associated
    probs = np.array([0.35, 0.25, 0.10, 0.30])  # both, only x, only y, neither
    true = (probs[0] + probs[1]) - (probs[0] + probs[2])
    for _ in range(sims):
        cells = rng.choice(4, size=n, p=probs)
        x = np.isin(cells, [0, 1])
        y = np.isin(cells, [0, 2])
        r = newcombe_paired(x, y)
        hits += r["lo"] <= true <= r["hi"]
    assert 0.92 <= hits / sims <= 0.985


def test_spearman_known_values_and_ties() -> None:
    assert spearman([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)
    assert spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert list(rankdata([3.0, 1.0, 1.0, 2.0])) == [4.0, 1.5, 1.5, 3.0]
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))
    assert math.isnan(spearman([1.0, math.nan], [2.0, 3.0]))


def test_cluster_bootstrap_mean_and_interval() -> None:
    mean, lo, hi, count = cluster_bootstrap([[1.0, 1.0], [3.0], [2.0, 2.0, 2.0]])
    assert mean == pytest.approx(11 / 6) and count == 6
    assert lo <= mean <= hi
    assert cluster_bootstrap([])[3] == 0
    m, lo1, hi1, _ = cluster_bootstrap([[5.0]])
    assert m == 5.0 and math.isnan(lo1) and math.isnan(hi1)


def test_paired_capture_is_the_share_of_the_gap_a_variant_closes() -> None:
    from wcd.base.stats import paired_capture

    # y (reference) 2/10, z (oracle) 6/10, x 4/10: x closes half the gap
    y = [True, True] + [False] * 8
    z = [True] * 6 + [False] * 4
    x = [True] * 4 + [False] * 6
    out = paired_capture(x, y, z, reps=2000, seed=1)
    assert out["capture"] == pytest.approx(0.5) and out["gap"] == pytest.approx(0.4)
    assert out["lo"] < 0.5 < out["hi"] and out["n"] == 10
    assert paired_capture(z, y, z)["capture"] == pytest.approx(1.0)
    assert paired_capture(y, y, z)["capture"] == pytest.approx(0.0)
    # no gap: no share to speak of
    assert math.isnan(paired_capture(x, y, y)["capture"])
    assert paired_capture(x, y, y)["undefined"] == 1.0
    with pytest.raises(ValueError, match="equal lengths"):
        paired_capture(x, y, z[:3])
