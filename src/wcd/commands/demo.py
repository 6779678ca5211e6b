"""``wcd demo``: selection against the base policy on the built-in World Action Model, in Meta-World.

    wcd demo                                   # Base, WCD and motion; 2 tasks x (easy, hard)
    wcd demo --tasks drawer-close --seeds 0,1,2 --out outputs/demo
    wcd demo --selectors wcd                   # the paper's WCD alone against Base

For every (task, scene, seed) every planner runs the same episode (same environment seed, same
candidate noise seed): Base samples one candidate per decision step and executes it (selector
``random``, N = 1); each of ``--selectors`` samples N = 8 and executes the candidate it ranks
first. It prints a table of success and steps, and writes one PNG per episode: for each decision
step the last real frame, then per latent frame the executed candidate's imagination (decoded)
beside the real frame that arrived, and the candidates' scores with the executed one marked,
against each candidate's error once the real future was known.

A selector that reads the demonstration progress takes its head from ``--progress_head``, by
default the ``progress_head.safetensors`` beside the checkpoint's weights (the reference ships
one).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from wcd.cli import UserError, at_least, episode_seeds, parsed_config, step_budget
from wcd.config import add_config_args

if TYPE_CHECKING:
    from wcd.rollout.agents import DecisionLog
    from wcd.rollout.loop import Episode

DEFAULT_TASKS = "door-open,button-press-topdown"
DEFAULT_SELECTORS = ("wcd", "motion")
"""The paper's WCD and the reward-free selector the branch-outcome testbed ranked first
(docs/results/sweeps.md)."""


@dataclass(frozen=True)
class DemoArgs:
    """Options of ``wcd demo``."""

    tasks: str = DEFAULT_TASKS
    """A task set (mt10, mt50) or comma-separated tasks, as `wcd eval --sweep.tasks`; each must
    be one the checkpoint was trained on."""
    scenes: tuple[str, ...] = ("easy", "hard")
    """Scenes: easy and/or hard."""
    seeds: tuple[int, ...] = (1000,)
    """Episode seeds (every planner runs the same episodes)."""
    selectors: tuple[str, ...] = DEFAULT_SELECTORS
    """Distinct reward-free selectors run against Base, each with n candidates."""
    n: int = 8
    """The selectors' candidates per decision step (Base samples one)."""
    progress_head: str | None = None
    """Demonstration-progress head for demo-progress and wcd-progress; None: the checkpoint
    folder's progress_head.safetensors."""
    checkpoint: str | None = None
    """A TinyWAM folder (model.safetensors + config.json), or a shipped checkpoint's name
    (`wcd.wam.tiny.checkpoint.REFERENCES`: mt10-workspace, mt10, mt50); None: the reference,
    mt10-workspace."""
    max_steps: int | None = None
    """Environment step budget of an episode; None: the environment's."""
    out: str = "outputs/demo"
    """Folder for the pictures."""
    threads: int = 1
    """Torch threads."""
    no_pictures: bool = False
    """Only print the table."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd demo``."""
    add_config_args(parser, DemoArgs)


def run(args: argparse.Namespace) -> int:
    import torch

    from wcd.envs.tasks import UnknownTaskError, resolve_tasks
    from wcd.planner import Planner, PlannerConfig, selector_needs
    from wcd.rollout.agents import PlannerAgent, make_env
    from wcd.rollout.loop import run_episode
    from wcd.scores.registry import reads_head
    from wcd.select import SELECTORS, SelectorName, make_selector
    from wcd.wam.tiny import load_model

    opts = parsed_config(DemoArgs, args)
    torch.set_num_threads(max(1, opts.threads))
    try:
        wam = load_model(opts.checkpoint)
        tasks = resolve_tasks(opts.tasks)
    except (FileNotFoundError, UnknownTaskError) as exc:
        raise UserError(str(exc)) from None
    unknown = [t for t in tasks if t.removesuffix("-v3") not in wam.tasks]
    if unknown:
        raise UserError(
            f"the checkpoint was trained on {', '.join(wam.tasks)}; not on {', '.join(unknown)}"
        )
    scenes = opts.scenes
    if not scenes or any(s not in ("easy", "hard") for s in scenes):
        raise UserError(f"--scenes takes easy and/or hard, got {','.join(scenes)!r}")
    seeds = episode_seeds(opts.seeds)
    budget = step_budget(opts.max_steps)
    at_least(opts.n, 1, "--n")
    selectors = opts.selectors
    if not selectors or "base" in selectors or len(set(selectors)) < len(selectors):
        raise UserError(
            f"--selectors takes distinct selectors to run against Base, got {','.join(selectors)!r}"
        )

    out = Path(opts.out)
    if not opts.no_pictures:
        out.mkdir(parents=True, exist_ok=True)
    keep = not opts.no_pictures
    head = _progress_head_path(opts)
    agents = {
        "base": PlannerAgent(
            Planner(wam, PlannerConfig(n_candidates=1, selector="random")), keep=keep
        )
    }
    for name in selectors:
        if name in SELECTORS and SELECTORS[name].privileged:
            raise UserError(f"{name!r} reads the simulator; wcd demo runs reward-free selectors")
        try:
            selector = cast(SelectorName, name)  # PlannerConfig refuses an unknown name
            with_head = reads_head(selector_needs(make_selector(name)), "progress")
            config = PlannerConfig(
                n_candidates=opts.n, selector=selector, progress_head=head if with_head else None
            )
            agents[name] = PlannerAgent(Planner(wam, config), keep=keep)
        except (ValueError, FileNotFoundError) as exc:
            raise UserError(f"--selectors {name}: {exc}") from None
    rows: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    print(f"{wam.spec.name}: {', '.join(selectors)} (N = {opts.n}) against Base (N = 1)")
    for task in tasks:
        env = make_env(wam, task, **budget)
        for scene in scenes:
            for seed in seeds:
                row: dict[str, Any] = {"task": task, "scene": scene, "seed": seed}
                for name, agent in agents.items():
                    episode = run_episode(agent, env, seed, scene, max_steps=opts.max_steps)
                    row[name] = (episode, agent.decisions)
                    if keep:
                        path = out / f"{task}-{scene}-{seed}-{name}.png"
                        episode_picture(
                            wam, episode, agent.decisions, path, title=f"{name.upper()}  "
                        )
                rows.append(row)
                outcomes = "   ".join(f"{name}: {_outcome(row[name])}" for name in agents)
                print(f"  {task:<22} {scene:<5} seed {seed:<5} {outcomes}", flush=True)
        env.close()
    _table(rows, list(agents), opts.n)
    print(f"{time.perf_counter() - t_start:.0f} s", end="")
    print(f"; pictures in {out}/" if not opts.no_pictures else "")
    return 0


