"""How much a backbone's imagination drives its actions, over real decision states.

    python benchmarks/imagination_share.py --checkpoint runs/tiny-mt10 --episodes 3
    python benchmarks/imagination_share.py --no_progress --episodes 10      # spreads only

Base (N = 1) runs episodes of every task; at each decision state the N candidates are sampled
three ways from the same cache:

- independent: candidate n draws its own video noise and its own action noise (the planner's);
- shared action noise: every candidate gets candidate 0's action noise, so the candidates
  differ only through what they imagine;
- shared video noise: every candidate gets candidate 0's video noise, so they differ only
  through the action flow's own noise.

The spread of a set of candidates is the standard deviation across the N candidates of each
action entry, averaged over the chunk's entries. The **imagination share** is the spread with
shared action noise over the spread with independent noise: 1 where the future decides the
action, 0 where the action flow's noise does. With progress on, every candidate's chunk of the
independent and of the shared-action-noise sets is also executed from the same simulator state
(snapshot and restore, `wcd.rollout.branching.each_branch`); a set's **oracle gain** is its best
chunk progress (`chunk_progress`: success within the chunk, else the squashed reward) minus its
mean, what Progress-Oracle-N gains over a random pick at that state. The **progress share** is
the mean gain of the shared-action-noise sets over that of the independent sets.

Episode seeds are 300000 + i, disjoint from the sweeps' and the success table's (100000 + i).
Each episode is one JSON line in `--out` (its states' spreads and gains, and the weights it ran
on); a rerun skips the episodes already there, and refuses a file of other weights. Prints
``ratio NAME VALUE`` lines, then each with its 95 % interval from a bootstrap over episodes.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wcd.cli import parsed_config
from wcd.config import add_config_args

SEED_BASE = 300_000
MEANS = (
    "independent_spread",
    "shared_action_spread",
    "shared_video_spread",
    "independent_latent_spread",
    "independent_gain",
    "shared_action_gain",
)
"""The per-state quantities whose means are printed."""


@dataclass(frozen=True)
class ShareArgs:
    """Options of benchmarks/imagination_share.py."""

    checkpoint: str | None = None
    """A TinyWAM folder; None: the shipped reference."""
    tasks: str = "mt10"
    """A task set (mt10, mt50) or comma-separated tasks the backbone knows."""
    scene: str = "hard"
    """easy or hard."""
    episodes: int = 3
    """Base episodes per task."""
    n: int = 8
    """Candidates per state."""
    every: int = 1
    """Measure every this many decision states of an episode (1: all)."""
    progress: bool = True
    """Also execute every candidate's chunk from the state (the oracle gains); off: spreads only."""
    out: str = "runs/imagination-share.jsonl"
    """One JSON line per episode, appended; a rerun skips the episodes there."""
    threads: int = 1
    """Torch threads."""


def spread(actions: torch.Tensor) -> float:
    """[N, L, A] -> the std across candidates of each entry, averaged over the entries."""
    return float(actions.to(torch.float64).std(dim=0).mean())


def _oracle_gain(env: Any, actions: torch.Tensor, geometry: Any) -> float:
    """Best minus mean chunk progress of the candidates' chunks, each run from the state."""
    from wcd.rollout.branching import chunk_progress, each_branch

    progress = [chunk_progress(o.chunk) for o in each_branch(env, actions, geometry)]
    return float(max(progress) - np.mean(progress))


def measure_episode(wam: Any, env: Any, task: str, seed: int, opts: ShareArgs) -> dict[str, Any]:
    """One Base episode, with the three candidate sets measured at its decision states."""
    from wcd.rollout.agents import BaseAgent, chunk_geometry
    from wcd.rollout.loop import Agent, run_episode
    from wcd.wam.sampling import candidate_noise, propose

    spec = wam.spec
    geometry = Agent(*chunk_geometry(wam))
    states: list[dict[str, float]] = []

    class Measuring(BaseAgent):
        def act(self) -> np.ndarray:
            if self.step % opts.every == 0:
                n = opts.n
                video = candidate_noise(self.seed, self.step, n, spec.latent_shape, "video")
                action = candidate_noise(self.seed, self.step, n, spec.action_shape, "action")
                sets = {
                    "independent": (video, action),
                    "shared_action": (video, action[:1].expand_as(action).clone()),
                    "shared_video": (video[:1].expand_as(video).clone(), action),
                }
                row: dict[str, float] = {"step": self.step}
                for name, (v, a) in sets.items():
                    cands = propose(wam, self.cache, v, a, keep_video_states=False)
                    row[f"{name}_spread"] = spread(cands.actions)
                    row[f"{name}_latent_spread"] = spread(cands.video.flatten(1))
                    if opts.progress and name != "shared_video":
                        row[f"{name}_gain"] = _oracle_gain(env, cands.actions, geometry)
                states.append(row)
            return super().act()

    t0 = time.perf_counter()
    episode = run_episode(Measuring(wam), env, seed, opts.scene)
    return {
        "task": task,
        "scene": opts.scene,
        "seed": seed,
        "n": opts.n,
        "success": episode.success,
        "steps": episode.steps,
        "seconds": round(time.perf_counter() - t0, 2),
        "states": states,
    }


