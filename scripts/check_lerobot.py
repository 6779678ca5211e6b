"""Check wcd's LeRobot v3.0 datasets with LeRobot's code (0.6.1, 0.4.4); wcd train on LeRobot's.

    python3 scripts/check_lerobot.py [--lerobot 0.6.1|0.4.4] [--venv DIR] [--python PY]
                                     [--work DIR] [--keep]

1. Builds (or reuses) a scratch virtual environment with LeRobot; by default it is cached in
   ``~/.cache/wcd-check/lerobot-<version>`` (``--venv`` picks another, e.g. a ready one).
2. Collects a small real dataset with ``wcd collect`` (2 tasks x 2 episodes, main Python).
3. In the venv, with LeRobot's code (both versions): loads it with ``delta_timestamps`` (chunk
   padding at the episode end, success on the last row), runs ``aggregate_datasets``,
   ``delete_episodes`` and ``split_dataset`` on it, normalizes a batch with QUANTILES from its
   stats, compares its per-episode stats with ``compute_episode_stats``, rebuilds its info.json
   from LeRobot's template (dropping the keys LeRobot does not know) and reopens it with wcd,
   then writes two datasets with LeRobot's writer (``LeRobotDataset.create`` + ``add_frame`` +
   ``save_episode`` + ``finalize``): one with a video camera, one with image frames under other
   feature names and another image size. These checks are in ``scripts/lerobot_checks.py``.
   With 0.6.1 also (here): wcd's info.json read into 0.6's typed ``DatasetInfo`` loses nothing,
   ``recompute_stats`` gives back wcd's stats.json, and the CLI ``lerobot-edit-dataset`` runs on
   the wcd dataset: ``info``, ``delete_episodes``, ``split``, ``merge`` (of the split's parts,
   which must give back the source) and ``recompute_stats``; what it writes is reopened by
   LeRobot and by wcd, episode by episode against the source. LeRobot's delete/split/merge keep
   only LeRobot's episode columns (``lerobot/datasets/dataset_tools.py:922``, 0.6.1; 0.4.4's
   ``delete_episodes`` and ``split_dataset`` the same, ``dataset_tools.py:880``) and none of
   meta/ beyond its own files, so wcd reads their output as a generic v3.0 dataset: the task
   string as the task, seed -1, every scene easy, no observation after the last row. The
   checks expect exactly that (or the full wcd episode, should LeRobot start keeping them).
4. Runs ``wcd train`` (main Python) for a few steps on the two LeRobot-written datasets and on
   the dataset ``delete_episodes`` produced, without converting them.

Prints one ``PASS name`` or ``FAIL name: reason`` line per check; exits 1 if any failed. The
venv's own output (LeRobot's logging, progress bars) goes to ``<work>/lerobot-<version>.log``;
the scratch folder is kept when a check failed. ``WCD_CHECK_TRACEBACK=1`` logs tracebacks.

LeRobot 0.6.1 (the default): a plain venv from a Python 3.12 (``--python``, else python3.12 on
PATH or pyenv's 3.12), with ``pip install torch==2.11.*`` then ``lerobot[metaworld]==0.6.1
mujoco<3.17`` (Meta-World 3.0.0, which LeRobot pins, fails with MuJoCo 3.17 and later, which
LeRobot does not exclude). Nothing comes from the main Python: its torch is for 3.11 only.
Building it takes 2.5 to 3 minutes here (measured 143 s and 173 s cold: torch then LeRobot,
mostly download and unpack; pip caches nothing through this machine's registry proxy, so a
rebuild costs the same) and 5.7 GB of disk (PyPI's torch carries its CUDA libraries); a cached
venv is checked in ~7 s. The whole check takes about 2 minutes with a cached venv, 4 cold.

LeRobot 0.4.4: LeRobot 0.4.4 declares torch<2.11 and torchvision<0.26. This machine has torch
2.13 (CPU), and a plain install would pull a multi-GB CUDA torch, so the venv is made from the
main Python with ``--system-site-packages`` (torch, numpy, pyarrow, av come from the main
Python) and LeRobot is installed with ``--no-deps``, plus only the packages its dataset modules
import (among them ``accelerate``, imported at load by ``lerobot/utils/utils.py:30``, and
``einops``, by ``lerobot/processor/observation_processor.py:18``): LeRobot's declared torch
bound is bypassed on purpose. torchvision from PyPI does not load beside torch
2.13 (its compiled operators fail to register), and LeRobot's dataset modules import it only for
``transforms.ToTensor`` (PIL image -> float tensor) and for video decoding. The LeRobot side of
this check therefore runs with a minimal stand-in module that provides ``ToTensor`` and nothing
else; LeRobot itself never decodes a video here (its only decoders are torchcodec and
torchvision), while wcd decodes the LeRobot-written video with PyAV. The venv takes about 30 s
to build (measured 27 s cold), the whole check about a minute. (0.6.1's venv has the real
torchvision 0.26 of its torch 2.11, so no stand-in; its torchcodec cannot load without a system
FFmpeg, and LeRobot falls back to PyAV.)
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CACHE = Path.home() / ".cache" / "wcd-check"
VERSIONS = ("0.6.1", "0.4.4")
# 0.6.1: a plain Python 3.12 venv with LeRobot's own dependencies, torch installed first
TORCH_06 = "torch==2.11.*"
LEROBOT_06 = ["lerobot[metaworld]==0.6.1", "mujoco<3.17"]
PROBE_06 = (
    "import importlib.metadata as m, lerobot, torch, torchvision, metaworld, pandas, datasets;"
    "from lerobot.datasets.lerobot_dataset import LeRobotDataset;"
    "assert m.version('lerobot') == '0.6.1', m.version('lerobot')"
)
# 0.4.4: what LeRobot's dataset modules import beyond the main Python's packages (found by trying)
LEROBOT_04 = "lerobot==0.4.4"
LEROBOT_04_DEPS = [
    "datasets>=4.0.0,<5.0.0",
    "huggingface-hub>=0.34.2,<0.36.0",
    "pandas",
    "jsonlines>=4.0.0,<5.0.0",
    "deepdiff>=7.0.1,<9.0.0",
    "draccus==0.10.0",
    "termcolor>=2.4.0,<4.0.0",
    "packaging>=24.2,<26.0",
    "pyserial>=3.5,<4.0",  # imported by lerobot.processor (the normalizer's package)
    "accelerate>=1.10.0,<2.0.0",  # imported by lerobot/utils/utils.py:30, at load
    "einops>=0.8.0,<0.9.0",  # imported by lerobot/processor/observation_processor.py:18
]
PROBE_04 = (
    "import importlib.metadata as m, lerobot, datasets, pandas, draccus, deepdiff, jsonlines;"
    "import accelerate, einops;"  # not lerobot.datasets: it needs the torchvision stand-in
    "assert m.version('lerobot') == '0.4.4', m.version('lerobot')"
)
TASKS = "reach,drawer-close"
TRAIN_STEPS = [
    "--train.ae_steps", "30", "--train.wam_steps", "30", "--train.ae_batch", "8",
    "--train.wam_batch", "8", "--train.warmup", "5", "--train.val_every", "30",
    "--train.val_batches", "1", "--train.checkpoint_every", "1000",
]  # fmt: skip

Result = tuple[str, bool, str]


def run_check(results: list[Result], name: str, fn: Callable[[], str | None]) -> None:
    """Run one check, print its PASS/FAIL line and keep the outcome."""
    try:
        note = fn() or ""
        results.append((name, True, note))
        print(f"PASS {name}" + (f" ({note})" if note else ""), flush=True)
    except Exception as exc:
        detail = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
        results.append((name, False, detail))
        print(f"FAIL {name}: {detail}", flush=True)
        if os.environ.get("WCD_CHECK_TRACEBACK"):
            traceback.print_exc()


# ----------------------------------------------------------------------------- host side


def find_python312(given: str | None) -> str:
    """A Python 3.12 interpreter: ``--python``, python3.12 on PATH, or pyenv's newest 3.12."""
    pyenv = os.environ.get("PYENV_ROOT", str(Path.home() / ".pyenv"))
    found = sorted(glob.glob(f"{pyenv}/versions/3.12*/bin/python3.12"))
    candidates = [given] if given else [shutil.which("python3.12"), *reversed(found)]
    for python in filter(None, candidates):
        probe = [python, "-c", "import sys, venv; assert sys.version_info[:2] == (3, 12)"]
        if subprocess.run(probe, capture_output=True).returncode == 0:
            return python
    raise RuntimeError(f"no Python 3.12 (tried {candidates}); pass --python")


