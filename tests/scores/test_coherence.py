"""Backward coherence: the distance of a candidate's first actions from the last executed one."""

from __future__ import annotations

import pytest
import torch

from wcd.scores.coherence import backward_coherence
from wcd.select import StepScores, make_selector


def test_the_score_is_the_mean_squared_step_from_the_last_executed_action() -> None:
    actions = torch.zeros(3, 8, 2)
    actions[0, :, 0] = 1.0  # far from the previous action in its first steps
    actions[1, :2] = torch.tensor([0.5, -0.5])  # the continuation
    actions[1, 2:] = 3.0  # differs only after the first m = 2 actions: not counted
    actions[2, 0] = torch.tensor([0.5, -0.5])
    previous = torch.tensor([0.5, -0.5])
    s = backward_coherence(actions, previous, m=2)
    assert s.dtype == torch.float64
    # 0: off by 0.5 in both dimensions at both steps; 2: on it at the first step only
    assert s.tolist() == pytest.approx([0.25, 0.0, 0.125])
    # m beyond the chunk compares the whole chunk
    assert backward_coherence(actions, previous, m=100)[1] == pytest.approx(
        ((3.0 - 0.5) ** 2 + (3.0 + 0.5) ** 2) / 2 * 6 / 8
    )


def test_no_previous_chunk_scores_every_candidate_zero_and_bad_inputs_are_refused() -> None:
    actions = torch.randn(4, 8, 3)
    assert backward_coherence(actions, None).tolist() == [0.0] * 4
    with pytest.raises(ValueError, match="m >= 1"):
        backward_coherence(actions, torch.zeros(3), m=0)
    with pytest.raises(ValueError, match="2 values, the candidates 3"):
        backward_coherence(actions, torch.zeros(2))


def test_the_coherence_selector_continues_the_motion_and_is_uniform_at_the_first_step() -> None:
    actions = torch.randn(5, 8, 3, generator=torch.Generator().manual_seed(0))
    previous = actions[3, 0] + 0.01  # candidate 3 starts where the last chunk ended
    sel = make_selector("coherence")
    s = StepScores(n=5, coherence=backward_coherence(actions, previous))
    assert sel.needs(False) == sel.needs(True) == {"coherence"}
    assert not sel.uniform(False) and not sel.uniform(True) and sel.uniform(True, first=True)
    for seed in range(5):  # deterministic after the first step: the generator is not read
        assert sel.choose(s, 0.5, False, torch.Generator().manual_seed(seed)).index == 3
    first = StepScores(n=5, coherence=backward_coherence(actions, None), first=True)
    picks = {
        sel.choose(first, 0.5, False, torch.Generator().manual_seed(seed)).index
        for seed in range(20)
    }
    assert len(picks) > 1  # a uniform draw, not candidate 0 of all-zero scores
