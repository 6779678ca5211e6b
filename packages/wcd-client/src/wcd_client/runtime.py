"""The robot side of a policy server: agents of the episode loop that query a running server.

    with PolicyClient(port=8000) as client:
        result = run_remote_episode(client, MetaWorldEnv("drawer-close"), seed=0, scene="hard")

`RemoteAgent` speaks our messages (infer, then feedback with the chunk's key frames);
`LingBotAgent` speaks LingBot-VA's, as its RoboTwin client does. Both drive the one episode
loop, `wcd_client.loop` (the loop wcd's in-process planner runs too), so the key frames are
those the in-process planner sees (``stride = chunk_length / frames_per_chunk`` from the
server's metadata) and the same seeds give the same episode through the socket. Any
`wcd_client.loop.Environment` works (wcd's Meta-World environment does, and so does a robot
driver that returns a `wcd_client.loop.ChunkResult`). Neither torch nor a simulator is
imported here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wcd_client.client import PolicyClient
from wcd_client.keyframes import lingbot_capture_every
from wcd_client.loop import Agent, ChunkOutcome, Environment, run_episode


@dataclass
class RemoteEpisode:
    """The outcome of one episode run through the server."""

    task: str
    seed: int
    success: bool
    steps: int
    """Environment steps executed."""
    chosen: list[int] = field(default_factory=list)
    """The candidate index the server executed at each decision step."""
    records: list[dict[str, Any]] = field(default_factory=list)
    """The server's audited step records (scores, backward errors, timings)."""
    seconds: float = 0.0
    round_trip_ms: list[float] = field(default_factory=list)
    """Client-side milliseconds of every infer and feedback request."""