def ensure_venv(version: str, venv: Path, python312: str | None) -> tuple[Path, str]:
    """The venv's python and a note (reused, or built in how long), building it if needed."""
    python = venv / "bin" / "python"
    probe = [str(python), "-c", PROBE_06 if version == "0.6.1" else PROBE_04]
    if python.exists() and subprocess.run(probe, capture_output=True).returncode == 0:
        return python, f"reused {venv}"
    start = time.monotonic()
    if not python.exists():
        venv.parent.mkdir(parents=True, exist_ok=True)
        if version == "0.6.1":
            subprocess.run([find_python312(python312), "-m", "venv", str(venv)], check=True)
        else:
            subprocess.run(
                [sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True
            )
    pip = ["nice", "-n", "10", str(python), "-m", "pip", "install", "-q"]
    pip += ["--disable-pip-version-check"]
    if version == "0.6.1":
        subprocess.run([*pip, TORCH_06], check=True)
        subprocess.run([*pip, *LEROBOT_06], check=True)
    else:
        subprocess.run([*pip, "--no-deps", LEROBOT_04], check=True)
        subprocess.run([*pip, *LEROBOT_04_DEPS], check=True)
    subprocess.run(probe, check=True)
    return python, f"built {venv} in {time.monotonic() - start:.0f} s"


def wcd(*args: str, timeout: int = 900) -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
    }
    cmd = ["nice", "-n", "10", sys.executable, "-m", "wcd.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)


def check_train(work: Path, data: Path, name: str, *extra: str) -> str:
    out = work / f"run-{name}"
    shutil.rmtree(out, ignore_errors=True)
    args = ["train", "--data", str(data), "--out", str(out), "--no-progress", *TRAIN_STEPS, *extra]
    done = wcd(*args)
    if done.returncode != 0:
        tail = (done.stderr.strip() or done.stdout.strip()).splitlines()[-1:]
        raise RuntimeError(f"wcd train exited {done.returncode}: {' '.join(tail)}")
    if not (out / "model.safetensors").exists():
        raise RuntimeError("wcd train wrote no model.safetensors")
    loaded = [line for line in done.stdout.splitlines() if line.startswith("loaded")]
    return loaded[0] if loaded else ""


def run_inside(python: Path, version: str, work: Path) -> int:
    """Run the LeRobot side in the venv: its PASS/FAIL lines shown, the rest to a log file."""
    log = work / f"lerobot-{version}.log"
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT / "src"),
        "HF_HUB_OFFLINE": "1",
        "HF_LEROBOT_HOME": str(work / "hf-lerobot-home"),  # never the user's ~/.cache
        "PYTHONUNBUFFERED": "1",
    }
    cmd = ["nice", "-n", "10", str(python), __file__, "--inside", str(work), "--lerobot", version]
    with open(log, "w") as out:
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
        )
        assert proc.stdout is not None
        for line in proc.stdout:
            out.write(line)
            if line.startswith(("PASS ", "FAIL ")):
                print(line, end="", flush=True)
        return proc.wait()