def _progress_head_path(opts: DemoArgs) -> str | None:
    """--progress_head, else the checkpoint folder's head where it has one."""
    from wcd.scores.demo_progress import BESIDE_CHECKPOINT
    from wcd.wam.tiny.checkpoint import checkpoint_dir

    if opts.progress_head is not None:
        return str(opts.progress_head)
    beside = checkpoint_dir(opts.checkpoint) / BESIDE_CHECKPOINT
    return str(beside) if beside.exists() else None


def _outcome(run: tuple[Episode, list[DecisionLog]]) -> str:
    episode = run[0]
    return f"{'success' if episode.success else 'failure'} in {episode.steps:>3} steps"


def _table(rows: list[dict[str, Any]], names: list[str], n: int) -> None:
    """Per scene: each planner's successes and mean seconds per decision."""
    labels = [name if name == "base" else f"{name} (N={n})" for name in names]
    width = max(14, *(len(label) + 2 for label in labels))
    print()
    print(f"{'scene':<6} {'episodes':>8}" + "".join(f"{label:>{width}}" for label in labels))
    for scene in sorted({r["scene"] for r in rows}):
        sel = [r for r in rows if r["scene"] == scene]
        cells = []
        for name in names:
            succ = sum(r[name][0].success for r in sel)
            times = [d.record.timings.get("total", math.nan) for r in sel for d in r[name][1]]
            cells.append(f"{succ}/{len(sel)}, {sum(times) / max(len(times), 1):.3f} s")
        print(f"{scene:<6} {len(sel):>8}" + "".join(f"{c:>{width}}" for c in cells))
    print("(successes / episodes, seconds per decision)")
    print()


def episode_picture(
    wam: Any,
    res: Episode,
    decisions: list[DecisionLog],
    path: Path,
    title: str = "",
    max_rows: int = 10,
) -> None:
    """One PNG per episode: imagined versus real frames per decision step, and the scores."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    steps = decisions
    if len(steps) > max_rows:  # evenly spaced steps, first and last included
        pick = np.unique(np.linspace(0, len(steps) - 1, max_rows).round().astype(int))
        steps = [steps[i] for i in pick]
    k = wam.spec.frames_per_chunk
    cols = 1 + 2 * k + 1
    fig, axes = plt.subplots(
        len(steps),
        cols,
        figsize=(1.5 * cols + 2.0, 1.55 * len(steps) + 0.6),
        squeeze=False,
        gridspec_kw={"width_ratios": [1] * (cols - 1) + [2.2]},
    )
    for row, d in enumerate(steps):
        rec = d.record
        assert d.imagined is not None  # pictures are drawn from agents that keep their latents
        imagined = wam.decode(d.imagined[rec.chosen])  # [K, H, W, 3]
        panels: list[tuple[np.ndarray | None, str]] = [(d.before, f"real t (step {rec.step})")]
        for j in range(k):
            panels.append((imagined[j], f"imagined +{j + 1}"))
            real = d.real_frames[j] if j < len(d.real_frames) else None
            panels.append((real, f"real +{j + 1}"))
        for c, (img, label) in enumerate(panels):
            ax = axes[row, c]
            if img is not None:
                ax.imshow(img)
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0 or c > 0:
                ax.set_title(label, fontsize=7)
        ax = axes[row, -1]
        err = np.asarray([np.nanmean(e) for e in rec.all_frame_errors or []], dtype=float)
        xs = np.arange(rec.n)
        fused = rec.scores.get("fused")
        if fused is not None and rec.n > 1:
            ax.bar(xs, fused, color=["tab:green" if i == rec.chosen else "tab:gray" for i in xs])
            ax.set_ylabel("score (lowest runs)", fontsize=6)
        ax.tick_params(labelsize=6)
        if len(err):
            ax2 = ax.twinx()
            ax2.plot(xs, err, "o", color="tab:red", markersize=3)
            ax2.tick_params(labelsize=6, colors="tab:red")
            if row == 0:
                ax2.set_ylabel("error vs real", fontsize=6, color="tab:red")
        ax.set_title(f"candidates (chosen {rec.chosen}), b = {rec.backward_error:.3f}", fontsize=7)
    outcome = "success" if res.success else "failure"
    fig.suptitle(
        f"{title}{res.task} ({res.scene}, seed {res.seed}): {outcome} in {res.steps} steps",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