class _ClientAgent(Agent):
    """What both dialects share: a client, the chosen indices, records and round trips."""

    def __init__(self, client: PolicyClient, stride: int, frames: int, per_latent: int = 1) -> None:
        super().__init__(stride, frames, per_latent)
        self.client = client
        self.chosen: list[int] = []
        self.records: list[dict[str, Any]] = []
        self.round_trip_ms: list[float] = []

    def _timed(self, call: Any, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        reply = call(*args, **kwargs)
        self.round_trip_ms.append((time.perf_counter() - t0) * 1000)
        return reply

    def _begin(self) -> None:
        self.chosen, self.records, self.round_trip_ms = [], [], []

    def _complete(self, trained: list[dict[str, Any]]) -> None:
        """Put training results (a reply's ``trained``) into the records of their steps."""
        by_step = {int(r["step"]): r for r in self.records}
        for item in trained:
            record = by_step.get(int(item["step"]))
            if record is not None:
                record["train_loss"] = item["train_loss"]
                record.setdefault("timings", {})["predictor_train"] = item["predictor_train"]
                record.pop("training", None)

    def result(
        self, task: str, seed: int, success: bool, steps: int, seconds: float
    ) -> RemoteEpisode:
        if any(r.get("training") == "background" for r in self.records):
            self._complete(self.client.trained())  # the trainings still running, waited for
        return RemoteEpisode(
            task=task,
            seed=seed,
            success=success,
            steps=steps,
            chosen=self.chosen,
            records=self.records,
            seconds=seconds,
            round_trip_ms=self.round_trip_ms,
        )


class RemoteAgent(_ClientAgent):
    """Our dialect: ``reset``, ``infer`` with the first frame, then per chunk ``feedback`` with
    the key frames, their states and the executed actions, and ``infer`` again."""

    def __init__(self, client: PolicyClient) -> None:
        meta = client.metadata
        k = int(meta["frames_per_chunk"])
        # a server of a backbone whose latent frame stands for several real ones (LingBot-VA)
        # takes all of them; older servers announce no frames_per_latent: one
        per_latent = int(meta.get("frames_per_latent", 1))
        super().__init__(client, int(meta["chunk_length"]) // k, k, per_latent)

    def start(self, task: str, seed: int, image: np.ndarray, state: np.ndarray) -> np.ndarray:
        self._begin()
        self.client.reset(task, seed=seed)
        return self._actions(self._timed(self.client.infer, image=image, state=state))

    def observe(self, outcome: ChunkOutcome) -> None:
        record = self._timed(
            self.client.feedback,
            images=outcome.key_frames,
            states=outcome.key_states,
            executed=outcome.executed,
        )
        self.records.append(record)

    def act(self) -> np.ndarray:
        return self._actions(self._timed(self.client.infer))

    def _actions(self, reply: dict[str, Any]) -> np.ndarray:
        self._complete(reply.get("trained", []))
        self.chosen.append(int(reply["chosen"]))
        return reply["actions"]


class LingBotAgent(_ClientAgent):
    """LingBot-VA's message set, as its RoboTwin client runs it: ``reset`` with the prompt; an
    infer returning ``action`` [A, F, N]; the chunk executed latent frame by latent frame (the
    first frame of the first chunk skipped), a key frame captured every N / 4 actions;
    ``compute_kv_cache`` with those frames and the action array. Chunks run whole, as
    LingBot-VA's client runs them: the episode stops at the first chunk boundary after success
    or the budget.

    Args:
        client: a connected client.
        image_key: the observation key of the camera image.
    """

    whole_chunks = True

    def __init__(
        self, client: PolicyClient, image_key: str = "observation.images.cam_high"
    ) -> None:
        super().__init__(client, 1, 1)
        self.image_key = image_key
        self._action: np.ndarray = np.zeros((0, 0, 0))
        self._first = True
        self._task = ""

    def _obs(self, image: np.ndarray, state: np.ndarray) -> dict[str, np.ndarray]:
        return {self.image_key: image, "observation.state": state}

    def start(self, task: str, seed: int, image: np.ndarray, state: np.ndarray) -> np.ndarray:
        self._begin()
        self._task, self._first = task, True
        self.client.request({"reset": True, "prompt": task, "seed": seed})
        return self._infer(self._obs(image, state))

    def act(self) -> np.ndarray:
        # LingBot-VA's client repeats the first observation with every infer
        return self._infer(self._first_obs)

    def _infer(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self._first_obs = obs
        reply = self._timed(self.client.request, {"obs": obs, "prompt": self._task})
        self._complete(reply.get("trained", []))
        self.chosen.append(int(reply["chosen"]))
        self._action = reply["action"]  # [A, F, N]
        frames = self._action[:, 1:] if self._first else self._action
        self._first = False
        return frames.reshape(frames.shape[0], -1).T  # [F' N, A], frame by frame

    def key_frames(self, n: int) -> list[int]:
        """Every N / 4 actions of each latent frame executed (the last frame if none)."""
        every = lingbot_capture_every(self._action.shape[2])
        idx = [i for i in range(n) if (i % self._action.shape[2] + 1) % every == 0]
        return idx or [n - 1]

    def observe(self, outcome: ChunkOutcome) -> None:
        pairs = zip(outcome.key_frames, outcome.key_states, strict=True)
        obs = [self._obs(frame, state) for frame, state in pairs]
        fb = self._timed(
            self.client.request, {"obs": obs, "compute_kv_cache": True, "state": self._action}
        )
        self.records.append(fb["record"])


AGENTS = {"wcd": RemoteAgent, "lingbot": LingBotAgent}
"""The robot-side agent of each message set."""


def run_remote_episode(
    client: PolicyClient,
    env: Environment,
    seed: int,
    scene: str = "easy",
    *,
    dialect: str = "wcd",
    **options: Any,
) -> RemoteEpisode:
    """Run one closed-loop episode of `env` with the server's planner.

    Args:
        client: a connected client (one session).
        env: the environment.
        seed: the episode seed of the environment and of the server's planner.
        scene: passed to ``env.reset(options={"scene": scene})``.
        dialect: "wcd" (`RemoteAgent`) or "lingbot" (`LingBotAgent`).
        options: `task` (the task name sent in the reset; default ``env.task``) and
            `max_steps` (default: the environment's budget), as `wcd_client.loop.run_episode`.
    """
    if dialect not in AGENTS:
        raise ValueError(f"dialect must be one of {sorted(AGENTS)}, got {dialect!r}")
    agent = AGENTS[dialect](client)
    ep = run_episode(agent, env, seed, scene, **options)
    return agent.result(ep.task, ep.seed, ep.success, ep.steps, ep.seconds)


def run_lingbot_episode(
    client: PolicyClient, env: Environment, seed: int, scene: str = "easy", **options: Any
) -> RemoteEpisode:
    """`run_remote_episode` in LingBot-VA's message set."""
    return run_remote_episode(client, env, seed, scene, dialect="lingbot", **options)
