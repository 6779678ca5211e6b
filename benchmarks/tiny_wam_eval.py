"""Measurements of the built-in WAM in Meta-World: base success and branching at fixed prefixes.

    python benchmarks/tiny_wam_eval.py success   --episodes 20 --workers 2 --out runs/eval/success.jsonl
    python benchmarks/tiny_wam_eval.py branching --prefix 2 --seeds 3 --workers 2 --out runs/eval/branching.jsonl

success: Base (N = 1; `wcd.rollout.agents.BaseAgent`, the planner's Base actions without its bookkeeping) on
every training task, Easy and Hard scenes, episode seeds 100000 + i (the demonstrations' seeds are
drawn from a 31-bit hash of other inputs). Prints per-task success with 95 % Wilson
intervals and the averages.

branching: Base runs `prefix` decision steps, then the 8 candidates of the next step are each
executed from the same simulator state (snapshot/restore); each candidate's hindsight error is its
imagined latent chunk against the encoded real key frames, and every branch is finished by Base.
Prints the median over prefixes of max/min hindsight error, and how often some branches succeed
while others fail.

Results are appended one JSON line per episode (or prefix) to `--out`, each naming the weights it
ran on (`backbone`); a rerun skips what is there, so an interrupted measurement continues where it
stopped, and refuses a file of other weights.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing as mp
import statistics
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

SEED_BASE = 100_000

_STATE: dict = {}


def _init(checkpoint: str | None, threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    from wcd.wam.tiny import load_model

    _STATE["wam"] = load_model(checkpoint)
    _STATE["envs"] = {}


def _env(task: str):
    from wcd.rollout.agents import make_env

    envs = _STATE["envs"]
    if task not in envs:
        envs[task] = make_env(_STATE["wam"], task)
    return envs[task]


def _success_job(job: tuple[str, str, int]) -> dict:
    from wcd.rollout.agents import BaseAgent
    from wcd.rollout.loop import run_episode

    task, scene, seed = job
    agent = BaseAgent(_STATE["wam"])
    res = run_episode(agent, _env(task), seed, scene)
    return {
        "backbone": _STATE["wam"].weights_sha256,
        "task": task,
        "scene": scene,
        "seed": seed,
        "success": res.success,
        "steps": res.steps,
        "seconds": round(res.seconds, 2),
        "sampling_seconds": round(float(np.mean(agent.sampling_seconds)), 4),
    }


def _branch_job(job: tuple[str, str, int, int]) -> dict:
    from wcd.rollout.branching import branch_prefix

    task, scene, seed, prefix = job
    res = branch_prefix(_STATE["wam"], _env(task), seed, scene, prefix, n=8)
    if res is None:
        line = {"task": task, "scene": scene, "seed": seed, "prefix": prefix, "ended_early": True}
    else:
        line = asdict(res)
    return {"backbone": _STATE["wam"].weights_sha256, **line}


def _run(
    jobs: list, fn, out: Path, key, workers: int, checkpoint: str | None, threads: int
) -> list[dict]:
    """Run the jobs not yet in `out` and append one line each; every line names the weights it
    ran on, and a file of other weights is refused (`resumable_lines`)."""
    from wcd.eval.store import append_line, resumable_lines
    from wcd.wam.tiny.checkpoint import weights_digest

    out.parent.mkdir(parents=True, exist_ok=True)
    backbone = weights_digest(checkpoint)
    done = resumable_lines(out, backbone)
    seen = {key(r) for r in done}
    todo = [j for j in jobs if tuple(j) not in seen]
    print(f"{len(done)} results already in {out}, {len(todo)} to run", flush=True)
    t0 = time.perf_counter()
    if workers <= 0:
        _init(checkpoint, threads)
        results = map(fn, todo)
        pool = None
    else:
        pool = cf.ProcessPoolExecutor(
            workers, mp.get_context("spawn"), initializer=_init, initargs=(checkpoint, threads)
        )
        results = pool.map(fn, todo)
    try:
        for i, r in enumerate(results, 1):
            if r["backbone"] != backbone:  # the checkpoint was rewritten while this ran
                raise RuntimeError(f"{checkpoint} changed weights during the run")
            append_line(out, r)
            done.append(r)
            if i % 10 == 0 or i == len(todo):
                print(f"  {i}/{len(todo)} in {time.perf_counter() - t0:.0f} s", flush=True)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return done


def report_success(results: list[dict]) -> None:
    from wcd.base.stats import wilson

    tasks = sorted({r["task"] for r in results}, key=[r["task"] for r in results].index)
    print(f"\n{'task':<24} {'easy':>22} {'hard':>22}")
    means = {"easy": [], "hard": []}
    for task in tasks:
        cells = []
        for scene in ("easy", "hard"):
            sel = [r for r in results if r["task"] == task and r["scene"] == scene]
            k, n = sum(r["success"] for r in sel), len(sel)
            lo, hi = wilson(k, n)
            cells.append(f"{k:>2}/{n:<2} {k / max(n, 1):>4.0%} [{lo:.2f}, {hi:.2f}]")
            if n:
                means[scene].append(k / n)
        print(f"{task:<24} {cells[0]:>22} {cells[1]:>22}")
    for scene in ("easy", "hard"):
        sel = [r for r in results if r["scene"] == scene]
        k, n = sum(r["success"] for r in sel), len(sel)
        lo, hi = wilson(k, n)
        print(
            f"mean over tasks, {scene}: {np.mean(means[scene]):.1%} "
            f"(pooled {k}/{n}, Wilson 95 % [{lo:.3f}, {hi:.3f}])"
        )
    if len(tasks) > 10:  # past MT10: also by MT50 difficulty group
        report_groups(results)
    lat = [r["sampling_seconds"] for r in results]
    print(f"mean sampling time per decision step (N = 1): {np.mean(lat):.3f} s")


def report_groups(results: list[dict]) -> None:
    """Success by MT50 difficulty group (LeRobot's easy / medium / hard / very hard split), per
    scene: the group's pooled rate with its 95 % Wilson interval and how many of its tasks ran."""
    from wcd.base.stats import wilson
    from wcd.envs.tasks import DIFFICULTY_GROUPS, difficulty

    print(f"\n{'difficulty group':<24} {'easy':>26} {'hard':>26}")
    for group, members in DIFFICULTY_GROUPS.items():
        cells = []
        for scene in ("easy", "hard"):
            sel = [r for r in results if r["scene"] == scene and difficulty(r["task"]) == group]
            k, n = sum(r["success"] for r in sel), len(sel)
            ran = len({r["task"] for r in sel})
            lo, hi = wilson(k, n)
            cells.append(f"{k / n:>5.1%} [{lo:.3f}, {hi:.3f}] {ran}/{len(members)}" if n else "-")
        print(f"{group:<24} {cells[0]:>26} {cells[1]:>26}")


def report_paired(results: list[dict], baseline: list[dict]) -> None:
    """Success against a baseline measured on the same episodes (task, scene, seed): per scene
    and per task, the paired difference with its 95 % Newcombe interval and the discordant
    counts (+ only here, - only in the baseline)."""
    from wcd.base.stats import newcombe_paired

    base = {(r["task"], r["scene"], r["seed"]): r["success"] for r in baseline}
    pairs = [(r, base[k]) for r in results if (k := (r["task"], r["scene"], r["seed"])) in base]
    print(f"\npaired against the baseline on {len(pairs)} common episodes (points, 95 % Newcombe)")
    tasks = sorted({r["task"] for r, _ in pairs}, key=[r["task"] for r, _ in pairs].index)
    for group in [None, *tasks]:
        cells = []
        for scene in ("easy", "hard"):
            sel = [
                (r["success"], b)
                for r, b in pairs
                if r["scene"] == scene and group in (None, r["task"])
            ]
            if not sel:
                cells.append("-")
                continue
            d = newcombe_paired([x for x, _ in sel], [b for _, b in sel])
            cells.append(
                f"{100 * d['diff']:+.1f} [{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}] "
                f"(+{d['b']}/-{d['c']})"
            )
        print(f"{group or 'all tasks':<24} easy {cells[0]:<32} hard {cells[1]}")


def report_branching(results: list[dict]) -> None:
    ok = [r for r in results if not r.get("ended_early")]
    print(f"\n{len(ok)} prefixes ({len(results) - len(ok)} episodes ended before the prefix)")
    for scene in ("easy", "hard", "all"):
        sel = [r for r in ok if scene == "all" or r["scene"] == scene]
        if not sel:
            continue
        ratios = [max(r["hindsight"]) / max(min(r["hindsight"]), 1e-12) for r in sel]
        mixed = [0 < sum(r["success"]) < len(r["success"]) for r in sel]
        any_ok = [sum(r["success"]) > 0 for r in sel]
        spread = [r["action_spread"] for r in sel]
        q = np.quantile(ratios, [0.25, 0.5, 0.75])
        print(
            f"{scene:<5} prefixes {len(sel):>3}: hindsight max/min median {statistics.median(ratios):.2f} "
            f"(IQR {q[0]:.2f}-{q[2]:.2f}); mixed outcomes {np.mean(mixed):.0%} of prefixes "
            f"({sum(mixed)}/{len(sel)}); some branch succeeds {np.mean(any_ok):.0%}; "
            f"mean branch success {np.mean([np.mean(r['success']) for r in sel]):.0%}; "
            f"action std across candidates {np.mean(spread):.3f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["success", "branching"])
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--tasks", default=None, help="comma-separated (default: the model's)")
    parser.add_argument("--scenes", default="easy,hard")
    parser.add_argument(
        "--episodes", type=int, default=20, help="success: episodes per task and scene"
    )
    parser.add_argument(
        "--seeds", type=int, default=2, help="branching: episodes per task and scene"
    )
    parser.add_argument(
        "--prefix", type=int, default=2, help="branching: decision steps before the branch"
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    parser.add_argument("--out", required=True)
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument(
        "--against", default=None, help="success: a baseline's results file, compared paired"
    )
    args = parser.parse_args()

    from wcd.eval.store import read_lines
    from wcd.wam.tiny import load_config
    from wcd.wam.tiny.checkpoint import checkpoint_dir

    cfg, _ = load_config(checkpoint_dir(args.checkpoint))
    tasks = args.tasks.split(",") if args.tasks else list(cfg.tasks)
    scenes = args.scenes.split(",")
    out = Path(args.out)
    if args.what == "success":
        jobs = [(t, s, SEED_BASE + i) for t in tasks for s in scenes for i in range(args.episodes)]
        key = lambda r: (r["task"], r["scene"], r["seed"])
        if args.report_only:
            results = read_lines(out)
        else:
            results = _run(
                jobs, _success_job, out, key, args.workers, args.checkpoint, args.threads
            )
        mine = [r for r in results if tuple(key(r)) in set(jobs)]
        report_success(mine)
        if args.against:
            baseline = read_lines(args.against)
            report_paired(mine, baseline)
    else:
        jobs = [
            (t, s, SEED_BASE + 500 + i, args.prefix)
            for t in tasks
            for s in scenes
            for i in range(args.seeds)
        ]
        key = lambda r: (r["task"], r["scene"], r["seed"], r["prefix"])
        if args.report_only:
            results = read_lines(out)
        else:
            results = _run(jobs, _branch_job, out, key, args.workers, args.checkpoint, args.threads)
        report_branching([r for r in results if tuple(key(r)) in set(jobs)])


if __name__ == "__main__":
    main()
