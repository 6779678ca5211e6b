"""Selectors: which of the N candidates to execute, given the step's scores.

The paper's ablation (Table 4) plus the privileged upper bound:

| selector    | video score                          | action score | online predictor |
|-------------|--------------------------------------|--------------|------------------|
| random      | -                                    | -            | -                |
| action      | -                                    | path effort  | -                |
| surprisal   | flow surprisal                       | -            | -                |
| predictor   | predictor (random before warm-up)    | -            | yes              |
| wcd         | surprisal -> predictor after warm-up | path effort  | yes              |
| oracle      | hindsight error from the simulator (privileged: branch and execute all) |
| magnitude   | -                                    | largest mean absolute action | - |
| oracle-progress | task progress from the simulator: success within the chunk, else the reward at its end (privileged) |

Each selector says which scores it needs at a step (`needs`), so the planner computes only those:
after warm-up, WCD no longer asks for surprisal and the divergence replay is skipped.

`SELECTORS` is the one registry of selectors: name -> class, each class carrying its table label
and whether it is privileged. The evaluation's variants (`wcd.eval.config.VARIANTS`) are derived
from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import torch
from torch import Tensor

from wcd.scores.normalize import argmin_choice, fuse, zscore

SelectorName = Literal[
    "random",
    "action",
    "surprisal",
    "predictor",
    "wcd",
    "oracle",
    "oracle-progress",
    "first",
    "magnitude",
]
Score = Literal["surprisal", "effort", "predictor", "hindsight", "progress", "magnitude"]
PRIVILEGED_SCORES: frozenset[Score] = frozenset({"hindsight", "progress"})
"""Scores only a simulator that executed every candidate can give (`wcd.planner.HindsightFn`)."""


@dataclass
class StepScores:
    """Raw scores of the N candidates of one step, [N] each; None if not computed. Lower is
    better for all but `progress`."""

    n: int
    surprisal: Tensor | None = None
    effort: Tensor | None = None
    predictor: Tensor | None = None
    hindsight: Tensor | None = None
    progress: Tensor | None = None
    """Task progress each candidate's chunk made when executed (higher is better)."""
    magnitude: Tensor | None = None
    """Minus each candidate's mean absolute action (`wcd.scores.magnitude`)."""

    def get(self, name: Score) -> Tensor:
        value = getattr(self, name)
        if value is None:
            raise ValueError(f"the selector needs the {name} score, which was not computed")
        return value


@dataclass
class Choice:
    """A selector's decision."""

    index: int
    """The chosen candidate."""
    fused: Tensor | None = None
    """[N] the fused score c_n the choice minimized, where one exists."""
    video_score: str | None = None
    """Which score stood for the video side (surprisal or predictor), if any."""


class Selector:
    """Base class: `needs` the scores for this step, then `choose`."""

    name: ClassVar[str]
    label: ClassVar[str]
    """How tables and figures name the selector."""
    privileged: ClassVar[bool] = False
    """Whether it needs the hindsight errors of every candidate, i.e. a simulator that can be
    branched to execute them all; no deployable robot has them."""
    variant: ClassVar[bool] = True
    """Whether the evaluation runs it as a variant of its own."""

    def needs(self, warm: bool) -> set[Score]:
        raise NotImplementedError

    def uniform(self, warm: bool) -> bool:
        """Whether the choice at this phase is a uniform draw from the generator that ignores
        every score: a step's recorded scores do not determine it, only its expectation."""
        return False

    def choose(
        self,
        scores: StepScores,
        lam: float,
        warm: bool,
        generator: torch.Generator,
        z_eps: float = 1e-6,
    ) -> Choice:
        raise NotImplementedError


def _random(n: int, generator: torch.Generator) -> int:
    return int(torch.randint(0, n, (1,), generator=generator).item())


def _argmin_of(scores: StepScores, name: Score, z_eps: float) -> Choice:
    z = zscore(scores.get(name), z_eps, name)
    return Choice(
        index=argmin_choice(z),
        fused=z,
        video_score=name if name in ("surprisal", "predictor") else None,
    )


class RandomN(Selector):
    """Uniformly random among the N candidates (with N = 1: the base policy)."""

    name = "random"
    label = "Random-N"

    def needs(self, warm: bool) -> set[Score]:
        return set()

    def uniform(self, warm: bool) -> bool:
        return True

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        return Choice(index=_random(scores.n, generator))


