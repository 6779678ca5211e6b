"""The score registry: a score registered once is computed where asked, recorded, and read back
as a selector input, with no other edit."""

import pytest
import torch

from tests.test_planner import make, run_episode
from wcd.planner import Planner
from wcd.record import StepRecord
from wcd.scores.registry import SCORES, DecisionContext, ScoreSpec, privileged_scores, score
from wcd.select import StepScores, make_selector
from wcd.testing import LinearWorld


@pytest.fixture
def first_action_score():
    """A score registered for one test: each candidate's first action component."""

    @score("first_action", "Each candidate's first action component (a test score).")
    def _first(ctx: DecisionContext) -> torch.Tensor:
        return ctx.candidates.actions[:, 0, 0].to(torch.float64)

    yield "first_action"
    del SCORES["first_action"]


def test_a_registered_score_is_computed_recorded_and_read_back(first_action_score):
    model, cfg = make(selector="random", score_all=True)
    planner = Planner(model, cfg)
    records = run_episode(planner, LinearWorld(model, seed=0), chunks=3)
    for record in records:
        values = record.scores[first_action_score]
        assert values is not None and len(values) == cfg.n_candidates
        back = StepRecord.from_dict(record.to_dict()).step_scores()
        assert back.get(first_action_score).tolist() == values
    # without score_all, a selector that does not read it leaves it out
    plain = Planner(model, make(selector="random")[1])
    assert (
        run_episode(plain, LinearWorld(model, seed=0), chunks=1)[0].scores[first_action_score]
        is None
    )


def test_the_registry_is_the_planner_and_selectors_vocabulary():
    assert list(SCORES)[:5] == ["surprisal", "effort", "predictor", "hindsight", "progress"]
    assert privileged_scores() == {"hindsight", "progress"}
    for name in ("wcd", "wcd-progress", "oracle", "motion", "coherence", "demo-progress"):
        for warm in (False, True):
            assert make_selector(name).needs(warm) <= set(SCORES)
    with pytest.raises(ValueError, match="unknown scores"):
        StepScores(n=2, not_a_score=torch.zeros(2))
    with pytest.raises(ValueError, match="already registered"):
        from wcd.scores.registry import register

        register(ScoreSpec("effort", "twice"))


def test_smoothness_is_the_mean_squared_change_between_consecutive_actions():
    model, cfg = make(selector="random", score_all=True)
    planner = Planner(model, cfg)
    world = LinearWorld(model, seed=0)
    planner.reset("t", seed=0)
    from wcd.wam.protocol import Observation

    decision = planner.act(Observation(frames=world.initial_frames()))
    actions = decision.candidates.actions.to(torch.float64)
    want = ((actions[:, 1:] - actions[:, :-1]) ** 2).mean(dim=(1, 2))
    assert decision.record.scores["smoothness"] == pytest.approx(want.tolist(), rel=1e-12)
    assert len(set(decision.record.scores["smoothness"])) == cfg.n_candidates  # differs
