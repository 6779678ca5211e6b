"""Which registered scores a decision computes, and computing those of its context.

The planner asks for what its selector needs, plus, with `PlannerConfig.score_all`, every
score it can give at the step (`computable`): the predictor's once it is warm, the privileged
ones where a simulator's hook is given, a learned head's where the planner holds that head; the
costly lookahead ones only with `PlannerConfig.score_lookahead`.
`compute_context_scores` fills in those computed from the `DecisionContext`, timing the costly
ones; `compute_privileged_scores` those a simulator's hook gives.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

from wcd.planner.decision import HindsightFn, privileged_scores
from wcd.scores.registry import LOOKAHEAD_SCORES, SCORES, DecisionContext, Score
from wcd.select import PRIVILEGED_SCORES, StepScores
from wcd.wam.protocol import Candidates


def computable(
    heads: Mapping[str, object | None], warm: bool, hook: bool, every: bool, lookahead: bool
) -> set[Score]:
    """The scores computed at a step beside the selector's: with `every`
    (`PlannerConfig.score_all`) every registered one it can, with `lookahead`
    (`PlannerConfig.score_lookahead`) the costly lookahead ones, given the learned `heads` the
    planner holds (name -> head or None), the phase and whether a hook is given."""
    out: set[Score] = set()
    if not (every or lookahead):  # the usual decision: the selector's scores only
        return out
    for name, spec in SCORES.items():
        wanted = (every and spec.score_all) or (lookahead and name in LOOKAHEAD_SCORES)
        if not wanted or (spec.head is not None and heads.get(spec.head) is None):
            continue
        if (spec.source == "predictor" and not warm) or (spec.source == "privileged" and not hook):
            continue
        out.add(name)
    return out


def compute_context_scores(
    context: DecisionContext, scores: StepScores, needs: set[Score], timings: dict[str, float]
) -> None:
    """Set every score of `needs` that is a function of the context; the timed ones' seconds go
    into `timings` under their names."""
    for name, spec in SCORES.items():
        if name in needs and spec.compute is not None:
            t0 = time.perf_counter()
            scores.set(name, spec.compute(context))
            if spec.timed:
                timings[name] = time.perf_counter() - t0


def compute_privileged_scores(
    hook: HindsightFn,
    candidates: Candidates,
    scores: StepScores,
    needs: set[Score],
    timings: dict[str, float],
) -> None:
    """Set the privileged scores the simulator's `hook` gives for the step's candidates;
    ValueError where it gives none of one that `needs` asks for."""
    t0 = time.perf_counter()
    out = privileged_scores(hook, candidates, scores.n)
    for name, value in (("hindsight", out.hindsight), ("progress", out.progress)):
        if value is not None:
            scores.set(name, value)
    missing = sorted(n for n in needs & PRIVILEGED_SCORES if scores.find(n) is None)
    if missing:
        raise ValueError(f"the hindsight hook gave no {', '.join(missing)} scores")
    timings["hindsight"] = time.perf_counter() - t0
