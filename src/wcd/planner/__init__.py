"""The WCD planner: propose -> score -> select -> execute -> audit -> learn.

    planner = Planner(model, PlannerConfig(n_candidates=8, selector="wcd"))
    planner.reset("drawer-close", seed=0)
    decision = planner.act(Observation(frames=first_frame[None]))
    while not done:
        key_frames = execute(decision.actions)            # the robot or simulator
        record = planner.observe(Observation(frames=key_frames))
        decision = planner.act()

`act` samples N candidates from the frozen backbone, computes the scores the selector needs,
and returns the chosen action chunk with a `StepRecord` of the decision. `observe` takes the K
real key frames observed while the chunk ran, audits the chosen imagination (per-frame backward
error), updates the episode's fusion weight, adds the label to the task's replay buffer, trains
the predictor, and commits the real frames and executed actions to the backbone cache.

Scores beyond the paper's: demonstration progress needs a head trained on demonstrations
(`PlannerConfig.progress_head`, or `progress_head=` here; a selector that reads it is refused at
construction without one), and backward coherence compares each candidate with the last action
executed, which the planner keeps from `observe` to the next `act`.

Seeds: an episode seed fixes everything random in the episode (candidate noise, probes,
exploration, random choices). Candidate n is drawn from its own seed, so the candidates of an
N = 1 run are candidate 0 of every N > 1 run with the same episode seed.

The package: `config` (`PlannerConfig`), `decision` (what a simulator gives the planner and
what the planner returns), `scoring` (which scores a step computes) and `planner` (`Planner`).
"""

from wcd.planner.config import PlannerConfig, progress_head_for, selector_needs
from wcd.planner.decision import (
    Decision,
    HindsightFn,
    PlannerPosition,
    PrivilegedScores,
    privileged_scores,
)
from wcd.planner.planner import Planner
from wcd.record import StepRecord

__all__ = [
    "Decision",
    "HindsightFn",
    "Planner",
    "PlannerConfig",
    "PlannerPosition",
    "PrivilegedScores",
    "StepRecord",
    "privileged_scores",
    "progress_head_for",
    "selector_needs",
]