def host_main(args: argparse.Namespace) -> int:
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="wcd-lerobot-"))
    work.mkdir(parents=True, exist_ok=True)
    version = args.lerobot
    results: list[Result] = []
    python: list[Path] = []

    def venv() -> str:
        path = Path(args.venv) if args.venv else CACHE / f"lerobot-{version}"
        exe, note = ensure_venv(version, path, args.python)
        python.append(exe)
        return note

    run_check(results, f"venv with LeRobot {version}", venv)
    if not python:
        return 1

    def collect() -> str:
        root = work / "collect"
        shutil.rmtree(root, ignore_errors=True)
        done = wcd("collect", "--root", str(root), "--collect.tasks", TASKS,
                   "--collect.episodes", "2", "--collect.hard_fraction", "0.5",
                   "--workers", "1", "--no-progress")  # fmt: skip
        if done.returncode != 0:
            raise RuntimeError(done.stderr.strip() or done.stdout.strip())
        return done.stdout.strip().splitlines()[-1]

    run_check(results, "wcd collect (2 tasks x 2 episodes)", collect)
    if not results[-1][1]:
        return 1
    lerobot_results = work / "lerobot_results.json"
    lerobot_results.unlink(missing_ok=True)
    code = run_inside(python[0], version, work)
    if lerobot_results.exists():
        results += [
            (str(n), bool(ok), str(d)) for n, ok, d in json.loads(lerobot_results.read_text())
        ]
    if code not in (0, 1) or not lerobot_results.exists():
        results.append(("LeRobot checks", False, f"exited {code}"))
        print(f"FAIL LeRobot checks: exited {code} (see {work}/lerobot-{version}.log)")
    run_check(results, "wcd train on a LeRobot-written video dataset",
              lambda: check_train(work, work / "lerobot-video", "video"))  # fmt: skip
    run_check(results, "wcd train on a LeRobot-written image dataset (other keys and size)",
              lambda: check_train(work, work / "lerobot-image", "image",
                                  "--dataset.image_key", "observation.images.wrist",
                                  "--dataset.state_key", "observation.joints",
                                  "--dataset.action_key", "action.delta"))  # fmt: skip
    run_check(results, "wcd train on the output of LeRobot's delete_episodes",
              lambda: check_train(work, work / "deleted", "deleted"))  # fmt: skip
    failed = [r for r in results if not r[1]]
    print(f"LeRobot {version}: {len(results) - len(failed)} passed, {len(failed)} failed")
    if failed and not args.work:
        print(f"scratch folder kept: {work} (LeRobot's output in lerobot-{version}.log)")
    elif not args.keep and not args.work:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if failed else 0


