"""``wcd train``: train the built-in World Action Model (TinyWAM) from a demonstrations folder.

Example (the reference checkpoint's recipe; see docs/model-card.md)::

    wcd train --data data/mt10-ws-200 --out runs/tiny-ws-200 --train.action_target expert \
        --train.action_cond_noise 0.0 --train.threads 2 --export runs/export

Stages: the autoencoder, then the video and action flows. The run folder holds the resumable
state as immutable step folders (``checkpoints/wam-000500/``, one every
``--train.checkpoint_every`` steps, the newest ``--train.keep_checkpoints`` kept) with
``checkpoints/last.json`` naming the last complete one, ``log.jsonl`` (training and validation
losses) and, at the end, the model (``model.safetensors`` + ``config.json``), each file written
atomically. ``--resume`` continues an interrupted run from the step folder the pointer names and
gives the same model as an uninterrupted run; a crash during a save leaves the previous one.
Every ``--train.*`` option is a field of `wcd.wam.tiny.train.TrainConfig`, every ``--model.*``
one of `TinyWAMConfig`.

``--data`` may also be any other LeRobot v3.0 dataset, its camera stored as images or as video:
``--dataset.*`` (the fields of `wcd.data.DataConfig`) name its image, state and action features
where they differ from LeRobot's defaults. The model takes its state and action sizes from the
data, and frames of another size are resized to ``--model.image_size``. See docs/datasets.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from wcd.cli import UserError
from wcd.config import add_config_args, config_from_args, option_given
from wcd.data.config import DataConfig
from wcd.wam.tiny.model import TinyWAMConfig
from wcd.wam.tiny.train import TrainConfig


@dataclass(frozen=True)
class TrainArgs:
    """Options of ``wcd train``."""

    data: str
    """A LeRobot v3.0 dataset folder (e.g. from `wcd collect`)."""
    out: str = "runs/tiny-wam"
    """Run folder."""
    resume: bool = False
    """Continue from the run folder's last saved state."""
    export: str | None = None
    """Also copy the final model (weights and config only) into this folder."""
    no_progress: bool = False
    """Hide the progress bars."""
    dataset: DataConfig = field(default_factory=DataConfig)
    """Which features of the dataset are the image, state and action."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """The training run."""
    model: TinyWAMConfig = field(default_factory=TinyWAMConfig)
    """The model."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd train``."""
    add_config_args(parser, TrainArgs)


def run(args: argparse.Namespace) -> int:
    """Train; prints the final validation losses and where the model is."""
    import torch

    from wcd.wam.tiny.batches import load_demos
    from wcd.wam.tiny.checkpoint import CONFIG_FILE, WEIGHTS_FILE, last_checkpoint
    from wcd.wam.tiny.train import train

    try:
        opts = config_from_args(TrainArgs, args)
    except (TypeError, ValueError) as exc:
        raise UserError(str(exc)) from None
    cfg, model_cfg, data_cfg = opts.train, opts.model, opts.dataset
    torch.set_num_threads(cfg.threads)
    out = Path(opts.out)
    if not opts.resume and last_checkpoint(out) is not None:
        raise UserError(
            f"{out} already holds a run: pass --resume to continue it, or another --out"
        )
    try:
        from wcd.data import DemoDataset

        dataset = DemoDataset(opts.data, config=data_cfg)
        tasks = model_cfg.tasks if option_given(args, "model.tasks") else None
        t0 = time.perf_counter()
        demos = load_demos(
            dataset,
            tasks,
            cfg.action_target,
            progress=not opts.no_progress,
            image_size=model_cfg.image_size,
        )
    except Exception as exc:  # a missing or malformed folder: one line, not a traceback
        raise UserError(f"cannot read the dataset {opts.data}: {exc}") from None
    print(
        f"loaded {demos.n_episodes} episodes ({int(demos.hard.sum())} hard), "
        f"{len(demos.frames)} frames, tasks: {', '.join(demos.tasks)} "
        f"in {time.perf_counter() - t0:.0f} s"
    )
    # the data fixes the tasks and the state and action sizes: anything else cannot train
    model_cfg = dataclasses.replace(
        model_cfg,
        tasks=demos.tasks,
        state_dim=int(demos.states.shape[1]),
        action_dim=int(demos.actions[0].shape[1]),
    )
    try:
        meta = {"dataset": {"root": str(opts.data), **dataset.wcd, "rendering": dataset.rendering}}
        train(
            demos,
            cfg,
            out,
            model_cfg,
            resume=opts.resume,
            progress=not opts.no_progress,
            meta=meta,
        )
    except (ValueError, FloatingPointError, OSError) as exc:  # e.g. a damaged step folder
        raise UserError(str(exc)) from None
    print(f"model written to {out / WEIGHTS_FILE} and {out / CONFIG_FILE}")
    if opts.export:
        dest = Path(opts.export)
        dest.mkdir(parents=True, exist_ok=True)
        for name in (WEIGHTS_FILE, CONFIG_FILE):
            shutil.copyfile(out / name, dest / name)
        print(f"exported to {dest}")
    return 0
