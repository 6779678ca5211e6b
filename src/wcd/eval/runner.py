"""The work of one worker: a group's episodes in order, pilot prefixes, expert horizons.

`GroupRunner` holds what a group needs for all its episodes (the backbone, one environment, one
planner whose online state carries over) and runs episode k with `run(k)`, giving the JSON line
of the episode and leaving the planner's online state ready to be saved. Both backends drive it:
the process pool in a worker process, Ray in an actor.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from wcd.eval.config import Group, SweepConfig, episode_seed

_MODELS: dict[str | None, Any] = {}


def load_backbone(checkpoint: str | None, threads: int = 1) -> Any:
    """The TinyWAM of `checkpoint` (None: the reference), loaded once per process."""
    import torch

    torch.set_num_threads(threads)
    if checkpoint not in _MODELS:
        from wcd.wam.tiny import load_model

        _MODELS[checkpoint] = load_model(checkpoint)
    return _MODELS[checkpoint]


def _round(x: Any, digits: int = 7) -> Any:
    """Floats to `digits` significant digits, recursively (JSON lines stay small)."""
    if isinstance(x, float):
        return x if not math.isfinite(x) or x == 0 else float(f"{x:.{digits}g}")
    if isinstance(x, dict):
        return {k: _round(v, digits) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_round(v, digits) for v in x]
    return x


class GroupRunner:
    """Runs the episodes of one group in order.

    Args:
        sweep: the sweep.
        group: the group.
        state_dir: a `TaskStateStore` folder holding the group's online state after the
            episodes already done (None: a fresh state).
        done: how many of the group's episodes are done (the next one to run).
        weights: the weights sha256 the results folder ran on; a backbone loaded here from
            other weights (its checkpoint folder rewritten since the sweep began) is a
            RuntimeError before any episode. None: not checked.
    """

    def __init__(
        self,
        sweep: SweepConfig,
        group: Group,
        state_dir: str | Path | None = None,
        done: int = 0,
        weights: str | None = None,
    ) -> None:
        from wcd.online.store import TaskStateStore
        from wcd.planner import Planner
        from wcd.rollout.agents import PlannerAgent, make_env
        from wcd.rollout.branching import BranchHindsight
        from wcd.scores.features import feature_dims

        self.sweep, self.group = sweep, group
        self.wam = load_backbone(sweep.checkpoint, sweep.threads)
        loaded = getattr(self.wam, "weights_sha256", None)
        if weights is not None and loaded is not None and loaded != weights:
            raise RuntimeError(
                f"{group.key}: the results folder ran on weights sha256 {weights[:12]}..., "
                f"{sweep.checkpoint or 'the reference'} now holds {loaded[:12]}..."
            )
        # rendered from the camera the backbone was trained on
        self.env = make_env(
            self.wam, group.task, max_steps=sweep.max_steps, strongest=sweep.strongest
        )
        self.env_scene = sweep.env_scene(group.task, group.scene)
        config = group.planner_config(sweep)
        store = TaskStateStore(
            config.predictor,
            feature_dims(self.wam.spec),
            directory=state_dir,
            seed=config.seed,
            backbone_sha256=getattr(self.wam, "weights_sha256", None),
        )
        self.planner = Planner(self.wam, config, store=store)
        self.hook = BranchHindsight(self.env, self.wam) if group.branches(sweep) else None
        self.agent = PlannerAgent(self.planner, hindsight=self.hook)
        if done:
            episodes = store.get(group.task).episodes
            if episodes != done:
                raise RuntimeError(
                    f"{group.key}: the saved online state is after {episodes} episodes, "
                    f"but {done} are recorded"
                )
        self.next = done

    def run(self, index: int) -> dict[str, Any]:
        """Run episode `index` (it must be the next one) and return its JSON line."""
        from wcd.rollout.loop import run_episode

        if index != self.next:
            raise RuntimeError(f"{self.group.key}: episode {index} asked, {self.next} is next")
        g = self.group
        seed = episode_seed(self.sweep, g.task, g.scene, g.seed_group, index)
        if self.hook is not None:
            self.hook.log.clear()
        t0 = time.perf_counter()
        result = run_episode(self.agent, self.env, seed, self.env_scene)
        wall = time.perf_counter() - t0
        branch_logs = self.hook.log if self.hook is not None else []
        decisions = []
        for m, d in enumerate(self.agent.decisions):
            row = d.record.to_dict()
            if branch_logs:
                row["branch"] = branch_logs[m]
            decisions.append(row)
        self.next += 1
        # a protocol's episodes say which level they ran at
        level = {"env_scene": self.env_scene} if self.env_scene != g.scene else {}
        return _round(
            {
                **level,
                "kind": "episode",
                "group": g.key,
                "task": g.task,
                "scene": g.scene,
                "variant": g.variant,
                "n": g.n,
                "seed_group": g.seed_group,
                "episode": index,
                "seed": seed,
                "success": bool(result.success),
                "steps": int(result.steps),
                "seconds": wall,
                "warm_at_end": bool(self.planner.warm),
                "pid": os.getpid(),
                "decisions": decisions,
            }
        )

    def save_state(self, directory: str | Path) -> None:
        """Save the group's online state (after the episodes run so far) into `directory`."""
        from wcd.online.persist import save_state, task_filename

        state = self.planner.store.get(self.group.task)
        save_state(state, Path(directory) / task_filename(self.group.task))

    def close(self) -> None:
        self.env.close()


