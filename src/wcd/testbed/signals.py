"""Candidate scores computed from a testbed state's stored latents (lower is better).

Each signal maps a `State` to [N] scores. Reward-free signals use only what a robot has at
decision time (the imagined latents, the actions, the last real frame, heads trained on
demonstrations); privileged ones use the branches' real outcomes and are diagnostics, never
selectors.

The reward-free scores that are functions of the stored candidates alone (action magnitude,
imagined motion) are selectors: `State.record` fills them in where a recording predates them.
The demonstration progress needs a head, so it is not in `SIGNALS`: `add_demo_progress` writes
it into a state's record, where the selectors demo-progress and wcd-progress read it as they
read it live; `add_verifier` does the same for a learned verifier (read by the verifier
selector; it needs the proprioception that testbeds record since the per-step testbed). Backward coherence cannot be computed here: a state stores its own candidates'
actions but not the chunk executed before it (the live planner records the score, so testbeds
built since it exists hold it in their records).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from wcd.scores.demo_progress import ProgressHead, demo_progress
from wcd.scores.verifier import Verifier, verifier_score
from wcd.testbed.store import State

Signal = Callable[[State], np.ndarray]


def real_motion(state: State) -> np.ndarray:
    """(privileged) Minus how much each branch's real latents changed over its chunk."""
    real = state.array("real")
    first = np.broadcast_to(state.array("last_real"), real[:, :1].shape)
    steps = np.diff(np.concatenate([first, real], axis=1), axis=1)
    return -np.nanmean(steps**2, axis=(1, 2, 3, 4))


def motion_normalized_hindsight(state: State) -> np.ndarray:
    """(privileged) The hindsight error relative to how much the real scene changed, so that a
    candidate cannot win by predicting stillness."""
    h = np.asarray(state.line["record"]["scores"]["hindsight"], dtype=np.float64)
    return h / (-real_motion(state) + 1e-8)


def moving_hindsight(state: State, quantile: float = 0.75) -> np.ndarray:
    """(privileged) The hindsight error over the latent cells that really changed most (the top
    quarter of |real - last real| over each branch's whole chunk, its key frames pooled), so
    that the static background, which every candidate predicts alike, does not dominate it."""
    video, real = state.array("video"), state.array("real")
    change = np.abs(real - state.array("last_real")).reshape(len(video), -1)
    ended = ~np.isfinite(change).any(axis=1)
    if np.isfinite(change).all():  # every branch ran its whole chunk: the fast quantile
        cut = np.quantile(change, quantile, axis=1)
    else:
        with np.errstate(invalid="ignore"):
            cut = np.nanquantile(np.where(ended[:, None], 0.0, change), quantile, axis=1)
    moving = np.isfinite(change) & (change >= cut[:, None])
    error = ((video - real).reshape(len(video), -1) ** 2) * moving
    out = np.where(moving, error, 0.0).sum(axis=1) / np.maximum(moving.sum(axis=1), 1)
    return np.where(ended, np.nan, out)


def demo_progress_signal(state: State, head: ProgressHead) -> np.ndarray:
    """[N] minus the head's demonstration progress of each candidate's last imagined frame
    (`wcd.scores.demo_progress`), for the state's task."""
    video = torch.as_tensor(state.array("video"))
    return demo_progress(head, video, state.line["task"]).numpy()


def add_demo_progress(state: State, head: ProgressHead) -> None:
    """Put the head's score into the state's record (its `demo_progress`), replacing any."""
    state.record.scores["demo_progress"] = demo_progress_signal(state, head).tolist()


def add_verifier(state: State, verifier: Verifier) -> None:
    """Put the verifier's score into the state's record (its `verifier`), replacing any."""
    proprio = torch.as_tensor(state.array("state")) if state.has("state") else None
    score = verifier_score(
        verifier,
        torch.as_tensor(state.array("video")),
        torch.as_tensor(state.array("actions")),
        torch.as_tensor(state.array("last_real")),
        proprio,
        state.line["task"],
    )
    state.record.scores["verifier"] = score.tolist()


SIGNALS: dict[str, tuple[Signal, bool]] = {
    "real_motion": (real_motion, True),
    "motion_normalized_hindsight": (motion_normalized_hindsight, True),
    "moving_hindsight": (moving_hindsight, True),
}
"""name -> (signal, privileged)."""
