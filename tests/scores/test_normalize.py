import math

import pytest
import torch

from wcd.scores import argmin_choice, fuse, zscore


def test_zscore_values():
    z = zscore(torch.tensor([1.0, 2.0, 3.0]), eps=0.0)
    assert torch.allclose(z, torch.tensor([-1.0, 0.0, 1.0], dtype=torch.float64) / math.sqrt(2 / 3))


@pytest.mark.parametrize("scores", [[5.0], [2.0, 2.0, 2.0]])
def test_single_candidate_or_zero_spread_gives_zeros(scores):
    z = zscore(torch.tensor(scores))
    assert torch.equal(z, torch.zeros(len(scores), dtype=torch.float64))


def test_non_finite_scores_warn_and_rank_last():
    with pytest.warns(RuntimeWarning, match="non-finite"):
        z = zscore(torch.tensor([1.0, float("nan"), 3.0, float("inf")]))
    assert torch.isfinite(z).all()
    assert z[1] > z[2] and z[3] > z[2]
    assert argmin_choice(z) == 0


def test_all_non_finite_gives_zeros_and_a_defined_choice():
    with pytest.warns(RuntimeWarning):
        z = zscore(torch.tensor([float("nan"), float("nan")]))
    assert torch.equal(z, torch.zeros(2, dtype=torch.float64))
    assert argmin_choice(fuse(z, z, 0.5)) == 0


def test_fuse_and_argmin():
    v = torch.tensor([1.0, -1.0, 0.0], dtype=torch.float64)
    a = torch.tensor([-2.0, 1.0, 0.0], dtype=torch.float64)
    assert argmin_choice(fuse(v, a, 1.0)) == 1
    assert argmin_choice(fuse(v, a, 0.0)) == 0
    assert torch.allclose(fuse(v, a, 0.25), 0.25 * v + 0.75 * a)
    # lambda = 0 with a non-finite video score must not poison the choice
    with pytest.warns(RuntimeWarning):
        zv = zscore(torch.tensor([float("nan"), 1.0, 2.0]))
    assert argmin_choice(fuse(zv, zscore(a), 0.0)) == 0


def test_ties_go_to_the_lowest_index_and_bad_lambda_raises():
    assert argmin_choice(torch.tensor([1.0, 0.0, 0.0])) == 1
    with pytest.raises(ValueError, match="lambda"):
        fuse(torch.zeros(2), torch.zeros(2), 1.5)
    with pytest.raises(ValueError, match="non-finite"):
        argmin_choice(torch.tensor([0.0, float("nan")]))
