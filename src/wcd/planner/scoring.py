"""Which registered scores a decision computes, and computing those of its context.

The planner asks for what its selector needs, plus, with `PlannerConfig.score_all`, every
score it can give at the step (`computable`): the predictor's once it is warm, the privileged
ones where a simulator's hook is given, a learned head's where the planner holds that head.
`compute_context_scores` fills in those computed from the `DecisionContext`, timing the costly
ones.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

from wcd.scores.registry import SCORES, DecisionContext, Score
from wcd.select import StepScores


def computable(heads: Mapping[str, object | None], warm: bool, hook: bool) -> set[Score]:
    """The scores `score_all` computes at a step: every registered one it can, given the learned
    `heads` the planner holds (name -> head or None), the phase and whether a hook is given."""
    out = set()
    for name, spec in SCORES.items():
        if not spec.score_all or (spec.head is not None and heads.get(spec.head) is None):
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
