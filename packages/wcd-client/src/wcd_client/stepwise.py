"""An `Agent` driven one control step at a time, for host loops that ask for every action.

`wcd_client.loop` runs an episode a chunk at a time: it executes the agent's chunk and hands it
the key frames. Some hosts own the loop instead and ask the policy for one action per control
step with the observation they just saw (LeRobot's ``select_action``, a robot's control loop).
`StepwiseAgent` turns such a loop into the agent's calls:

- the first observation of an episode starts it (`Agent.start`) and queues the chunk;
- every later observation is the one after the previous action, so the observations since the
  last decision are exactly the frames observed along the executed chunk; when the queue runs
  dry they become the chunk's outcome (its key frames, their states, the actions executed,
  `wcd_client.loop.ChunkOutcome`) for `Agent.observe`, and `Agent.act` queues the next chunk.

Driven by the same observations, the agent therefore gets the same calls as under
`wcd_client.loop.run_episode`. The chunk that runs when the host ends the episode is not
observed (no observation follows it), as a chunk cut by the episode's end is not. A host that
takes the rest of a chunk at once (`take_rest`) and reports the observation after it gets that
chunk audited on its last key frame only (`ChunkOutcome.trailing`).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from wcd_client.loop import Agent, ChunkOutcome, ChunkResult


class StepwiseAgent:
    """Feeds `agent` from one observation per control step; returns one action per step.

    Args:
        agent: the policy side (a planner's agent, a remote one).
    """

    def __init__(self, agent: Agent) -> None:
        self.agent = agent
        self._queue: deque[np.ndarray] = deque()
        self._chunk: np.ndarray | None = None
        self._frames: list[np.ndarray] = []
        self._states: list[np.ndarray] = []
        self._trailing = False  # the host ran the chunk's rest unobserved (`take_rest`)
        self.chunks = 0
        """Decisions taken in this episode."""

    @property
    def started(self) -> bool:
        """Whether an episode is running (an observation came since `reset`)."""
        return self._chunk is not None

    def reset(self) -> None:
        """End the running episode: the next observation starts a new one."""
        if self._chunk is not None:
            self.agent.finish()
        self._queue.clear()
        self._chunk = None
        self._frames, self._states = [], []
        self.chunks = 0

    def step(self, task: str, seed: int, image: np.ndarray, state: np.ndarray) -> np.ndarray:
        """The action [A] to execute after observing `image` (uint8 [H, W, 3]) and `state`
        [S]. `task` and `seed` are read at an episode's first observation only."""
        image = np.asarray(image)
        state = np.asarray(state, dtype=np.float32)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
            raise ValueError(f"image must be uint8 [H, W, 3], got {image.dtype} {image.shape}")
        if state.ndim != 1 or not np.isfinite(state).all():
            raise ValueError(f"state must be a finite vector [S], got {state.shape}")
        if self._chunk is None:
            self._begin(self.agent.start(task, int(seed), image, state))
        else:
            self._frames.append(image)
            self._states.append(state)
            if not self._queue:
                self.agent.observe(self._outcome())
                self._begin(self.agent.act())
        return self._queue.popleft()

    def take_rest(self) -> np.ndarray:
        """The chunk's actions still queued, [k, A] (k may be 0), taken out of the queue: the
        host executes them itself, and its next observation is the one after the last."""
        if self._chunk is None:
            raise RuntimeError("no episode is running")
        if not self.agent.reads_trailing or self.agent.per_latent > 1:
            raise NotImplementedError(
                f"{type(self.agent).__name__} cannot audit a chunk from its last frame only: "
                "ask for one action per observation instead"
            )
        rest = np.asarray(list(self._queue)).reshape(-1, self._chunk.shape[1])
        if len(rest):
            self._trailing = True
        self._queue.clear()
        return rest

    def _begin(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if actions.ndim != 2 or len(actions) == 0:
            raise ValueError(f"the agent's chunk must be [L, A] with L > 0, got {actions.shape}")
        if not np.isfinite(actions).all():
            raise ValueError("the agent's chunk holds non-finite actions; none is executed")
        self._chunk = actions
        self._queue.extend(actions)
        self._frames, self._states = [], []
        self._trailing = False
        self.chunks += 1

    def _outcome(self) -> ChunkOutcome:
        assert self._chunk is not None
        n = len(self._frames)
        chunk = ChunkResult(
            frames=np.stack(self._frames),
            states=np.stack(self._states),
            # the host keeps rewards and successes; the agent reads frames, states and actions
            rewards=np.zeros(n),
            successes=np.zeros(n, dtype=bool),
            terminated=False,
            truncated=False,
        )
        if self._trailing:
            # what the host saw after running the whole chunk: its last key frame
            return ChunkOutcome(chunk, chunk.frames[-1:], chunk.states[-1:], self._chunk, True)
        idx = self.agent.key_frames(n)
        return ChunkOutcome(chunk, chunk.frames_after(idx), chunk.states[idx], self._chunk[:n])
