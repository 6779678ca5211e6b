"""Check wcd's LeRobot v3.0 datasets with LeRobot 0.4.4's own code, and wcd train on LeRobot's.

    python3 scripts/check_lerobot.py [--venv /tmp/wcd-lerobot-venv] [--work DIR] [--keep]

1. Builds (or reuses) a scratch virtual environment with LeRobot 0.4.4.
2. Collects a small real dataset with ``wcd collect`` (2 tasks x 2 episodes).
3. In the venv, with LeRobot's code: loads it with ``delta_timestamps`` (chunk padding at the
   episode end, success on the last row), runs ``aggregate_datasets``, ``delete_episodes`` and
   ``split_dataset`` on it, normalizes a batch with QUANTILES from its stats, rebuilds its
   info.json from LeRobot's template (dropping the keys LeRobot does not know) and reopens it
   with wcd, then writes two datasets with LeRobot's writer (``LeRobotDataset.create`` +
   ``add_frame`` + ``save_episode``): one with a video camera, one with image frames under
   other feature names and another image size.
4. Runs ``wcd train`` for a few steps on the two LeRobot-written datasets and on the dataset
   ``delete_episodes`` produced, without converting them.

Prints one ``PASS name`` or ``FAIL name: reason`` line per check; exits 1 if any failed.

About the environment: LeRobot 0.4.4 declares torch<2.11 and torchvision<0.26. This machine has
torch 2.13 (CPU), and a plain install would pull a multi-GB CUDA torch, so the venv is made with
``--system-site-packages`` (torch, numpy, pyarrow, av come from the main Python) and LeRobot is
installed with ``--no-deps``, plus only the packages its dataset modules import: LeRobot's
declared torch bound is bypassed on purpose. torchvision from PyPI does not load beside torch
2.13 (its compiled operators fail to register), and LeRobot's dataset modules import it only for
``transforms.ToTensor`` (PIL image -> float tensor) and for video decoding. The LeRobot side of
this check therefore runs with a minimal stand-in module that provides ``ToTensor`` and nothing
else; LeRobot itself never decodes a video here (its only decoders are torchcodec and
torchvision), while wcd decodes the LeRobot-written video with PyAV.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LEROBOT = "lerobot==0.4.4"
# what LeRobot's dataset modules import beyond the main Python's packages (found by trying)
LEROBOT_DEPS = [
    "datasets>=4.0.0,<5.0.0",
    "huggingface-hub>=0.34.2,<0.36.0",
    "pandas",
    "jsonlines>=4.0.0,<5.0.0",
    "deepdiff>=7.0.1,<9.0.0",
    "draccus==0.10.0",
    "termcolor>=2.4.0,<4.0.0",
    "packaging>=24.2,<26.0",
    "pyserial>=3.5,<4.0",  # imported by lerobot.processor (the normalizer's package)
]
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


def ensure_venv(venv: Path) -> Path:
    """The venv's python, after creating the venv and installing LeRobot if needed."""
    python = venv / "bin" / "python"
    probe = [str(python), "-c", "import lerobot, datasets, pandas, draccus, deepdiff, jsonlines"]
    if python.exists() and subprocess.run(probe, capture_output=True).returncode == 0:
        return python
    if not python.exists():
        subprocess.run(
            [sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True
        )
    pip = [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    subprocess.run([*pip, "--no-deps", LEROBOT], check=True)
    subprocess.run([*pip, *LEROBOT_DEPS], check=True)
    subprocess.run(probe, check=True)
    return python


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


def host_main(args: argparse.Namespace) -> int:
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="wcd-lerobot-"))
    work.mkdir(parents=True, exist_ok=True)
    results: list[Result] = []
    python: list[Path] = []

    def venv() -> str:
        python.append(ensure_venv(Path(args.venv)))
        return str(python[0])

    run_check(results, "venv with LeRobot 0.4.4", venv)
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
    inside = subprocess.run(
        [str(python[0]), __file__, "--inside", str(work)],
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT / "src"), "HF_HUB_OFFLINE": "1"},
    )
    lerobot_results = work / "lerobot_results.json"
    if lerobot_results.exists():
        results += [
            (str(n), bool(ok), str(d)) for n, ok, d in json.loads(lerobot_results.read_text())
        ]
    if inside.returncode not in (0, 1):
        results.append(("LeRobot checks", False, f"exited {inside.returncode}"))
        print(f"FAIL LeRobot checks: exited {inside.returncode}", flush=True)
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
    print(f"{len(results) - len(failed)} passed, {len(failed)} failed")
    if not args.keep and not args.work:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if failed else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--venv", default="/tmp/wcd-lerobot-venv", help="scratch venv (reused)")
    parser.add_argument("--work", default=None, help="scratch folder (default: a temporary one)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary scratch folder")
    parser.add_argument("--inside", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inside:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from lerobot_checks import inside_main

        return inside_main(Path(args.inside), run_check)
    return host_main(args)


if __name__ == "__main__":
    sys.exit(main())
