"""Privileged hindsight errors by branching the simulator (Oracle-N and selection analysis).

At a decision step, `BranchHindsight` snapshots the environment, executes each candidate's whole
action chunk from that same state, encodes the real key frames each branch produced, compares
them with that candidate's imagined latents, and restores the snapshot. The error of candidate n
is the backward error it would have had if executed: b_n = mean_k MSE(z_hat_{n,k}, E(o^n_k)).
Restoring is bitwise (see `wcd.envs.branching`), so branching never changes the episode: the
executed candidate's hindsight error equals the planner's backward error for it exactly.

Each call also logs how much the branches' *real* outcomes differ (spread of the realized
latent futures, of the action chunks, how far the hand moved in each branch, and which branches
succeeded within the chunk): a score can
rank the imagined videos' accuracy well and still not change what happens when the candidates'
actions barely differ.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from wcd.envs.chunk import execute_key_frames
from wcd.online.audit import frame_errors
from wcd.planner import Decision, HindsightFn, Planner
from wcd.wam.protocol import Candidates, Observation


def _spread(x: Tensor) -> float:
    """Mean over entries of the standard deviation across the first axis ([N, ...] -> scalar);
    0 for a single candidate."""
    if x.shape[0] < 2:
        return 0.0
    return float(x.to(torch.float64).std(dim=0).mean())


class BranchHindsight:
    """The hindsight hook of `Planner.act`: candidates -> [N] hindsight errors (privileged).

    Args:
        env: a `wcd.envs.MetaWorldEnv` at the decision step's state (snapshot/restore, step).
        wam: the backbone (its `encode` is E, its spec gives K and the frame stride).
    """

    def __init__(self, env: Any, wam: Any) -> None:
        self.env = env
        self.wam = wam
        spec = wam.spec
        self.frames = spec.frames_per_chunk
        self.stride = spec.chunk_length // spec.frames_per_chunk
        self.log: list[dict[str, Any]] = []
        """One entry per call: real/imagined/action spreads and per-branch chunk success."""

    def __call__(self, candidates: Candidates) -> Tensor:
        env = self.env
        snap = env.snapshot()
        errors: list[float] = []
        reals: list[Tensor] = []
        succeeded: list[bool] = []
        travel: list[float] = []
        start = env.privileged_obs[:3]  # hand xyz, as in the proprioception
        try:
            for i in range(candidates.n):
                env.restore(snap)
                actions = candidates.actions[i].detach().to(torch.float32).numpy()
                chunk, key_frames, _ = execute_key_frames(env, actions, self.stride, self.frames)
                real = self.wam.encode(key_frames)
                err = frame_errors(candidates.video[i].detach(), real.detach())
                errors.append(float(torch.nanmean(err)))
                reals.append(real.detach())
                succeeded.append(bool(chunk.successes.any()))
                travel.append(float(((chunk.states[-1, :3] - start) ** 2).sum() ** 0.5))
        finally:
            env.restore(snap)
        common = min(r.shape[0] for r in reals)  # branches that ended early have fewer frames
        self.log.append(
            {
                "real_spread": _spread(torch.stack([r[:common] for r in reals])),
                "imagined_spread": _spread(candidates.video[:, :common].detach()),
                "action_spread": _spread(candidates.actions.detach()),
                "chunk_success": succeeded,
                # metres the hand moved over each branch's chunk: does a low hindsight error
                # just mean a candidate that barely moves?
                "hand_travel": travel,
            }
        )
        return torch.tensor(errors, dtype=torch.float64)


class BranchingPlanner(Planner):
    """A `Planner` that passes a default hindsight hook to every `act` (for `run_episode`,
    which calls `act` without one)."""

    hindsight_hook: HindsightFn | None = None

    def act(
        self, observation: Observation | None = None, hindsight: HindsightFn | None = None
    ) -> Decision:
        return super().act(observation, hindsight if hindsight is not None else self.hindsight_hook)