# ------------------------------------------------------------------------------------ pilot


def pilot_jobs(sweep: SweepConfig, tasks: tuple[str, ...]) -> list[tuple[str, str, int, int]]:
    """(task, scene, seed, prefix) of every pilot prefix: seeds are group 0's first episodes."""
    return [
        (task, scene, episode_seed(sweep, task, scene, 0, i), prefix)
        for task in tasks
        for scene in sweep.scenes
        if task in sweep.tasks_in(scene, tasks)
        for i in range(sweep.pilot_seeds)
        for prefix in sweep.pilot_prefixes
    ]


def run_pilot(sweep: SweepConfig, job: tuple[str, str, int, int]) -> dict[str, Any]:
    """Branch one prefix (`wcd.rollout.branching.branch_prefix`): every candidate executed from
    the same state, its hindsight error, and the branch finished by Base to success or budget."""
    from wcd.rollout.agents import make_env
    from wcd.rollout.branching import branch_prefix

    task, scene, seed, prefix = job
    wam = load_backbone(sweep.checkpoint, sweep.threads)
    env = make_env(wam, task, max_steps=sweep.max_steps, strongest=sweep.strongest)
    t0 = time.perf_counter()
    try:
        res = branch_prefix(wam, env, seed, sweep.env_scene(task, scene), prefix, n=sweep.pilot_n)
    finally:
        env.close()
    row: dict[str, Any] = {"kind": "pilot", "task": task, "scene": scene, "seed": seed}
    row["prefix"] = prefix
    row["seconds"] = time.perf_counter() - t0
    if res is None:
        row["ended_early"] = True
    else:
        row.update(asdict(res))
        row["ended_early"] = False
    return _round(row)


# --------------------------------------------------------------------------------- horizons


def expert_lengths(task: str, episodes: int, seed: int, max_steps: int) -> list[int | None]:
    """Steps the scripted expert needs to succeed on `episodes` easy episodes of `task` (None
    where it did not succeed within `max_steps`). State-only, no rendering: milliseconds a step."""
    from wcd.envs import MetaWorldEnv, make_expert

    env = MetaWorldEnv(task, image=False, max_steps=max_steps)
    expert = make_expert(task)
    out: list[int | None] = []
    try:
        for i in range(episodes):
            _, info = env.reset(seed=derive_expert_seed(seed, task, i))
            obs = info["privileged_obs"]
            length = None
            while True:
                _, _, terminated, truncated, info = env.step(expert(obs))
                obs = info["privileged_obs"]
                if info["is_success"]:
                    length = env.steps
                    break
                if terminated or truncated:
                    break
            out.append(length)
    finally:
        env.close()
    return out


def derive_expert_seed(seed: int, task: str, i: int) -> int:
    from wcd.base.seeds import derive_seed

    return derive_seed(seed, "expert-horizon", task, i) % (2**31 - 1)


def horizon_groups(lengths: dict[str, list[int | None]]) -> dict[str, Any]:
    """H1/H2/H3 from the experts' median episode lengths: tasks sorted by median length and
    cut into three groups of (nearly) equal size, shortest first. Failed expert episodes are
    left out of the median; a task whose expert never succeeded goes to H3."""
    medians: dict[str, float] = {}
    for task, ls in lengths.items():
        ok = [x for x in ls if x is not None]
        medians[task] = float(statistics.median(ok)) if ok else math.inf
    order = sorted(medians, key=lambda t: (medians[t], t))
    n = len(order)
    groups: dict[str, str] = {}
    for rank, task in enumerate(order):
        groups[task] = f"H{min(3, 1 + (3 * rank) // max(n, 1))}"
    return {
        "definition": "tasks sorted by the scripted expert's median episode length (easy "
        "scenes, successful episodes) and cut into thirds: H1 shortest, H3 longest",
        "lengths": lengths,
        "median": {t: (m if math.isfinite(m) else None) for t, m in medians.items()},
        "success_rate": {
            t: sum(x is not None for x in ls) / max(len(ls), 1) for t, ls in lengths.items()
        },
        "group": groups,
    }
