"""Step records: to_dict and from_dict are inverses, and the recorded scores are the selectors'."""

from __future__ import annotations

import json
import math

import pytest
import torch

from tests.conftest import mixture_backbone
from wcd.online import PredictorConfig
from wcd.planner import Planner, PlannerConfig
from wcd.record import StepRecord
from wcd.testing import LinearWorld
from wcd.wam import Observation


def _hindsight(model):
    def hook(candidates):
        # privileged: execute every candidate in the (deterministic) world and compare
        real = model.actions_to_latents(candidates.actions)
        return (candidates.video - real).pow(2).flatten(1).mean(1)

    return hook


def live_records(
    selector: str, chunks: int = 6, seed: int = 0, n: int = 4, **kw
) -> list[StepRecord]:
    """The completed records of one episode of a live planner on the Gaussian-flow backbone,
    every score computed (hindsight included) and the predictor warm after 3 steps."""
    model = mixture_backbone(steps=10, history_gain=0.2)
    cfg = PlannerConfig(
        n_candidates=n,
        selector=selector,  # type: ignore[arg-type]
        score_all=True,
        predictor=PredictorConfig(warmup=3, train_steps=2),
        **kw,
    )
    planner, world, hook = (
        Planner(model, cfg),
        LinearWorld(model, noise=0.05, seed=1),
        _hindsight(model),
    )
    planner.reset("t", seed=seed)
    decision = planner.act(Observation(frames=world.initial_frames()), hindsight=hook)
    records = []
    for _ in range(chunks):
        real = world.execute(torch.as_tensor(decision.actions))
        records.append(planner.observe(Observation(frames=real)))
        decision = planner.act(hindsight=hook)
    return records


def _same(a: StepRecord, b: StepRecord) -> bool:
    """Equal field by field, NaN equal to NaN (a JSON round trip makes new float objects)."""
    return json.dumps(a.to_dict(), sort_keys=True) == json.dumps(b.to_dict(), sort_keys=True)


def test_from_dict_inverts_to_dict():
    records = live_records("wcd")
    assert {r.phase for r in records} == {"pre-warm", "post-warm"}
    for r in records:
        assert StepRecord.from_dict(r.to_dict()) == r
        line = json.dumps(r.to_dict() | {"branch": {"real_spread": 0.1}})  # the sweep adds it
        back = StepRecord.from_dict(json.loads(line))
        assert _same(back, r) and back.chosen == r.chosen


def test_from_dict_copies_and_names_what_is_missing():
    r = live_records("action", chunks=1)[0]
    d = r.to_dict()
    back = StepRecord.from_dict(d)
    back.scores["effort"][0] = -1.0
    back.timings["total"] = -1.0
    assert r.scores["effort"][0] != -1.0 and r.timings["total"] != -1.0
    # a line compared across runs drops its timings; it is still a record
    assert StepRecord.from_dict({k: v for k, v in d.items() if k != "timings"}).timings == {}
    with pytest.raises(ValueError, match="lam"):
        StepRecord.from_dict({k: v for k, v in d.items() if k != "lam"})


def test_step_scores_are_the_recorded_selector_inputs():
    records = live_records("wcd")
    for r in records:
        s = r.step_scores()
        assert s.n == r.n == 4 and r.warm == (r.phase == "post-warm")
        for name in ("surprisal", "effort", "predictor", "hindsight"):
            values, tensor = r.scores[name], s.find(name)
            if values is None:
                assert tensor is None
            else:
                assert tensor.dtype == torch.float64 and tensor.tolist() == values
        # the predictor scores only once it is warm
        assert (s.find("predictor") is None) != r.warm
        assert all(math.isfinite(x) for x in r.scores["hindsight"])


def test_a_non_finite_score_written_as_strict_json_reads_back_as_nan_and_ranks_last():
    from wcd.base.jsonable import jsonable
    from wcd.select import make_selector

    record = live_records("wcd")[0]
    record.scores["surprisal"] = [0.5, math.nan, 0.2, math.inf]
    back = StepRecord.from_dict(json.loads(json.dumps(jsonable(record.to_dict()))))
    assert back.scores["surprisal"][1] is None  # strict JSON has no NaN
    surprisal = back.step_scores().find("surprisal")
    assert surprisal is not None and surprisal[0] == 0.5 and math.isnan(surprisal[1])
    # the non-finite candidates are never the pick of the rule that reads the score
    choice = make_selector("surprisal").choose(back.step_scores(), 0.0, False, torch.Generator())
    assert choice.index == 2


def test_planner_reexports_the_record():
    from wcd.planner import StepRecord as FromPlanner

    assert FromPlanner is StepRecord


def test_the_reward_free_scores_round_trip_and_are_the_selectors_inputs(tmp_path):
    from wcd.scores.demo_progress import ProgressHead, ProgressHeadConfig, save_progress_head
    from wcd.select import make_selector

    torch.manual_seed(0)
    path = tmp_path / "head.safetensors"
    save_progress_head(ProgressHead((4, 1, 1), ("t",), 8), path, ProgressHeadConfig(hidden=8))
    records = live_records("wcd-progress", progress_head=str(path))
    assert records[0].step == 0 and records[0].scores["coherence"] == [0.0] * 4
    for r in records:
        for name in ("demo_progress", "coherence"):
            assert len(r.scores[name]) == 4 and all(math.isfinite(x) for x in r.scores[name])
        back = StepRecord.from_dict(json.loads(json.dumps(r.to_dict())))
        assert _same(back, r)
        s = back.step_scores()
        assert s.first == (r.step == 0)
        assert s.get("demo_progress").tolist() == r.scores["demo_progress"]
        assert s.get("coherence").tolist() == r.scores["coherence"]
        # the live choice again from the record
        again = make_selector("wcd-progress").choose(s, back.lam, back.warm, torch.Generator())
        assert again.index == r.chosen
    assert any(r.scores["coherence"] != [0.0] * 4 for r in records[1:])
