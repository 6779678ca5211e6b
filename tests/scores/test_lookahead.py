"""Imagined lookahead on the reference TinyWAM: each candidate's future imagined further."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from tests.conftest import mixture_backbone
from wcd.planner import Planner, PlannerConfig
from wcd.scores.lookahead import imagine_ahead
from wcd.scores.motion import imagined_motion
from wcd.wam import Observation
from wcd.wam.protocol import CacheStacking
from wcd.wam.tiny import REFERENCE_DIR

pytestmark = pytest.mark.skipif(
    not (REFERENCE_DIR / "model.safetensors").exists(), reason="needs the reference TinyWAM"
)


class OneByOne:
    """The reference TinyWAM without `stack_caches`: the lookahead imagines branch by branch."""

    def __init__(self, wam) -> None:
        self._wam = wam

    def __getattr__(self, name):
        if name == "stack_caches":
            raise AttributeError(name)
        return getattr(self._wam, name)


def first_decision(wam, config: PlannerConfig):
    """The planner of `config` and its first decision on drawer-close, episode seed 3, from one
    fixed random frame."""
    planner = Planner(wam, config)
    planner.reset("drawer-close", seed=3)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (1, *wam.spec.frame_shape), dtype=np.uint8)
    return planner, planner.act(Observation(frames=frame, state=np.zeros((1, 4), np.float32)))


@pytest.fixture(scope="module")
def decision():
    from wcd.wam.tiny import load_model

    torch.set_num_threads(1)
    wam = load_model()
    planner, d = first_decision(wam, PlannerConfig(n_candidates=4, selector="lookahead-motion"))
    return wam, planner, d


def test_the_batched_lookahead_is_the_one_by_one_lookahead(decision) -> None:
    wam, planner, d = decision
    assert isinstance(wam, CacheStacking) and not isinstance(OneByOne(wam), CacheStacking)
    for chunks in (1, 2, 3):
        batched = imagine_ahead(wam, planner.cache, d.candidates, chunks, 3, 0)
        alone = imagine_ahead(OneByOne(wam), planner.cache, d.candidates, chunks, 3, 0)
        k = wam.spec.frames_per_chunk
        assert batched.shape == (4, chunks * k, *wam.spec.latent_shape[1:])
        assert torch.allclose(batched, alone, atol=1e-4)
        # the horizon starts with each candidate's own imagined chunk
        assert torch.equal(batched[:, :k], d.candidates.video.to(batched.dtype))
    # the futures imagined further differ by candidate, and by horizon
    two = imagine_ahead(wam, planner.cache, d.candidates, 2, 3, 0)
    assert not torch.allclose(two[0, k:], two[1, k:])


def test_the_lookahead_motion_rule_scores_the_whole_horizon(decision) -> None:
    wam, planner, d = decision
    ahead = imagine_ahead(wam, planner.cache, d.candidates, 2, 3, 0)
    expected = imagined_motion(ahead, planner.last_real)
    assert d.record.scores["lookahead_motion"] == pytest.approx(expected.tolist(), rel=1e-5)
    assert d.record.chosen == int(torch.argmin(expected))
    assert d.record.scores["lookahead_motion"] != d.record.scores["motion"]


def test_score_lookahead_records_the_lookahead_beside_every_other_score(decision) -> None:
    wam, _, looked = decision
    every = PlannerConfig(n_candidates=4, selector="first", score_all=True)
    _, plain = first_decision(wam, every)
    assert plain.record.scores.get("lookahead_motion") is None  # costly: not in score_all alone
    _, d = first_decision(wam, dataclasses.replace(every, score_lookahead=True))
    # the same candidates as the lookahead-motion planner's, so the same scores
    assert d.record.scores["lookahead_motion"] == pytest.approx(
        looked.record.scores["lookahead_motion"], rel=1e-5
    )
    assert d.record.scores["motion"] == pytest.approx(plain.record.scores["motion"])
    assert d.record.chosen == 0  # recording them does not change the selector
    _, alone = first_decision(wam, PlannerConfig(n_candidates=4, score_lookahead=True))
    assert alone.record.scores["lookahead_motion"] == d.record.scores["lookahead_motion"]
    assert alone.record.scores.get("motion") is None  # wcd's own scores and the lookahead's only


def test_a_backbone_that_does_not_imagine_ahead_is_refused() -> None:
    with pytest.raises(ValueError, match="does not declare imagines_ahead"):
        Planner(mixture_backbone(steps=4), PlannerConfig(score_lookahead=True))
    with pytest.raises(ValueError, match="does not declare imagines_ahead"):
        Planner(mixture_backbone(steps=4), PlannerConfig(selector="lookahead-motion"))
    with pytest.raises(ValueError, match="needs a demonstration-progress head"):
        Planner(mixture_backbone(steps=4), PlannerConfig(selector="lookahead"))
