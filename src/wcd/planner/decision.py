"""What the planner takes from a simulator and what it returns.

`HindsightFn` is the privileged hook (a simulator that executed every candidate),
`PrivilegedScores` what it reports and `privileged_scores` its checked call; `Decision` is one
chosen chunk; `PlannerPosition` where an episode stands between decisions (`Planner.position`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from wcd.record import StepRecord
from wcd.scores.features import Features
from wcd.wam.protocol import Candidates


@dataclass
class PrivilegedScores:
    """What a simulator that executed every candidate knows about them."""

    hindsight: Tensor | None = None
    """[N] each candidate's imagined chunk against the real frames it produced (lower: truer)."""
    progress: Tensor | None = None
    """[N] the task progress each candidate's chunk made (higher: more)."""


HindsightFn = Callable[[Candidates], "Tensor | PrivilegedScores"]
"""Privileged hook, e.g. by branching a simulator: every candidate's hindsight error ([N]), or
`PrivilegedScores` with the progress too."""


def _per_candidate(x: Tensor | None, n: int, what: str) -> Tensor | None:
    """A hook's [N] scores as float64, checked against the number of candidates."""
    if x is None:
        return None
    x = torch.as_tensor(x, dtype=torch.float64).flatten()
    if x.numel() != n:
        raise ValueError(f"the hindsight hook returned {x.numel()} {what} for {n} candidates")
    return x


def privileged_scores(hook: HindsightFn, candidates: Candidates, n: int) -> PrivilegedScores:
    """Call the privileged hook on the step's `n` candidates: its scores as [n] float64."""
    out = hook(candidates)
    if not isinstance(out, PrivilegedScores):
        out = PrivilegedScores(hindsight=torch.as_tensor(out))
    return PrivilegedScores(
        hindsight=_per_candidate(out.hindsight, n, "hindsight errors"),
        progress=_per_candidate(out.progress, n, "progress values"),
    )


@dataclass
class PendingDecision:
    """A decision waiting for its real outcome (`Planner.observe`)."""

    record: StepRecord
    candidates: Candidates
    features: Features


@dataclass(frozen=True)
class PlannerPosition:
    """A planner's episode position between decisions (see `Planner.position`)."""

    cache: Any
    last_real: Tensor | None
    generator: Tensor
    """The selection stream's generator state."""
    step: int


@dataclass
class Decision:
    """The chosen action chunk and how it was chosen."""

    actions: np.ndarray
    """[L, A] the action chunk to execute."""
    record: StepRecord
    candidates: Candidates
    """All N candidates (imagined latents, actions, traces) for inspection or logging."""
