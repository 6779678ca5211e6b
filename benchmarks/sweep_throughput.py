"""Sweep throughput: episodes per minute of `wcd eval` with 1 and 2 workers, and CPU use.

    python benchmarks/sweep_throughput.py [--episodes 3] [--max-steps 120] [--workers 1,2]

Runs the same small sweep (WCD, N = 8, one group per task, Hard scenes, no pilot, no expert
episodes, no branching) once per worker count, each as the `wcd eval` command a user runs, in a
fresh results folder. While it runs, /proc/stat is read every half second: the busy share of
each core is (user + nice + system + irq + softirq) / all over the run. Prints episodes per
minute, the busy share of each core, the speed-up as ``ratio throughput_wN_over_w1``, and
whether the episodes' choices and successes are the same for every worker count (they must be:
workers only change where a group runs).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

TASKS = "reach,drawer-close,window-close,button-press-topdown,door-open,window-open"


def cpu_times() -> dict[str, tuple[int, int]]:
    """Per core: (busy jiffies, all jiffies) since boot."""
    out = {}
    for line in Path("/proc/stat").read_text().splitlines():
        name, *fields = line.split()
        if name.startswith("cpu") and name != "cpu":
            v = [int(x) for x in fields]
            busy = v[0] + v[1] + v[2] + v[5] + v[6]  # user nice system irq softirq
            out[name] = (busy, sum(v[:8]))
    return out


class CpuMonitor:
    """The busy share of every core between `start` and `stop`, sampled every `every` s."""

    def __init__(self, every: float = 0.5) -> None:
        self.every = every
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.first: dict[str, tuple[int, int]] = {}
        self.last: dict[str, tuple[int, int]] = {}

    def _run(self) -> None:
        while not self._stop.wait(self.every):
            self.last = cpu_times()

    def start(self) -> None:
        self.first = self.last = cpu_times()
        self._thread.start()

    def stop(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join()
        self.last = cpu_times()
        return {
            core: (self.last[core][0] - b0) / max(1, self.last[core][1] - a0)
            for core, (b0, a0) in self.first.items()
        }


def run_sweep(workers: int, args: argparse.Namespace, out: Path) -> dict[str, float]:
    cmd = [
        sys.executable,
        "-m",
        "wcd",
        "eval",
        "--out",
        str(out),
        "--workers",
        str(workers),
        "--no-progress",
        "--sweep.tasks",
        args.tasks,
        "--sweep.variants",
        "wcd",
        "--sweep.n",
        "8",
        "--sweep.episodes",
        str(args.episodes),
        "--sweep.max_steps",
        str(args.max_steps),
        "--sweep.pilot_seeds",
        "0",
        "--sweep.expert_episodes",
        "0",
        "--sweep.hindsight_all",
        "false",
    ]
    monitor = CpuMonitor()
    monitor.start()
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    busy = monitor.stop()
    episodes = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    return {"wall": wall, "episodes": len(episodes), "busy": busy, "lines": episodes}


def outcome(lines: list[dict]) -> list[tuple]:
    """What a sweep decided, per episode: its group, seed, success, steps and choices."""
    rows = []
    for d in lines:
        if d.get("kind") != "episode":
            continue
        chosen = [r["chosen"] for r in d.get("decisions", [])]
        rows.append((d["task"], d["variant"], d["seed"], d["success"], d["steps"], chosen))
    return sorted(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3, help="episodes per group")
    parser.add_argument("--max-steps", type=int, default=120)
    parser.add_argument("--tasks", default=TASKS, help="one group per task")
    parser.add_argument("--workers", default="1,2")
    args = parser.parse_args()
    counts = [int(x) for x in args.workers.split(",")]
    results = {}
    with tempfile.TemporaryDirectory(prefix="wcd-throughput-") as tmp:
        for w in counts:
            results[w] = run_sweep(w, args, Path(tmp) / f"w{w}")
    print(f"{'workers':>7} {'episodes':>8} {'wall s':>8} {'episodes/min':>12}  busy per core")
    rate = {}
    for w, r in results.items():
        rate[w] = r["episodes"] / r["wall"] * 60
        cores = " ".join(f"{c}={100 * b:.0f}%" for c, b in sorted(r["busy"].items()))
        print(f"{w:>7} {r['episodes']:>8} {r['wall']:>8.1f} {rate[w]:>12.2f}  {cores}")
    for w in counts[1:]:
        print(f"ratio throughput_w{w}_over_w{counts[0]} {rate[w] / rate[counts[0]]:.3f}")
    same = all(outcome(results[w]["lines"]) == outcome(results[counts[0]]["lines"]) for w in counts)
    print(f"same choices and outcomes for every worker count: {same}")


if __name__ == "__main__":
    main()
