"""The loop of one episode, written once: reset, act, execute the chunk, observe, repeat.

    episode = run_episode(PlannerAgent(planner), env, seed=0, scene="hard")
    episode.success, episode.steps

An `Agent` is the policy side (an in-process planner, a policy server behind a client, the
backbone's base policy); an `Environment` is anything that resets to a seeded episode and
executes an action chunk (the Meta-World environment, a robot driver). One decision executes a
whole action chunk; the real key frames handed back to the agent are those observed after
actions stride - 1, 2 stride - 1, ... of the chunk (the frames the imagined latent frames stand
for, `wcd_client.keyframes`). If the episode ends inside a chunk, the key frames that exist are
passed, or the last observed frame when none does. Only the key frames and the last frame are
rendered: rendering is most of a simulator step's cost.

The loop needs neither torch nor a simulator: the robot side (`wcd_client.runtime`) and wcd's
in-process planner (`wcd.rollout`, which re-exports these names) run this same loop.
`ChunkResult` is what an environment returns for one chunk; wcd's Meta-World environment builds
it with `wcd.envs.chunk.execute_chunk`, and a robot driver builds it from what its robot saw.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from wcd_client.keyframes import check_per_latent, key_frame_indices


@dataclass
class ChunkResult:
    """The outcome of executing up to K actions; n = how many ran before the episode ended."""

    frames: np.ndarray
    """uint8 [m, H, W, 3]: the rendered frames, frame j observed after action `frame_steps[j]`
    (m = n when every step was rendered; [n, 0, 0, 3] without images)."""
    states: np.ndarray
    """float32 [n, 4]: proprioception after each action."""
    rewards: np.ndarray
    """float64 [n]."""
    successes: np.ndarray
    """bool [n]: ``info['is_success']`` after each action."""
    terminated: bool
    """The episode ended on success."""
    truncated: bool
    """The episode ran out of its step budget."""
    infos: list[dict[str, Any]] = field(default_factory=list)
    """The step infos."""
    frame_steps: np.ndarray | None = None
    """int [m]: the action index each frame follows (None: every action, frame i after action i)."""

    @property
    def n(self) -> int:
        """Number of actions executed."""
        return len(self.rewards)

    @property
    def done(self) -> bool:
        """Whether the episode is over."""
        return self.terminated or self.truncated

    def frames_after(self, steps: Sequence[int]) -> np.ndarray:
        """The frames observed after the actions `steps`, uint8 [len(steps), H, W, 3].

        Raises KeyError for a step that was not rendered (see `Environment.step_chunk`'s `render_at`).
        """
        if self.frame_steps is None:
            return self.frames[list(steps)]
        where = {int(s): j for j, s in enumerate(self.frame_steps)}
        missing = [int(s) for s in steps if int(s) not in where]
        if missing:
            raise KeyError(f"no frame was rendered after actions {missing} of this chunk")
        return self.frames[[where[int(s)] for s in steps]]


class Environment(Protocol):
    """What an episode needs from the world. wcd's `wcd.envs.MetaWorldEnv` implements it."""

    task: str
    """The task name (the default instruction sent to the agent)."""

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """A seeded episode; the observation holds "image" uint8 [H, W, 3] and "state" [S]."""
        ...

    def step_chunk(
        self, actions: np.ndarray, render_at: Collection[int] | None = None
    ) -> ChunkResult:
        """Execute actions [L, A] until the chunk or the episode ends; render at least after
        the actions `render_at` and the last one executed."""
        ...


@runtime_checkable
class BranchableEnvironment(Environment, Protocol):
    """An environment whose whole state can be copied and put back (a simulator, not a robot):
    what wcd's privileged branching hooks need (`wcd.envs.MetaWorldEnv.snapshot`)."""

    def snapshot(self) -> Any:
        """A copy of the environment's full state."""
        ...

    def restore(self, snapshot: Any) -> dict[str, np.ndarray]:
        """Return to `snapshot`; replaying the same actions then gives the same outcomes."""
        ...


class Agent:
    """The policy side of an episode. Subclasses implement `start`, `observe` and `act`.

    Args:
        stride: control steps per imagined latent frame (chunk_length / frames_per_chunk).
        frames: K, key frames per chunk.
        per_latent: real frames each latent frame stands for (the backbone's
            `frames_per_latent`; 1 for most, LingBot-VA's 4), the frames up to each key frame.
    """

    whole_chunks = False
    """Whether chunks run whole past the episode's step budget (a client that cannot cut a
    chunk short); otherwise the last chunk is cut to the budget."""

    reads_trailing = False
    """Whether `observe` honours `ChunkOutcome.trailing` (an audit of the last key frames)."""

    def __init__(self, stride: int, frames: int, per_latent: int = 1) -> None:
        if stride < 1 or frames < 1:
            raise ValueError(f"stride and frames must be >= 1, got {stride} and {frames}")
        check_per_latent(per_latent, stride)
        self.stride = stride
        self.frames = frames
        self.per_latent = per_latent

    def start(self, task: str, seed: int, image: np.ndarray, state: np.ndarray) -> np.ndarray:
        """Begin an episode of `task` from its first observation (image uint8 [H, W, 3], state
        [S]); returns the first action chunk [L, A]."""
        raise NotImplementedError

    def observe(self, outcome: ChunkOutcome) -> None:
        """What the last chunk did (its key frames, their states, the actions executed)."""
        raise NotImplementedError

    def act(self) -> np.ndarray:
        """The next action chunk [L, A]."""
        raise NotImplementedError

    def finish(self) -> None:
        """The episode is over (after the last `observe`); nothing by default."""

    def key_frames(self, n: int) -> list[int]:
        """Indices of the key frames among the n frames observed along an executed chunk."""
        return key_frame_indices(n, self.stride, self.frames, self.per_latent)


@dataclass(frozen=True)
class ChunkOutcome:
    """What one executed action chunk produced, as an agent is told it."""

    chunk: ChunkResult
    """Everything the environment returned (states, rewards, successes, rendered frames)."""
    key_frames: np.ndarray
    """uint8 [k, H, W, 3] the key frames; k is below K when the episode ended early."""
    key_states: np.ndarray
    """[k, S] the proprioception at the key frames."""
    executed: np.ndarray
    """[n, A] the actions executed (fewer than the chunk's when the episode ended inside it)."""
    trailing: bool = False
    """The key frames are the chunk's last ones, not its first: the frames before them were
    not observed (a host that ran the whole chunk and then reported what it saw)."""


def execute(env: Environment, actions: np.ndarray, agent: Agent) -> ChunkOutcome:
    """Execute `actions` [L, A] rendering only the agent's key frames and the last frame."""
    chunk = env.step_chunk(actions, render_at=agent.key_frames(len(actions)))
    idx = agent.key_frames(chunk.n)
    return ChunkOutcome(chunk, chunk.frames_after(idx), chunk.states[idx], actions[: chunk.n])


@dataclass
class Episode:
    """The outcome of one episode."""

    task: str
    scene: str
    seed: int
    success: bool = False
    steps: int = 0
    """Environment steps executed."""
    chunks: int = 0
    """Action chunks executed (decision steps)."""
    last_reward: float | None = None
    """The environment's reward after the last action executed."""
    seconds: float = 0.0


class EpisodeRunner:
    """One episode in progress, chunk by chunk (for code that must stop between chunks, such
    as branching at a prefix); `run_episode` runs it to the end.

    Args:
        agent: the policy side.
        env: the environment.
        seed: the episode seed of the environment (the agent is told it too).
        scene: passed as ``env.reset(options={"scene": scene})``.
        task: the task sent to the agent (default: ``env.task``).
        max_steps: stop after this many environment steps (default: the environment's budget).
    """

    def __init__(
        self,
        agent: Agent,
        env: Environment,
        seed: int,
        scene: str = "easy",
        *,
        task: str | None = None,
        max_steps: int | None = None,
    ) -> None:
        if max_steps is not None and max_steps < 1:  # it would run 1-step episodes silently
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        self.agent, self.env, self.max_steps = agent, env, max_steps
        self._t0 = time.perf_counter()
        obs, _ = env.reset(seed=int(seed), options={"scene": scene})
        self.episode = Episode(task=task or env.task, scene=scene, seed=int(seed))
        self.last_frame: np.ndarray = obs["image"]
        """uint8 [H, W, 3] the last real frame (the one the next chunk starts from)."""
        self.actions = agent.start(self.episode.task, int(seed), obs["image"], obs["state"])
        """[L, A] the chunk the next `step` executes."""
        self.done = False

    def step(self) -> ChunkResult:
        """Execute the pending chunk, hand its outcome to the agent, and, unless the episode is
        over, ask the agent for the next chunk."""
        if self.done:
            raise RuntimeError("the episode is over")
        ep, budget = self.episode, self.max_steps
        actions = self.actions
        if budget is not None and not self.agent.whole_chunks:
            actions = actions[: max(budget - ep.steps, 1)]
        outcome = execute(self.env, actions, self.agent)
        chunk = outcome.chunk
        ep.steps += chunk.n
        ep.chunks += 1
        ep.success = ep.success or bool(chunk.successes.any())
        ep.last_reward = float(chunk.rewards[-1])
        self.agent.observe(outcome)
        self.last_frame = chunk.frames[-1]
        self.done = chunk.done or ep.success or (budget is not None and ep.steps >= budget)
        if self.done:
            self.agent.finish()
        else:
            self.actions = self.agent.act()
        ep.seconds = time.perf_counter() - self._t0
        return chunk

    def fork(self, agent: Agent, actions: np.ndarray) -> EpisodeRunner:
        """A runner that goes on from this one's progress with another agent and pending chunk
        [L, A] (for branches of a simulator restored to this runner's state)."""
        twin = copy.copy(self)
        twin.agent, twin.actions = agent, actions
        twin.episode = dataclasses.replace(self.episode)
        return twin

    def run(self) -> Episode:
        """Run to the episode's end."""
        while not self.done:
            self.step()
        return self.episode


def run_episode(
    agent: Agent, env: Environment, seed: int, scene: str = "easy", **options: Any
) -> Episode:
    """Run one closed-loop episode of `env` with `agent`; `options` (`task`, `max_steps`) and
    the arguments as `EpisodeRunner`."""
    return EpisodeRunner(agent, env, seed, scene, **options).run()
