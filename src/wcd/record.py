"""The record of one decision step: what the planner logs, and the selectors' input back from it.

    line = json.dumps(record.to_dict())            # one line of a sweep's episodes.jsonl
    record = StepRecord.from_dict(json.loads(line))
    choice = make_selector("wcd").choose(record.step_scores(), record.lam, record.warm, generator)

The recorded scores are the float64 values of the scores the live selector saw, so a
deterministic selector given `step_scores()` picks what it picked live.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

from wcd.scores.registry import SCORES
from wcd.select import StepScores


@dataclass
class StepRecord:
    """What happened at one decision step, ready for a JSON line."""

    step: int
    n: int
    selector: str
    phase: str
    """pre-warm (video score = surprisal) or post-warm (video score = predictor)."""
    lam: float
    chosen: int
    explored: bool
    scores: dict[str, list[float] | None]
    """Raw scores per candidate: every registered score (`wcd.scores.registry.SCORES`, None where
    it was not computed), surprisal_stderr and fused (records written before a score existed
    lack its key)."""
    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    """Seconds spent per phase of the step (left out of lines compared across runs)."""
    frame_errors: list[float] | None = None
    """After `observe`: per-frame backward errors e_1..e_K of the executed candidate."""
    backward_error: float | None = None
    """After `observe`: b_m."""
    all_frame_errors: list[list[float]] | None = None
    """After `observe`: every candidate's imagined future against the realized one [N][K]."""
    train_loss: float | None = None
    """After `observe`: the predictor's last training loss."""
    next_lam: float | None = None
    """After `observe`: lambda for the next step."""

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StepRecord:
        """The record of `to_dict` (or of its JSON line); keys that are not fields, such as the
        sweep's "branch" log, are ignored. Lists and dicts are copied, not shared with `d`."""
        fields = dataclasses.fields(cls)
        required = [f.name for f in fields if _required(f)]
        missing = [name for name in required if name not in d]
        if missing:
            raise ValueError(f"a step record needs {', '.join(missing)}; got {sorted(d)}")
        values = {f.name: d[f.name] for f in fields if f.name in d}
        values["scores"] = {k: _copy(v) for k, v in values["scores"].items()}
        values["timings"] = dict(values.get("timings", {}))
        for name in ("frame_errors", "all_frame_errors"):
            if name in values:
                values[name] = _copy(values[name])
        return cls(**values)

    @property
    def warm(self) -> bool:
        """Whether the task's predictor was warm at this step (the selectors' `warm`)."""
        return self.phase == "post-warm"

    def step_scores(self) -> StepScores:
        """The recorded selector inputs as the selectors take them: [N] float64 tensors, None
        where a score was not computed; `first` at the episode's first step."""
        tensors: dict[str, torch.Tensor | None] = {}
        for name in SCORES:  # the selector inputs (the others, stderr and fused, are outputs)
            values = self.scores.get(name)
            tensors[name] = None if values is None else _finite_or_nan(values)
        return StepScores(n=self.n, first=self.step == 0, **tensors)


def _finite_or_nan(values: list[Any]) -> torch.Tensor:
    """[N] float64; None entries (a non-finite score, which strict JSON writes as null) are NaN,
    which the selectors rank last, as they did when the score was computed."""
    return torch.tensor([math.nan if v is None else v for v in values], dtype=torch.float64)


def _required(f: dataclasses.Field[Any]) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def _copy(x: Any) -> Any:
    """A list of floats or of lists of floats, copied (None stays None)."""
    if isinstance(x, list):
        return [_copy(v) for v in x]
    return x
