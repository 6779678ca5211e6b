"""Privileged measurements by branching a simulator: every candidate executed from one state.

- `BranchHindsight`: the privileged hook of `Planner.act` (Oracle-N, Progress-Oracle-N,
  selection analyses). At a decision step it executes each candidate's whole action chunk from
  the same state, encodes the real key frames each branch produced and compares them with that
  candidate's imagined latents, b_n = mean_k MSE(z_hat_{n,k}, E(o^n_k)), and scores the task
  progress the chunk made (`chunk_progress`). Restoring is bitwise (`wcd.envs.MetaWorldEnv.snapshot`),
  so branching never changes the episode: the executed candidate's hindsight error equals the
  planner's backward error for it exactly.
- `branch_prefix`: run Base for a prefix of decision steps, then execute each of N candidates
  from that state and finish every branch with Base, recording whether it succeeded.
- `lookahead_branches`: each candidate's chunk followed by a few Base chunks, and the progress at
  their end (the per-step testbed's look one chunk further).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from wcd.online.audit import frame_errors
from wcd.planner import PrivilegedScores
from wcd.rollout.agents import BaseAgent, chunk_geometry
from wcd.rollout.loop import (
    Agent,
    BranchableEnvironment,
    ChunkOutcome,
    Episode,
    EpisodeRunner,
    execute,
)
from wcd.wam.protocol import Candidates, WorldActionModel

if TYPE_CHECKING:
    from wcd.envs.chunk import ChunkResult


def each_branch(
    env: BranchableEnvironment, actions: Tensor, agent: Agent
) -> Iterator[ChunkOutcome]:
    """Execute each candidate's chunk from the environment's current state, in order.

    Yields each branch's outcome with the environment still in the branch's end state; the
    state before the first branch is restored before each next branch and when the iteration
    ends (or is abandoned).

    Args:
        actions: [N, L, A] the candidates' action chunks.
    """
    snap = env.snapshot()
    try:
        for i in range(actions.shape[0]):
            env.restore(snap)
            chunk_actions = actions[i].detach().to(torch.float32).numpy()
            yield execute(env, chunk_actions, agent)
    finally:
        env.restore(snap)


def chunk_progress(chunk: ChunkResult) -> float:
    """The task progress of an executed chunk, one number that orders chunks by success within
    the chunk first, then by the environment's dense reward at its end: 1[success] + r / (1 + |r|)
    (the reward squashed into (-1, 1), whatever its scale)."""
    return chunks_progress([chunk])


def chunks_progress(chunks: Sequence[ChunkResult]) -> float:
    """`chunk_progress` of consecutive chunks taken as one: success within any of them, then the
    reward at the end of the last."""
    reward = float(chunks[-1].rewards[-1])
    success = any(bool(c.successes.any()) for c in chunks)
    return float(success) + reward / (1.0 + abs(reward))


def _spread(x: Tensor) -> float:
    """Mean over entries of the standard deviation across the first axis ([N, ...] -> scalar);
    0 for a single candidate."""
    if x.shape[0] < 2:
        return 0.0
    return float(x.to(torch.float64).std(dim=0).mean())


class BranchHindsight:
    """The hindsight hook of `Planner.act`: candidates -> [N] hindsight errors (privileged).

    Each call also logs how much the branches' *real* outcomes differ (spread of the realized
    latent futures, of the action chunks, how far the hand moved in each branch, and which
    branches succeeded within the chunk): a score can rank the imagined videos' accuracy well
    and still not change what happens when the candidates' actions barely differ.

    Args:
        env: the episode's environment, at the decision step's state.
        wam: the backbone (its `encode` is E, its spec gives K and the frame stride).
    """

    def __init__(self, env: Any, wam: WorldActionModel) -> None:
        self.env = env
        self.wam = wam
        self._geometry = Agent(*chunk_geometry(wam))
        self.log: list[dict[str, Any]] = []
        """One entry per call: real/imagined/action spreads and per-branch chunk success."""
        self.last_real: list[Tensor] = []
        """The last call's [k, C, H, W] latents of each branch's real key frames."""

    def __call__(self, candidates: Candidates) -> PrivilegedScores:
        errors: list[float] = []
        reals: list[Tensor] = []
        succeeded: list[bool] = []
        travel: list[float] = []
        rewards: list[float] = []
        progress: list[float] = []
        start = self.env.privileged_obs[:3]  # hand xyz, as in the proprioception
        branches = each_branch(self.env, candidates.actions, self._geometry)
        for i, outcome in enumerate(branches):
            real = self.wam.encode(outcome.key_frames).detach()
            errors.append(float(torch.nanmean(frame_errors(candidates.video[i].detach(), real))))
            reals.append(real)
            chunk = outcome.chunk
            succeeded.append(bool(chunk.successes.any()))
            rewards.append(float(chunk.rewards[-1]))
            progress.append(chunk_progress(chunk))
            travel.append(float(((chunk.states[-1, :3] - start) ** 2).sum() ** 0.5))
        self.last_real = reals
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
                "chunk_reward": rewards,
            }
        )
        return PrivilegedScores(
            hindsight=torch.tensor(errors, dtype=torch.float64),
            progress=torch.tensor(progress, dtype=torch.float64),
        )


@dataclass
class BranchResult:
    """The N candidates of one prefix, each executed from the same simulator state."""

    task: str
    scene: str
    seed: int
    prefix: int
    """Decision steps run by the base policy before the branch point."""
    hindsight: list[float]
    """[N] each candidate's imagined chunk against the real key frames it produced (mean MSE)."""
    success: list[bool]
    """[N] whether the episode, finished by the base policy from that branch, succeeded."""
    steps: list[int]
    """[N] environment steps of each finished branch."""
    action_spread: float
    """Mean over action entries of the std across the N candidates' action chunks."""


