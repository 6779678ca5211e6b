"""Fixtures of the evaluation tests: a TinyWAM checkpoint and a quick sweep configuration."""

from __future__ import annotations

from pathlib import Path

import pytest

QUICK_TASKS = ("drawer-close", "reach")


def quick_checkpoint(root: Path) -> str | None:
    """The shipped reference checkpoint if it is there (None), else a freshly initialized
    TinyWAM of the quick tasks saved under `root` (the harness does not care how good it is)."""
    from wcd.wam.tiny import REFERENCE_DIR

    if (REFERENCE_DIR / "model.safetensors").exists():
        return None
    import torch

    from wcd.wam.tiny import TinyWAMConfig, TinyWAMNet, save_model

    path = root / "tiny-wam"
    if not (path / "model.safetensors").exists():
        torch.manual_seed(0)
        save_model(TinyWAMNet(TinyWAMConfig(tasks=QUICK_TASKS)), path)
    return str(path)


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> str | None:
    return quick_checkpoint(tmp_path_factory.mktemp("wam"))


def quick_args(checkpoint: str | None, episodes: int = 2) -> list[str]:
    """`wcd eval` options of the quick configuration: 2 tasks, 4 variants, N = 2, 16 steps."""
    args = [
        "--sweep.tasks",
        ",".join(QUICK_TASKS),
        "--sweep.variants",
        "base,random,wcd,oracle",
        "--sweep.n",
        "2",
        "--sweep.episodes",
        str(episodes),
        "--sweep.max_steps",
        "16",
        "--sweep.pilot_seeds",
        "1",
        "--sweep.pilot_prefixes",
        "1",
        "--sweep.pilot_n",
        "2",
        "--sweep.expert_episodes",
        "2",
        # a tiny warm-up so the post-warm phase (predictor scores) is exercised
        "--sweep.planner.predictor.warmup",
        "2",
    ]
    if checkpoint is not None:
        args += ["--sweep.checkpoint", checkpoint]
    return args


def quick_config(checkpoint: str | None, episodes: int = 2):
    """The SweepConfig of `quick_args`."""
    import argparse

    from wcd.commands import eval as eval_cmd
    from wcd.config import config_from_args
    from wcd.eval.config import SweepConfig

    parser = argparse.ArgumentParser()
    eval_cmd.add_arguments(parser)
    ns = parser.parse_args(["--out", "unused", *quick_args(checkpoint, episodes)])
    return config_from_args(SweepConfig, ns, "sweep")


def comparable(rec: dict) -> dict:
    """An episode line without what legitimately differs between runs (timings, pid)."""
    out = {k: v for k, v in rec.items() if k not in ("seconds", "pid")}
    out["decisions"] = [
        {k: v for k, v in d.items() if k != "timings"} for d in rec.get("decisions", [])
    ]
    return out
