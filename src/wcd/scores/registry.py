"""The one registry of candidate scores: what a decision can rate its N candidates by.

A score is a name, a docstring and where its values come from. Most are a function of the
decision's context (`DecisionContext`: the candidates, the last real frame and action, the
task, the progress head) registered here with `@score(...)`; four come from elsewhere in the
planner: ``surprisal`` from the video sampling, ``predictor`` from the task's online predictor,
``hindsight`` and ``progress`` from the privileged hook of a simulator that executed every
candidate. Selectors name the scores they need (`wcd.select`), `StepScores` holds them, the
planner computes those asked for and `StepRecord` records every registered score, all from this
table. Adding a score is one function here, and its test:

    @score("smoothness", "Mean squared change between consecutive actions of each chunk.")
    def _smoothness(ctx: DecisionContext) -> Tensor:
        return ctx.candidates.actions.to(torch.float64).diff(dim=1).pow(2).mean(dim=(1, 2))

Every score is [N] float64 and lower is better, except ``progress``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import torch
from torch import Tensor

from wcd.scores.coherence import backward_coherence
from wcd.scores.consensus import consensus
from wcd.scores.demo_progress import ProgressHead, demo_progress
from wcd.scores.effort import path_effort
from wcd.scores.lookahead import imagine_ahead
from wcd.scores.magnitude import action_magnitude
from wcd.scores.motion import imagined_motion
from wcd.scores.verifier import Verifier, verifier_score
from wcd.wam.protocol import Candidates, WorldActionModel

Score = str
"""A name in `SCORES`."""

Source = Literal["context", "sampling", "predictor", "privileged"]


@dataclass(frozen=True)
class DecisionContext:
    """What a score may read of one decision: its candidates and where the episode stands."""

    candidates: Candidates
    task: str
    last_real: Tensor
    """[C, H, W] the last real latent frame committed."""
    last_action: Tensor | None
    """[A] the last action executed (None at the episode's first decision)."""
    progress_head: ProgressHead | None
    verifier: Verifier | None
    """The learned verifier (`wcd.scores.verifier`), where the planner has one."""
    last_state: Tensor | None
    """[S] the proprioception at the last real frame (None where observations carry none)."""
    effort_eps: float
    """`PlannerConfig.effort_eps`."""
    coherence_actions: int
    """`PlannerConfig.coherence_actions`."""
    model: WorldActionModel | None = None
    """The backbone and the decision's cache, episode seed and step: what the lookahead
    imagines further from (None where a score is computed without them)."""
    cache: Any = None
    seed: int = 0
    step: int = 0
    lookahead_chunks: int = 2
    """`PlannerConfig.lookahead_chunks`."""

    @cached_property
    def ahead(self) -> Tensor:
        """[N, H K, C, H, W] each candidate imagined `lookahead_chunks` chunks ahead, once a
        decision whichever lookahead score asks (`wcd.scores.lookahead`)."""
        if self.model is None:
            raise ValueError("the lookahead needs the backbone and the decision's cache")
        return imagine_ahead(
            self.model, self.cache, self.candidates, self.lookahead_chunks, self.seed, self.step
        )


@dataclass(frozen=True)
class ScoreSpec:
    """One registered score."""

    name: str
    doc: str
    source: Source = "context"
    """context: `compute` of the decision's context; sampling (surprisal), predictor and
    privileged (hindsight, progress): supplied by the planner."""
    compute: Callable[[DecisionContext], Tensor] | None = None
    head: Literal["progress", "verifier"] | None = None
    """The learned head it is computable only with: the demonstration-progress head
    (`PlannerConfig.progress_head`) or the verifier (`PlannerConfig.verifier`)."""
    score_all: bool = True
    """Computed by `PlannerConfig.score_all` wherever it can be (the predictor once warm, the
    privileged ones where a hook is given, those needing a head where there is one)."""
    timed: bool = False
    """Its seconds go into the record's timings under its name."""


SCORES: dict[str, ScoreSpec] = {}
"""Every score by name, in the order records list them."""


def register(spec: ScoreSpec) -> ScoreSpec:
    if spec.name in SCORES:
        raise ValueError(f"a score named {spec.name!r} is already registered")
    SCORES[spec.name] = spec
    return spec


def score(
    name: str,
    doc: str,
    *,
    head: Literal["progress", "verifier"] | None = None,
    score_all: bool = True,
    timed: bool = False,
) -> Callable[[Callable[[DecisionContext], Tensor]], Callable[[DecisionContext], Tensor]]:
    """Register a score computed from the decision's context."""

    def add(fn: Callable[[DecisionContext], Tensor]) -> Callable[[DecisionContext], Tensor]:
        register(ScoreSpec(name, doc, "context", fn, head, score_all, timed))
        return fn

    return add


def privileged_scores() -> frozenset[str]:
    """Scores only a simulator that executed every candidate can give."""
    return frozenset(n for n, s in SCORES.items() if s.source == "privileged")


register(ScoreSpec("surprisal", "Video flow surprisal of each imagined future.", "sampling"))


@score("effort", "Path effort of each candidate's action denoising.", timed=True)
def _effort(ctx: DecisionContext) -> Tensor:
    return path_effort(ctx.candidates.action_trace, ctx.effort_eps)


register(ScoreSpec("predictor", "The online predictor's backward error.", "predictor"))
register(
    ScoreSpec(
        "hindsight",
        "Each imagined chunk against the real frames it produced (privileged).",
        "privileged",
    )
)
register(
    ScoreSpec(
        "progress",
        "Task progress of each candidate's chunk when executed (privileged; higher is better).",
        "privileged",
        score_all=False,
    )
)


@score("magnitude", "Minus each candidate's mean absolute action (`wcd.scores.magnitude`).")
def _magnitude(ctx: DecisionContext) -> Tensor:
    return action_magnitude(ctx.candidates.actions)


@score(
    "demo_progress",
    "Minus the demonstration progress a learned head reads in each candidate's last imagined "
    "frame (`wcd.scores.demo_progress`).",
    head="progress",
    timed=True,
)
def _demo_progress(ctx: DecisionContext) -> Tensor:
    assert ctx.progress_head is not None  # the planner asks only where there is a head
    return demo_progress(ctx.progress_head, ctx.candidates.video, ctx.task)


@score(
    "verifier",
    "Minus the chunk progress a learned verifier, trained on a per-step testbed's simulator "
    "labels, predicts for each candidate (`wcd.scores.verifier`; not reward-free).",
    head="verifier",
    timed=True,
)
def _verifier(ctx: DecisionContext) -> Tensor:
    assert ctx.verifier is not None  # the planner asks only where there is one
    c = ctx.candidates
    return verifier_score(ctx.verifier, c.video, c.actions, ctx.last_real, ctx.last_state, ctx.task)


@score(
    "coherence",
    "How far each candidate's first actions are from the last executed action "
    "(`wcd.scores.coherence`); 0 for all at an episode's first step.",
)
def _coherence(ctx: DecisionContext) -> Tensor:
    return backward_coherence(ctx.candidates.actions, ctx.last_action, ctx.coherence_actions)


@score(
    "motion",
    "Minus how much each candidate imagines the scene to change (`wcd.scores.motion`).",
)
def _motion(ctx: DecisionContext) -> Tensor:
    return imagined_motion(ctx.candidates.video, ctx.last_real)


@score(
    "action_consensus",
    "How far each candidate's actions are from the others' (`wcd.scores.consensus`): the "
    "medoid scores lowest.",
)
def _action_consensus(ctx: DecisionContext) -> Tensor:
    return consensus(ctx.candidates.actions)


@score(
    "latent_consensus",
    "How far each candidate's imagined future is from the others' (`wcd.scores.consensus`).",
)
def _latent_consensus(ctx: DecisionContext) -> Tensor:
    return consensus(ctx.candidates.video)


@score(
    "lookahead_motion",
    "Minus how much each candidate's future moves over lookahead_chunks imagined chunks "
    "(`wcd.scores.lookahead`); costly, so computed only where a selector reads it or "
    "score_lookahead asks.",
    score_all=False,
    timed=True,
)
def _lookahead_motion(ctx: DecisionContext) -> Tensor:
    return imagined_motion(ctx.ahead, ctx.last_real)


@score(
    "lookahead_progress",
    "Minus the demonstration progress of the last frame each candidate's future reaches over "
    "lookahead_chunks imagined chunks; computed only where a selector reads it or "
    "score_lookahead asks.",
    head="progress",
    score_all=False,
    timed=True,
)
def _lookahead_progress(ctx: DecisionContext) -> Tensor:
    assert ctx.progress_head is not None
    return demo_progress(ctx.progress_head, ctx.ahead, ctx.task)


@score(
    "smoothness",
    "Mean squared change between consecutive actions of each candidate's chunk (lower: "
    "smoother), for analysis; no selector reads it yet.",
)
def _smoothness(ctx: DecisionContext) -> Tensor:
    return ctx.candidates.actions.to(torch.float64).diff(dim=1).pow(2).mean(dim=(1, 2))


LOOKAHEAD_SCORES = frozenset({"lookahead_motion", "lookahead_progress"})
"""Scores that imagine ahead (a backbone must declare `WAMSpec.imagines_ahead`)."""


def reads_head(needs: set[str] | frozenset[str], head: str) -> bool:
    """Whether any of the scores `needs` is computable only with the learned `head` (progress
    or verifier)."""
    return any(SCORES[name].head == head for name in needs if name in SCORES)
