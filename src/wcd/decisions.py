"""What the planner is configured with, what it takes from a simulator, and what it returns.

`PlannerConfig` decides how it chooses; `HindsightFn` is the privileged hook (a simulator that
executed every candidate), `PrivilegedScores` what it reports and `privileged_scores` its
checked call; `Decision` is one chosen
chunk; `PlannerPosition` where an episode stands between decisions (`Planner.position`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np
import torch
from torch import Tensor

from wcd.online.predictor import PredictorConfig
from wcd.record import StepRecord
from wcd.scores.surprisal import SurprisalConfig
from wcd.select import SelectorName, make_selector
from wcd.wam.protocol import Candidates


@dataclass
class PrivilegedScores:
    """What a simulator that executed every candidate knows about them."""

    hindsight: Tensor | None = None
    """[N] each candidate's imagined chunk against the real frames it produced (lower: truer)."""
    progress: Tensor | None = None
    """[N] the task progress each candidate's chunk made (higher: more)."""


PredictorUpdate = Literal["inline", "overlapped", "deferred"]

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


@dataclass(frozen=True)
class PlannerConfig:
    """Everything that decides how the planner chooses."""

    n_candidates: int = 8
    """N, candidates sampled per decision step."""
    selector: SelectorName = "wcd"
    """random, action, surprisal, predictor, wcd, magnitude, oracle or oracle-progress (and
    first: Base's own sample with every score computed)."""
    lambda_base: float = 0.5
    """lambda_base, the fusion weight of the video score at the start of each episode."""
    z_eps: float = 1e-6
    """eps_s in the per-step z-score normalization."""
    backward_eps: float = 1e-8
    """eps_b in the fusion-weight update."""
    effort_eps: float = 1e-8
    """eps in the path-effort denominator."""
    exploration: float = 0.0
    """Probability of executing a uniformly random candidate instead of the selector's choice
    (so the buffer is not fed only the predictor's favourites). Off by default."""
    score_all: bool = False
    """Compute every score at every step (for analysis), not only those the selector uses."""
    train_predictor: bool = True
    """Train the online predictor on every audited step. Off: the predictor is neither trained
    nor read (plain best-of-N keeps only the audit); selectors that read it refuse this."""
    predictor_update: PredictorUpdate = "inline"
    """When the predictor trains on a step's label: inline (inside `observe`, the paper's
    order), overlapped (the same trainings in a background thread, overlapped with the next
    decision's sampling: the same results as inline, faster where the backbone's sampling runs
    in large operators, slower where Python's lock is contended), or deferred (after the next
    decision has scored its candidates, in a background thread, overlapped with that chunk's
    execution: each decision uses a predictor one label behind inline's, and waits for
    nothing). docs/latency.md measures all three."""
    seed: int = 0
    """Seeds episodes whose seed is not given to `reset`, and the predictor's initial weights."""
    surprisal: SurprisalConfig = field(default_factory=SurprisalConfig)
    """Video flow surprisal."""
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    """Online predictor and replay buffer."""

    def __post_init__(self) -> None:
        if self.n_candidates < 1:
            raise ValueError(f"n_candidates must be >= 1, got {self.n_candidates}")
        if not 0.0 <= self.exploration <= 1.0:
            raise ValueError(f"exploration must be in [0, 1], got {self.exploration}")
        if not 0.0 <= self.lambda_base <= 1.0:
            raise ValueError(f"lambda_base must be in [0, 1], got {self.lambda_base}")
        if self.predictor_update not in get_args(PredictorUpdate):
            raise ValueError(
                f"predictor_update must be one of {', '.join(get_args(PredictorUpdate))}, "
                f"got {self.predictor_update!r}"
            )
        selector = make_selector(self.selector)  # validates the name
        if not self.train_predictor and ("predictor" in selector.needs(True) or self.score_all):
            raise ValueError(
                f"selector {self.selector!r} (or score_all) reads the online predictor: "
                "it needs train_predictor"
            )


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
