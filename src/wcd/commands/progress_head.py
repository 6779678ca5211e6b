"""``wcd progress-head``: train a demonstration-progress head on a backbone's latents.

    wcd progress-head --data data/mt10-ws-200 --out runs/progress-head.safetensors
    wcd progress-head --data data/mt10 --checkpoint mt10 \\
        --out runs/progress-head.safetensors --head.steps 5000

The head (`wcd.scores.demo_progress`) learns from the demonstrations alone where in its
demonstration a latent frame lies (no environment reward), over the latents of the TinyWAM of
``--checkpoint`` (default: the shipped reference) and with its task order. It is written as
FILE and FILE's ``.json`` beside it, which hold the held-out accuracy. The selectors
demo-progress and wcd-progress read it: ``wcd eval --sweep.planner.progress_head FILE``,
``wcd serve --planner.progress_head FILE``, and ``wcd testbed score ROOT --progress_head FILE``
measures it offline. Every ``--head.*`` option is a field of
`wcd.scores.demo_progress.ProgressHeadConfig`, every ``--dataset.*`` one of `wcd.data.DataConfig`.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field

from wcd.cli import UserError, parsed_config
from wcd.config import add_config_args
from wcd.data.config import DataConfig
from wcd.scores.demo_progress import ProgressHeadConfig


@dataclass(frozen=True)
class ProgressHeadArgs:
    """Options of ``wcd progress-head``."""

    data: str
    """A LeRobot v3.0 dataset folder of demonstrations."""
    out: str
    """The head file, NAME.safetensors (NAME.json goes beside it)."""
    checkpoint: str | None = None
    """A TinyWAM folder or a shipped checkpoint's name (mt10-workspace, mt10, mt50); None: the
    reference, mt10-workspace."""
    threads: int | None = None
    """Torch threads; None: torch's choice."""
    no_progress: bool = False
    """Hide the progress bars."""
    head: ProgressHeadConfig = field(default_factory=ProgressHeadConfig)
    """The head and its training."""
    dataset: DataConfig = field(default_factory=DataConfig)
    """Which features of the dataset are the image, state and action."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd progress-head``."""
    add_config_args(parser, ProgressHeadArgs)


def run(args: argparse.Namespace) -> int:
    """Train and save the head; prints its held-out accuracy and where it is."""
    import torch

    from wcd.scores.demo_progress import head_files, save_progress_head
    from wcd.scores.demo_progress_train import train_progress_head
    from wcd.wam.tiny import load_model
    from wcd.wam.tiny.batches import load_demos
    from wcd.wam.tiny.checkpoint import REFERENCE

    opts = parsed_config(ProgressHeadArgs, args)
    cfg, data_cfg = opts.head, opts.dataset
    try:
        weights, meta = head_files(opts.out)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if opts.threads is not None:
        torch.set_num_threads(max(1, opts.threads))
    try:
        wam = load_model(opts.checkpoint)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    t0 = time.perf_counter()
    try:
        from wcd.data import DemoDataset

        demos = load_demos(
            DemoDataset(opts.data, config=data_cfg),
            wam.tasks,
            progress=not opts.no_progress,
            image_size=wam.spec.frame_shape[0],
        )
    except Exception as exc:  # a missing or malformed folder: one line, not a traceback
        raise UserError(f"cannot read the dataset {opts.data}: {exc}") from None
    print(
        f"loaded {demos.n_episodes} episodes, {len(demos.frames)} frames "
        f"in {time.perf_counter() - t0:.0f} s"
    )
    head, accuracy = train_progress_head(wam, demos, cfg, progress=not opts.no_progress)
    extra = {
        "backbone": wam.spec.name,
        "checkpoint": opts.checkpoint or REFERENCE,
        "dataset": str(opts.data),
        "episodes": demos.n_episodes,
    }
    save_progress_head(head, weights, cfg, accuracy, extra)
    print(
        f"held out {accuracy['val_episodes']} episodes: progress MSE {accuracy['val_mse']:.4f}, "
        f"within-episode Spearman {accuracy['val_spearman']:+.3f}"
    )
    print(f"head written to {weights} and {meta}")
    return 0
