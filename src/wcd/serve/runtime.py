"""The robot-side loop: query a chunk, execute it, capture the key frames, send them back, repeat.

    with PolicyClient(port=8000) as client:
        result = run_remote_episode(client, MetaWorldEnv("drawer-close"), seed=0, scene="hard")

Any environment with ``reset(seed=, options=)`` returning ``({"image", "state"}, info)``, a
``task`` and ``step_chunk(actions)`` returning a `wcd.envs.ChunkResult` works (the Meta-World
environment does). The key frames are the frames observed after actions ``stride - 1,
2 stride - 1, ...`` of the chunk, ``stride = chunk_length / frames_per_chunk`` from the server's
metadata, exactly as the in-process runner `wcd.wam.tiny.evaluate.run_episode` takes them, so
the same seeds give the same episode through the socket.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from wcd.base.keyframes import key_frame_indices
from wcd.serve.client import PolicyClient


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


def run_remote_episode(
    client: PolicyClient,
    env: Any,
    seed: int,
    scene: str = "easy",
    *,
    task: str | None = None,
    max_steps: int | None = None,
) -> RemoteEpisode:
    """Run one closed-loop episode of `env` with the server's planner.

    Args:
        client: a connected client (one session).
        env: the environment (see the module docstring).
        seed: the episode seed of the environment and of the server's planner.
        scene: passed to ``env.reset(options={"scene": scene})``.
        task: the task name sent in the reset (default: ``env.task``).
        max_steps: stop after this many environment steps (default: the environment's budget).
    """
    meta = client.metadata
    k = int(meta["frames_per_chunk"])
    stride = int(meta["chunk_length"]) // k
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=int(seed), options={"scene": scene})
    name = task or env.task
    client.reset(name, seed=int(seed))
    t1 = time.perf_counter()
    reply = client.infer(image=obs["image"], state=obs["state"])
    result = RemoteEpisode(task=name, seed=int(seed), success=False, steps=0)
    result.round_trip_ms.append((time.perf_counter() - t1) * 1000)
    steps, success = 0, False
    while True:
        actions = reply["actions"]
        if max_steps is not None:
            actions = actions[: max(max_steps - steps, 1)]
        result.chosen.append(int(reply["chosen"]))
        chunk = env.step_chunk(actions)
        steps += chunk.n
        success = success or bool(chunk.successes.any())
        idx = key_frame_indices(chunk.n, stride, k)
        t1 = time.perf_counter()
        record = client.feedback(
            images=chunk.frames[idx], states=chunk.states[idx], executed=actions[: chunk.n]
        )
        result.round_trip_ms.append((time.perf_counter() - t1) * 1000)
        result.records.append(record)
        if chunk.done or success or (max_steps is not None and steps >= max_steps):
            break
        t1 = time.perf_counter()
        reply = client.infer()
        result.round_trip_ms.append((time.perf_counter() - t1) * 1000)
    result.success, result.steps = success, steps
    result.seconds = time.perf_counter() - t0
    return result


def run_lingbot_episode(
    client: PolicyClient,
    env: Any,
    seed: int,
    scene: str = "easy",
    *,
    task: str | None = None,
    max_steps: int | None = None,
    image_key: str = "observation.images.cam_high",
) -> RemoteEpisode:
    """The same loop in LingBot-VA's message set, as its RoboTwin client runs it: ``reset`` with
    the prompt; an infer returning ``action`` [A, F, N]; the chunk executed latent frame by latent
    frame (the first frame of the first chunk skipped), a key frame captured every N / 4 actions;
    ``compute_kv_cache`` with those frames and the action array. Chunks run whole, as LingBot-VA's
    client runs them: the episode stops at the first chunk boundary after success or the budget.
    """
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=int(seed), options={"scene": scene})
    name = task or env.task
    client.request({"reset": True, "prompt": name, "seed": int(seed)})
    result = RemoteEpisode(task=name, seed=int(seed), success=False, steps=0)
    first_obs = {image_key: obs["image"], "observation.state": obs["state"]}
    first, steps, success, done = True, 0, False, False
    budget = max_steps if max_steps is not None else env.config.max_steps
    while not (success or done) and steps < budget:
        t1 = time.perf_counter()
        reply = client.request({"obs": first_obs, "prompt": name})
        result.round_trip_ms.append((time.perf_counter() - t1) * 1000)
        action = reply["action"]  # [A, F, N]
        result.chosen.append(int(reply["chosen"]))
        every = max(1, action.shape[2] // 4)
        key_frames = []
        for i in range(1 if first else 0, action.shape[1]):
            for j in range(action.shape[2]):
                if done:
                    break
                chunk = env.step_chunk(action[:, i, j][None])
                steps += 1
                success = success or bool(chunk.successes.any())
                done = chunk.done
                if (j + 1) % every == 0:
                    key_frames.append(
                        {image_key: chunk.frames[-1], "observation.state": chunk.states[-1]}
                    )
        first = False
        if not key_frames:  # the episode ended before the first key frame: the last frame
            key_frames.append({image_key: chunk.frames[-1], "observation.state": chunk.states[-1]})
        t1 = time.perf_counter()
        fb = client.request({"obs": key_frames, "compute_kv_cache": True, "state": action})
        result.round_trip_ms.append((time.perf_counter() - t1) * 1000)
        result.records.append(fb["record"])
    result.success, result.steps = success, steps
    result.seconds = time.perf_counter() - t0
    return result