class _LowestScore(Selector):
    """Lowest value of one score (z-scored within the step), at every phase."""

    score: ClassVar[Score]

    def needs(self, warm):
        return {self.score}

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        return _argmin_of(scores, self.score, z_eps)


class ActionOnly(_LowestScore):
    """Lowest action path effort."""

    name = "action"
    label = "Action-only"
    score = "effort"


class SurprisalOnly(_LowestScore):
    """Lowest video flow surprisal, throughout (no warm-up switch)."""

    name = "surprisal"
    label = "Surprisal-only"
    score = "surprisal"


class Magnitude(_LowestScore):
    """Largest mean absolute action: the candidate that acts most decisively (reward-free)."""

    name = "magnitude"
    label = "Action-magnitude"
    score = "magnitude"


class PredictorOnly(Selector):
    """Lowest predicted backward error once warm; uniformly random before (no labels yet)."""

    name = "predictor"
    label = "Predictor-only"

    def needs(self, warm):
        return {"predictor"} if warm else set()

    def uniform(self, warm):
        return not warm

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        if not warm:
            return Choice(index=_random(scores.n, generator))
        return _argmin_of(scores, "predictor", z_eps)


class WCD(Selector):
    """c_n = lambda z(video)_n + (1 - lambda) z(effort)_n; video = surprisal, predictor once warm."""

    name = "wcd"
    label = "WCD"

    def needs(self, warm):
        return {"effort", "predictor" if warm else "surprisal"}

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        video_name: Score = "predictor" if warm else "surprisal"
        video = zscore(scores.get(video_name), z_eps, video_name)
        action = zscore(scores.get("effort"), z_eps, "effort")
        fused = fuse(video, action, lam)
        return Choice(index=argmin_choice(fused), fused=fused, video_score=video_name)


def _finite_argmin(x: Tensor) -> Choice:
    """The lowest finite value (non-finite ones rank last); `fused` is the ranking."""
    x = torch.as_tensor(x, dtype=torch.float64)
    worst = torch.full_like(x, float(torch.finfo(x.dtype).max))
    ranked = torch.where(torch.isfinite(x), x, worst)
    return Choice(index=argmin_choice(ranked), fused=ranked)


class _SimulatorScore(Selector):
    """The best finite value of a score that only a simulator which executed every candidate
    can supply (privileged); `fused` is that score, signed so that lower is better."""

    privileged = True
    score: ClassVar[Score]
    higher_is_better: ClassVar[bool] = False

    def needs(self, warm):
        return {self.score}

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        x = torch.as_tensor(scores.get(self.score), dtype=torch.float64)
        lower_better = -x if self.higher_is_better else x
        return Choice(index=_finite_argmin(lower_better).index, fused=lower_better)


class OracleN(_SimulatorScore):
    """Lowest hindsight error: the candidate whose imagination comes truest."""

    name = "oracle"
    label = "Oracle-N"
    score = "hindsight"


class First(Selector):
    """Always candidate 0, the base policy's own sample, while every score is still computed:
    the base policy's episodes, scored (the testbed's decision states). Not an evaluation
    variant: its outcomes are Base's."""

    name = "first"
    label = "First (Base's sample)"
    variant = False

    def needs(self, warm):
        return set()

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        return Choice(index=0)


class ProgressOracle(_SimulatorScore):
    """Most task progress: a candidate whose chunk reaches success first, then the highest
    reward at the chunk's end. Greedy over one chunk, so a lower bound of what best-of-N could
    gain."""

    name = "oracle-progress"
    label = "Progress-Oracle-N"
    score = "progress"
    higher_is_better = True


SELECTORS: dict[str, type[Selector]] = {
    cls.name: cls
    for cls in (
        RandomN,
        ActionOnly,
        SurprisalOnly,
        PredictorOnly,
        WCD,
        OracleN,
        ProgressOracle,
        First,
        Magnitude,
    )
}
"""Every selector by name, in the paper's order (the order of the evaluation's variants)."""


def make_selector(name: str) -> Selector:
    """The selector registered under `name` (see SELECTORS)."""
    try:
        return SELECTORS[name]()
    except KeyError:
        raise ValueError(f"unknown selector {name!r}; choose one of {sorted(SELECTORS)}") from None