def ratio_interval(
    episodes: list[dict[str, Any]], num: str, den: str, reps: int = 2000, seed: int = 0
) -> tuple[float, float, float, int]:
    """sum(num) / sum(den) over every state, and its 95 % bootstrap interval over episodes."""
    sums = np.array(
        [
            [sum(s[num] for s in e["states"]), sum(s[den] for s in e["states"])]
            for e in episodes
            if e["states"] and num in e["states"][0]
        ]
    )
    if len(sums) == 0:
        return (float("nan"),) * 3 + (0,)  # type: ignore[return-value]
    value = float(sums[:, 0].sum() / sums[:, 1].sum())
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(sums), size=(reps, len(sums)))
    boot = sums[idx, 0].sum(axis=1) / sums[idx, 1].sum(axis=1)
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return value, float(lo), float(hi), int(sum(len(e["states"]) for e in episodes))


def report(episodes: list[dict[str, Any]]) -> dict[str, float]:
    """The ratios, printed as ``ratio NAME VALUE`` lines and then with their intervals."""
    rows = {
        "imagination_share": ("shared_action_spread", "independent_spread"),
        "action_flow_share": ("shared_video_spread", "independent_spread"),
        "progress_share": ("shared_action_gain", "independent_gain"),
    }
    out: dict[str, float] = {}
    lines = []
    for name, (num, den) in rows.items():
        value, lo, hi, states = ratio_interval(episodes, num, den)
        if states and np.isfinite(value):
            out[name] = value
            lines.append(f"{name}: {value:.3f} [{lo:.3f}, {hi:.3f}] over {states} states")
    means = {
        k: float(np.mean([s[k] for e in episodes for s in e["states"] if k in s]))
        for k in MEANS
        if any(k in s for e in episodes for s in e["states"])
    }
    for name, value in out.items():
        print(f"ratio {name} {value:.4f}")
    for line in lines:
        print(line)
    for k, v in means.items():
        print(f"mean {k} {v:.4f}")
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_config_args(parser, ShareArgs)
    opts = parsed_config(ShareArgs, parser.parse_args(argv))
    torch.set_num_threads(opts.threads)
    from wcd.envs.tasks import resolve_tasks
    from wcd.eval.store import append_line, resumable_lines
    from wcd.rollout.agents import make_env
    from wcd.wam.tiny import load_model

    wam = load_model(opts.checkpoint)
    out = Path(opts.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = resumable_lines(out, wam.weights_sha256)
    seen = {(e["task"], e["scene"], e["seed"], e["n"]) for e in done}
    tasks = resolve_tasks(opts.tasks)
    jobs = [
        (task, SEED_BASE + i)
        for task in tasks
        for i in range(opts.episodes)
        if (task, opts.scene, SEED_BASE + i, opts.n) not in seen
    ]
    print(f"{len(done)} episodes in {out}, {len(jobs)} to run", flush=True)
    t0 = time.perf_counter()
    for k, (task, seed) in enumerate(jobs, 1):
        env = make_env(wam, task)
        try:
            line = {"backbone": wam.weights_sha256, **measure_episode(wam, env, task, seed, opts)}
        finally:
            env.close()
        append_line(out, line)
        done.append(line)
        print(
            f"  {k}/{len(jobs)} {task} seed {seed}: {len(line['states'])} states, "
            f"{time.perf_counter() - t0:.0f} s",
            flush=True,
        )
    report([e for e in done if e["scene"] == opts.scene and e["n"] == opts.n])


if __name__ == "__main__":
    main()