# ----------------------------------------------------------------------------- venv side, 0.6.1


def inside_06(work: Path) -> int:
    """LeRobot 0.6.1: the checks of lerobot_checks.py, then
    the ones only 0.6.1 has (typed DatasetInfo, recompute_stats, lerobot-edit-dataset)."""
    import lerobot_checks
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from wcd.data import DemoDataset

    src = work / "collect"
    base = LeRobotDataset("wcd/collect", root=src)
    lengths = [int(n) for n in base.meta.episodes["length"]]

    # the venv's torchvision 0.26 is the one of its torch 2.11: no stand-in
    lerobot_checks.install_torchvision_stand_in = lambda: None
    lerobot_checks.inside_main(work, run_check)
    results_file = work / "lerobot_results.json"
    results: list[Result] = [tuple(r) for r in json.loads(results_file.read_text())]

    def typed_info() -> str:
        from lerobot.datasets.utils import DatasetInfo

        raw = json.loads((src / "meta" / "info.json").read_text())
        back = DatasetInfo.from_dict(json.loads(json.dumps(raw))).to_dict()
        assert back == raw, sorted(set(raw) ^ set(back)) or "values differ"
        return f"{len(raw)} keys, all DatasetInfo fields"

    def stats_agree(theirs: dict[str, dict[str, Any]], keys: list[str]) -> float:
        """Worst difference between wcd's stats.json and LeRobot's, as a part of the range."""
        ours = json.loads((src / "meta" / "stats.json").read_text())
        worst = 0.0
        for key in keys:
            span = float(np.max(np.asarray(ours[key]["max"]) - np.asarray(ours[key]["min"])))
            for stat in ("min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99", "count"):
                mine = np.asarray(ours[key][stat], dtype=np.float64)
                other = np.asarray(theirs[key][stat], dtype=np.float64)
                err = float(np.max(np.abs(mine - other))) / (span or 1.0)
                worst = max(worst, err)
                # LeRobot's quantiles come from a 5000-bin histogram: equal to a bin or so
                assert err < 2e-3, f"{key} {stat}: ours {mine}, LeRobot's {other}"
        return worst

    numeric = [
        k
        for k, f in base.meta.features.items()
        if f["dtype"] not in ("image", "video", "string")
        and k not in ("index", "episode_index", "task_index", "frame_index", "timestamp")
    ]

    def recompute() -> str:
        from lerobot.datasets.dataset_tools import recompute_stats

        out = work / "recomputed"
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(src, out)
        ds = recompute_stats(LeRobotDataset("wcd/recomputed", root=out))
        written = json.loads((out / "meta" / "stats.json").read_text())
        worst = stats_agree(written, numeric)
        assert set(written) == set(ds.meta.stats)
        assert len(DemoDataset(out)) == len(lengths)
        return f"{', '.join(numeric)}: wcd's stats.json within {worst:.1e} of the range"

    cli_exe = str(Path(sys.executable).parent / "lerobot-edit-dataset")

    def cli(*args: str) -> str:
        done = subprocess.run(
            ["nice", "-n", "10", cli_exe, *args], capture_output=True, text=True, timeout=600
        )
        print(done.stdout + done.stderr)  # to the log
        if done.returncode != 0:
            last = (done.stderr.strip() or done.stdout.strip()).splitlines()[-1:]
            raise RuntimeError(f"lerobot-edit-dataset exited {done.returncode}: {' '.join(last)}")
        return done.stdout

    dropped: set[str] = set()

    def same_episode(a: DemoDataset, i: int, b: DemoDataset, j: int) -> None:
        """Episode j of b is episode i of a: in full if b kept wcd's own episode columns
        (``wcd.*`` in meta/episodes, with the final observation), else as a generic v3.0
        dataset reads it (no observation after the last row, the task string as the task)."""
        ea, eb = a.episode(i), b.episode(j)
        n = ea.length  # rows of a wcd episode: one per action, the final observation aside
        assert eb.instruction == ea.instruction, (eb.instruction, ea.instruction)
        if eb.seed != -1:
            assert eb.task == ea.task and eb.seed == ea.seed, (eb.task, ea.task, eb.seed, ea.seed)
            assert np.array_equal(ea.frames, eb.frames) and np.array_equal(ea.actions, eb.actions)
        else:
            dropped.add(str(b.root.relative_to(work)))
            assert eb.task == ea.instruction and eb.seed == -1, (eb.task, eb.seed)
            assert np.array_equal(eb.frames, ea.frames[:n]), "frames differ"
            assert np.array_equal(eb.actions, ea.actions[: n - 1]), "actions differ"

    def kept(out: Path) -> str:
        if not any(d == str(out.relative_to(work)) or d.startswith(f"{out.relative_to(work)}/")
                   for d in dropped):  # fmt: skip
            return "wcd's episode columns kept"
        return "wcd's episode columns and meta/wcd.json dropped: wcd reads it as a generic dataset"

    def cli_info() -> str:
        text = cli("--repo_id", "wcd/collect", "--root", str(src), "--operation.type", "info",
                   "--operation.show_features", "true")  # fmt: skip
        want = f"Total frame(Actual Count): {sum(lengths)}({sum(lengths)})"
        assert f"Total episode: {len(lengths)}" in text and want in text, text[-500:]
        assert '"observation.state"' in text, "no features listed"
        return want

    def cli_delete() -> str:
        out = work / "cli-deleted"
        shutil.rmtree(out, ignore_errors=True)
        n = len(lengths)
        cli("--repo_id", "wcd/collect", "--root", str(src), "--new_repo_id", "wcd/cli-deleted",
            "--new_root", str(out), "--operation.type", "delete_episodes",
            "--operation.episode_indices", f"[0, {n - 1}]")  # fmt: skip
        ds = LeRobotDataset("wcd/cli-deleted", root=out)
        assert ds.meta.total_episodes == n - 2 and len(ds) == sum(lengths[1:-1])
        a, b = DemoDataset(src), DemoDataset(out)
        for j in range(n - 2):
            same_episode(a, j + 1, b, j)
        assert src.exists() and len(DemoDataset(src)) == n, "the source was changed"
        return f"episodes 0 and {n - 1} deleted, the rest the source's; {kept(out)}"

    def cli_split() -> str:
        out = work / "cli-split"
        shutil.rmtree(out, ignore_errors=True)
        cli("--repo_id", "wcd/collect", "--root", str(src), "--new_root", str(out),
            "--operation.type", "split",
            "--operation.splits", '{"train": 0.75, "val": 0.25}')  # fmt: skip
        n = len(lengths)
        train, val = DemoDataset(out / "train"), DemoDataset(out / "val")
        assert len(train) + len(val) == n and len(val) >= 1, (len(train), len(val))
        a = DemoDataset(src)
        for j in range(len(train)):
            same_episode(a, j, train, j)
        for j in range(len(val)):
            same_episode(a, len(train) + j, val, j)
        for part in ("train", "val"):
            assert "q01" in LeRobotDataset(f"wcd/{part}", root=out / part).meta.stats["action"]
        return f"train {len(train)} / val {len(val)} episodes, the source's; {kept(out)}"

    def cli_merge() -> str:
        parts, out = work / "cli-split", work / "cli-merged"
        shutil.rmtree(out, ignore_errors=True)
        roots = json.dumps([str(parts / "train"), str(parts / "val")])
        cli("--new_repo_id", "wcd/cli-merged", "--new_root", str(out), "--operation.type", "merge",
            "--operation.repo_ids", '["wcd/collect_train", "wcd/collect_val"]',
            "--operation.roots", roots)  # fmt: skip
        ds = LeRobotDataset("wcd/cli-merged", root=out)
        assert ds.meta.total_episodes == len(lengths) and len(ds) == sum(lengths)
        a, b = DemoDataset(src), DemoDataset(out)
        for i in range(len(lengths)):
            same_episode(a, i, b, i)
        worst = stats_agree(ds.meta.stats, ["observation.state", "action"])
        return f"split's parts merged back: the source's, stats within {worst:.1e}; {kept(out)}"

    def cli_recompute() -> str:
        out = work / "cli-stats"
        shutil.rmtree(out, ignore_errors=True)
        cli("--repo_id", "wcd/collect", "--root", str(src), "--new_repo_id", "wcd/cli-stats",
            "--new_root", str(out), "--operation.type", "recompute_stats")  # fmt: skip
        worst = stats_agree(json.loads((out / "meta" / "stats.json").read_text()), numeric)
        assert len(DemoDataset(out)) == len(lengths)
        return f"wcd's stats.json within {worst:.1e} of the range"

    for name, fn in (
        ("info.json read into 0.6's typed DatasetInfo: nothing lost", typed_info),
        ("recompute_stats gives back wcd's stats.json", recompute),
        ("lerobot-edit-dataset info", cli_info),
        ("lerobot-edit-dataset delete_episodes", cli_delete),
        ("lerobot-edit-dataset split", cli_split),
        ("lerobot-edit-dataset merge", cli_merge),
        ("lerobot-edit-dataset recompute_stats", cli_recompute),
    ):
        run_check(results, name, fn)
    results_file.write_text(json.dumps(results))
    return 0 if all(ok for _, ok, _ in results) else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lerobot", choices=VERSIONS, default=VERSIONS[0],
                        help="LeRobot version to check against (default %(default)s)")  # fmt: skip
    parser.add_argument("--venv", default=None,
                        help=f"scratch venv, reused (default {CACHE}/lerobot-VERSION)")  # fmt: skip
    parser.add_argument("--python", default=None, help="the Python 3.12 for 0.6.1's venv")
    parser.add_argument("--work", default=None, help="scratch folder (default: a temporary one)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary scratch folder")
    parser.add_argument("--inside", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inside:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        if args.lerobot == "0.6.1":
            return inside_06(Path(args.inside))
        from lerobot_checks import inside_main

        return inside_main(Path(args.inside), run_check)
    return host_main(args)


if __name__ == "__main__":
    sys.exit(main())
