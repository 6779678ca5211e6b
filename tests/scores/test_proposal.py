"""How a step's candidates are drawn: independent, shared action noise, averaged actions."""

from __future__ import annotations

import pytest
import torch

from tests.conftest import mixture_backbone
from wcd.flow import sample
from wcd.planner import PlannerConfig
from wcd.scores.proposal import sample_candidates
from wcd.scores.surprisal import SurprisalConfig
from wcd.wam.sampling import candidate_noise


def draw(model, proposal: str, n: int = 5, k: int = 3):
    cache = model.reset("t")
    cands, _ = sample_candidates(model, cache, n, SurprisalConfig(), 7, 2, False, {}, proposal, k)
    return cache, cands


def actions_for(model, cache, video: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """The action flow's actions [M, L, A] for futures video [M, ...] from noise [M, L, A]."""
    condition = model.prepare_actions(cache, video)
    out, _ = sample(
        lambda x, s: model.action_velocity(condition, x, s), noise, model.spec.action_schedule
    )
    return out


def test_shared_action_noise_makes_the_actions_a_function_of_the_imagined_future() -> None:
    model = mixture_backbone(steps=8, history_gain=0.2)
    cache, shared = draw(model, "shared-action")
    _, independent = draw(model, "independent")
    # candidate 0 is the same sample either way (Base's); the videos are the same draws
    assert torch.equal(shared.video, independent.video)
    assert torch.equal(shared.actions[0], independent.actions[0])
    noise0 = candidate_noise(7, 2, 1, model.spec.action_shape, "action").repeat(5, 1, 1)
    assert torch.allclose(shared.actions, actions_for(model, cache, shared.video, noise0))
    assert not torch.allclose(shared.actions[1:], independent.actions[1:])


def test_mean_action_averages_k_samples_of_each_candidates_own_future() -> None:
    model = mixture_backbone(steps=8, history_gain=0.2)
    cache, cands = draw(model, "mean-action", n=4, k=3)
    assert cands.actions.shape == (4, *model.spec.action_shape)
    noise = candidate_noise(7, 2, 12, model.spec.action_shape, "mean-action")
    for i in range(4):
        own = actions_for(
            model, cache, cands.video[i : i + 1].repeat(3, 1, 1, 1, 1), noise[3 * i : 3 * i + 3]
        )
        assert torch.allclose(cands.actions[i], own.mean(dim=0), atol=1e-6)
        assert own.std(dim=0).mean() > 1e-3  # the k samples differ: there is noise to average
    assert cands.action_trace.select(torch.tensor([0])).states.shape[1] == 1  # one per candidate


def test_a_bad_proposal_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="proposal must be one of"):
        PlannerConfig(proposal="best")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="proposal_samples"):
        PlannerConfig(proposal="mean-action", proposal_samples=0)
    with pytest.raises(ValueError, match="proposal must be one of"):
        draw(mixture_backbone(steps=4), "best")