def finish_branches(
    runner: EpisodeRunner, base: BaseAgent, candidates: Candidates
) -> list[tuple[Episode, Tensor]]:
    """Execute each candidate's chunk from the runner's current state and finish its episode
    with the base policy (`base`, at this decision step); the environment is put back after.

    Returns per candidate (the finished episode, the latents [k, C, H, W] of the real key frames
    its chunk produced).
    """
    env = runner.env
    assert isinstance(env, BranchableEnvironment), (
        "branching needs an environment with snapshot/restore"
    )
    out = []
    snap = env.snapshot()
    try:
        for i in range(candidates.n):
            env.restore(snap)
            agent = base.fork()
            branch = runner.fork(agent, candidates.actions[i].detach().to(torch.float32).numpy())
            branch.step()  # the candidate's chunk, then Base to the end
            assert agent.last_latents is not None
            real = agent.last_latents
            out.append((branch.run(), real))
    finally:
        env.restore(snap)
    return out


def lookahead_branches(
    env: BranchableEnvironment, base: BaseAgent, candidates: Candidates, chunks: int
) -> list[float]:
    """[N] the progress (`chunks_progress`) of each candidate's chunk followed by up to `chunks`
    chunks of the base policy (`base`, at this decision step), executed from the environment's
    current state; a branch stops where its task succeeds or its episode ends. The environment
    is put back after."""
    out = []
    for outcome in each_branch(env, candidates.actions, base):
        agent, executed = base.fork(), [outcome.chunk]
        while len(executed) <= chunks and not (outcome.chunk.done or outcome.chunk.successes.any()):
            agent.observe(outcome)
            outcome = execute(env, agent.act(), agent)
            executed.append(outcome.chunk)
        out.append(chunks_progress(executed))
    return out


def branch_prefix(
    wam: WorldActionModel,
    env: Any,
    seed: int,
    scene: str,
    prefix: int,
    n: int = 8,
    max_steps: int | None = None,
) -> BranchResult | None:
    """Run Base for `prefix` decision steps, then execute each of `n` candidates from the same
    simulator state, measure its hindsight error, and finish every branch with Base (with the
    episode's own noise stream). None if the episode ended before the prefix."""
    base = BaseAgent(wam)
    runner = EpisodeRunner(base, env, seed, scene, max_steps=max_steps)
    for _ in range(prefix):
        runner.step()
        if runner.done:
            return None
    cands = base.candidates(n)
    branches = finish_branches(runner, base, cands)
    hindsight = [
        float(torch.nanmean(frame_errors(cands.video[i], real)))
        for i, (_, real) in enumerate(branches)
    ]
    return BranchResult(
        task=env.task,
        scene=scene,
        seed=int(seed),
        prefix=prefix,
        hindsight=hindsight,
        success=[episode.success for episode, _ in branches],
        steps=[episode.steps for episode, _ in branches],
        action_spread=float(cands.actions.std(dim=0).mean()),
    )
