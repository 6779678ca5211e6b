"""``wcd progress-head``: train a demonstration-progress head on a backbone's latents.

    wcd progress-head --data data/mt10 --out runs/progress-head.safetensors
    wcd progress-head --data data/mt10 --checkpoint runs/tiny-mt10 \\
        --out runs/progress-head.safetensors --head.steps 5000

The head (`wcd.scores.demo_progress`) learns from the demonstrations alone where in its
demonstration a latent frame lies (no environment reward), over the latents of the TinyWAM of
``--checkpoint`` (default: the shipped reference) and with its task order. It is written as
FILE and FILE's ``.json`` beside it, which hold the held-out accuracy. The selectors
demo-progress and wcd-progress read it: ``wcd eval --sweep.planner.progress_head FILE``,
``wcd serve --planner.progress_head FILE``, and ``wcd testbed score ROOT --progress-head FILE``
measures it offline. Every ``--head.*`` option is a field of
`wcd.scores.demo_progress.ProgressHeadConfig`, every ``--dataset.*`` one of `wcd.data.DataConfig`.
"""

from __future__ import annotations

import argparse
import time

from wcd.cli import UserError, parsed_config
from wcd.config import add_config_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd progress-head``."""
    from wcd.data.config import DataConfig
    from wcd.scores.demo_progress import ProgressHeadConfig

    parser.add_argument(
        "--data", required=True, help="a LeRobot v3.0 dataset folder of demonstrations"
    )
    parser.add_argument(
        "--checkpoint", default=None, help="a TinyWAM folder [default: the reference checkpoint]"
    )
    parser.add_argument(
        "--out", required=True, help="the head file, NAME.safetensors (NAME.json goes beside it)"
    )
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads [default: torch's choice]"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    add_config_args(parser, ProgressHeadConfig, "head")
    add_config_args(parser, DataConfig, "dataset")


def run(args: argparse.Namespace) -> int:
    """Train and save the head; prints its held-out accuracy and where it is."""
    import torch

    from wcd.data.config import DataConfig
    from wcd.scores.demo_progress import ProgressHeadConfig, head_files, save_progress_head
    from wcd.scores.demo_progress_train import train_progress_head
    from wcd.wam.tiny import load_model
    from wcd.wam.tiny.batches import load_demos

    cfg = parsed_config(ProgressHeadConfig, args, "head")
    data_cfg = parsed_config(DataConfig, args, "dataset")
    try:
        weights, meta = head_files(args.out)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if args.threads is not None:
        torch.set_num_threads(max(1, args.threads))
    try:
        wam = load_model(args.checkpoint)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    t0 = time.perf_counter()
    try:
        from wcd.data import DemoDataset

        demos = load_demos(
            DemoDataset(args.data, config=data_cfg),
            wam.tasks,
            progress=not args.no_progress,
            image_size=wam.spec.frame_shape[0],
        )
    except Exception as exc:  # a missing or malformed folder: one line, not a traceback
        raise UserError(f"cannot read the dataset {args.data}: {exc}") from None
    print(
        f"loaded {demos.n_episodes} episodes, {len(demos.frames)} frames "
        f"in {time.perf_counter() - t0:.0f} s"
    )
    head, accuracy = train_progress_head(wam, demos, cfg, progress=not args.no_progress)
    extra = {
        "backbone": wam.spec.name,
        "checkpoint": args.checkpoint,
        "dataset": str(args.data),
        "episodes": demos.n_episodes,
    }
    save_progress_head(head, weights, cfg, accuracy, extra)
    print(
        f"held out {accuracy['val_episodes']} episodes: progress MSE {accuracy['val_mse']:.4f}, "
        f"within-episode Spearman {accuracy['val_spearman']:+.3f}"
    )
    print(f"head written to {weights} and {meta}")
    return 0
