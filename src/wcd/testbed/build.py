"""Building a testbed: the base policy's episodes, branched at its decision steps.

For every (task, scene) group, `build_group` runs `episodes` episodes of the base policy with a
planner that scores all N candidates at every step (selector First: candidate 0 is Base's own
sample, so the episode is Base's; the online predictor learns as it would under Base). The
planner's privileged hook executes every candidate's chunk from the same simulator state at
every step, which gives each candidate's chunk progress and hindsight error. At each branching
step (`TestbedConfig.branches_at`) a state is recorded:

- outcome "episode" (the eventual-success testbed): every candidate's episode is also finished by
  Base (`wcd.rollout.branching.finish_branches`), N episodes a state;
- outcome "chunk" (the per-step testbed): the candidate's own chunk is the outcome, optionally
  followed by `then_base` Base chunks (`wcd.rollout.branching.lookahead_branches`), so that a
  state costs N chunks and states can be many.

A state's line records every score of every candidate, the privileged hindsight error and chunk
progress, and each branch's outcome; its arrays (imagined and realized latents, actions, the
proprioception) go beside it, so that rules written later can be scored too. Groups are independent and run in parallel; each group's
files are written atomically when it is done, so an interrupted build resumes group by group.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wcd.base.atomic import atomic_write, atomic_write_json, atomic_write_with
from wcd.base.jsonable import jsonable
from wcd.config import stored_dict
from wcd.testbed.config import TestbedConfig

CONFIG = "testbed.json"
BACKBONE_KEY = "backbone_sha256"
"""The key in `CONFIG` of the weights digest of the backbone the testbed was built on."""


def group_name(task: str, scene: str) -> str:
    return f"{task}__{scene}"


def states_path(root: Path, task: str, scene: str) -> Path:
    return root / "states" / f"{group_name(task, scene)}.jsonl"


def arrays_path(root: Path, task: str, scene: str) -> Path:
    return root / "arrays" / f"{group_name(task, scene)}.npz"


def _padded(latents: list[torch.Tensor], frames: int) -> np.ndarray:
    """[N, K, C, H, W] float32, NaN where a branch ended before its K-th key frame."""
    out = np.full((len(latents), frames, *latents[0].shape[1:]), np.nan, np.float32)
    for i, z in enumerate(latents):
        out[i, : z.shape[0]] = z.detach().to(torch.float32).numpy()
    return out


def build_group(config: TestbedConfig, task: str, scene: str) -> tuple[list[dict], dict]:
    """The state lines and arrays of one (task, scene) group."""
    from wcd.eval.runner import load_backbone
    from wcd.planner import Planner
    from wcd.rollout.agents import BaseAgent, PlannerAgent, make_env
    from wcd.rollout.branching import BranchHindsight, finish_branches, lookahead_branches
    from wcd.rollout.loop import EpisodeRunner

    wam = load_backbone(config.checkpoint, config.threads)
    env = make_env(wam, task, max_steps=config.max_steps)
    planner = Planner(wam, config.planner_config())
    hook = BranchHindsight(env, wam)
    agent = PlannerAgent(planner, hindsight=hook)
    lines: list[dict] = []
    arrays: dict[str, np.ndarray] = {}
    try:
        for index in range(config.episodes):
            seed = config.episode_seed(task, scene, index)
            runner = EpisodeRunner(agent, env, seed, scene, max_steps=config.max_steps)
            pending: list[tuple[dict, int]] = []
            while not runner.done:
                step = planner.step
                if config.branches_at(step):
                    decision = agent.decision
                    assert decision is not None and planner.last_real is not None
                    key = f"{len(lines)}"
                    base = BaseAgent.following(planner)
                    log = hook.log[-1]
                    branches: list[dict[str, Any]] = [
                        {
                            "chunk_success": log["chunk_success"][i],
                            "chunk_reward": log["chunk_reward"][i],
                            "hand_travel": log["hand_travel"][i],
                        }
                        for i in range(config.n)
                    ]
                    if config.outcome == "episode":
                        finished = finish_branches(runner, base, decision.candidates)
                        real = [z for _, z in finished]
                        for branch, (ep, _) in zip(branches, finished, strict=True):
                            branch.update(
                                success=ep.success, steps=ep.steps, final_reward=ep.last_reward
                            )
                    else:
                        real = hook.last_real
                        if config.then_base:
                            ahead = lookahead_branches(
                                env, base, decision.candidates, config.then_base
                            )
                            for branch, value in zip(branches, ahead, strict=True):
                                branch["lookahead_progress"] = value
                    arrays[f"{key}/video"] = decision.candidates.video.to(torch.float32).numpy()
                    arrays[f"{key}/actions"] = decision.candidates.actions.numpy()
                    arrays[f"{key}/real"] = _padded(real, wam.spec.frames_per_chunk)
                    arrays[f"{key}/last_real"] = planner.last_real.to(torch.float32).numpy()
                    arrays[f"{key}/state"] = np.asarray(env.privileged_obs[:4], np.float32)
                    line = {
                        "id": f"{task}|{scene}|{seed}|{step}",
                        "task": task,
                        "scene": scene,
                        "episode": index,
                        "seed": seed,
                        "step": step,
                        "n": config.n,
                        "branches": branches,
                    }
                    lines.append(line)
                    pending.append((line, len(agent.decisions)))
                runner.step()
            for line, at in pending:
                record = agent.decisions[at].record.to_dict()
                record.pop("timings", None)
                line["record"] = record  # completed by observe: backward errors, lambda
                line["base_success"] = runner.episode.success
                line["base_steps"] = runner.episode.steps
    finally:
        env.close()
    return [jsonable(line) for line in lines], arrays


def _write_group(root: Path, task: str, scene: str, lines: list[dict], arrays: dict) -> None:
    # arrays first: a group counts as done once its states file exists
    def save(path: Path) -> None:
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    atomic_write_with(arrays_path(root, task, scene), save)
    text = "".join(json.dumps(line, sort_keys=True) + "\n" for line in lines)
    atomic_write(states_path(root, task, scene), text)


def _job(args: tuple[TestbedConfig, str, str, str]) -> tuple[str, str, int]:
    config, root, task, scene = args
    lines, arrays = build_group(config, task, scene)
    _write_group(Path(root), task, scene, lines, arrays)
    return task, scene, len(lines)


def build_testbed(
    config: TestbedConfig, root: str | Path, workers: int = 1, progress: bool = True
) -> dict[str, Any]:
    """Build (or finish building) the testbed of `config` in `root`; returns a summary."""
    from wcd.envs import resolve_tasks
    from wcd.wam.tiny.checkpoint import weights_digest, weights_of_record

    root = Path(root)
    stored = root / CONFIG
    # fields added since a testbed was stored count only when they are set
    described = jsonable(stored_dict(config))
    backbone = weights_digest(config.checkpoint)
    if stored.exists():
        old = json.loads(stored.read_text())
        built_on = old.pop(BACKBONE_KEY, None)
        if old != described:
            raise ValueError(f"{root} holds another testbed (see {stored}); use a new folder")
        # a testbed stored before the digest was: what its checkpoint meant then
        was = built_on or weights_of_record(config.checkpoint)
        if was != backbone:
            raise ValueError(
                f"{root} was built on the backbone with weights sha256 {was[:12]}..., "
                f"{config.checkpoint or 'the reference'} now has {backbone[:12]}...; use a new "
                "folder"
            )
        if built_on is None:
            atomic_write_json(stored, {**described, BACKBONE_KEY: backbone})
    else:
        atomic_write_json(stored, {**described, BACKBONE_KEY: backbone})
    todo = [
        (config, str(root), task, scene)
        for task in resolve_tasks(config.tasks)
        for scene in config.scenes
        if not states_path(root, task, scene).exists()
    ]
    counts: dict[str, int] = {}
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc="testbed groups", unit="group")
    with contextlib.ExitStack() as stack:
        results: Iterator[tuple[str, str, int]]
        if workers > 1:
            pool = stack.enter_context(mp.get_context("spawn").Pool(workers))
            results = pool.imap_unordered(_job, todo)
        else:
            results = map(_job, todo)
        for task, scene, n in results:
            counts[group_name(task, scene)] = n
            if bar is not None:
                bar.update()
    if bar is not None:
        bar.close()
    return {"built": counts, "groups": len(resolve_tasks(config.tasks)) * len(config.scenes)}
