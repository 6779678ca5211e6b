"""Evaluation sweeps of the paper's experiments, their results store and their analyses.

    from wcd.eval import SweepConfig, run_sweep
    run_sweep(SweepConfig(tasks="mt10", scenes=("hard",), episodes=20, n=(8,)), "runs/mt10-hard",
              workers=2)

Public API: `SweepConfig`, `Group`, `VARIANTS`, `run_sweep`, `ResultsStore`, `GroupRunner`,
and the analyses in `wcd.eval.analysis`. The episodes themselves run through
`wcd.rollout` (its `BranchHindsight` measures Oracle-N's hindsight errors).
"""

from wcd.eval.config import VARIANT_LABELS, VARIANTS, Group, SweepConfig, episode_seed, groups
from wcd.eval.runner import GroupRunner
from wcd.eval.store import ResultsStore
from wcd.eval.sweep import run_sweep

__all__ = [
    "VARIANTS",
    "VARIANT_LABELS",
    "Group",
    "GroupRunner",
    "ResultsStore",
    "SweepConfig",
    "episode_seed",
    "groups",
    "run_sweep",
]
