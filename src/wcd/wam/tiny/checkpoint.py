"""TinyWAM's files: the saved model, and the resumable state of a training run.

A saved model is a folder with `WEIGHTS_FILE` (weights and statistics) and `CONFIG_FILE` (the
architecture plus metadata): `save_model`, `load_config`, `load_net`, `load_model`.

A run folder (`wcd train --out RUN`) holds::

    RUN/log.jsonl                        one JSON record per validation (LOG_FILE)
    RUN/checkpoints/ae-003000/           the resumable state after a step: STATE_FILE (weights,
    RUN/checkpoints/wam-000500/            EMA weights, optimizer moments) and STATE_META (stage,
                                           step, history, configs), written once, never changed
    RUN/checkpoints/last.json            {"checkpoint": "wam-000500", ...}: the last complete one
    RUN/snapshots/<m>min/                models exported during training (`snapshot_minutes`)
    RUN/model.safetensors, config.json   the final model (`save_model`)

A step folder is filled under a temporary name and renamed into place once all its files are
on the disk (`atomic_create_folder`); only then is the pointer rewritten (`atomic_write_json`),
and only after that are the folders beyond `TrainConfig.keep_checkpoints` deleted. So a crash at
any point leaves the pointer naming a complete folder, the previous one or the new one, and
resuming reads the pointer (`last_checkpoint`). What a dead writer leaves (a temporary folder,
or a step folder renamed in but never pointed to) is removed by `clean_checkpoints` before a run
resumes. The pointer is a JSON file rather than a `last` symbolic link (LeRobot's layout)
because it is written by the same atomic file writer as every other small file, survives copies
and file systems that drop links, and says which stage and step it names.

`load_state` rebuilds exactly what `save_state` wrote, so a resumed run continues bit for bit
where the saved one stopped.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import secrets
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import Tensor

from wcd.base.atomic import (
    atomic_create_folder,
    atomic_write,
    atomic_write_json,
    atomic_write_with,
    remove_stale_temporaries,
)
from wcd.base.rendering import rendering_options
from wcd.config import from_dict, to_dict
from wcd.wam.tiny.backbone import TinyWAM
from wcd.wam.tiny.model import TinyWAMConfig, TinyWAMNet
from wcd.wam.tiny.train_config import TrainConfig

STAGE_PARTS = {"ae": ("encoder", "decoder"), "wam": ("context", "video", "action")}
STATE_FILE = "train_state.safetensors"
STATE_META = "train_state.json"
LOG_FILE = "log.jsonl"
CHECKPOINTS = "checkpoints"
"""The run's sub-folder of step folders and their pointer."""
LAST = "last.json"
"""The pointer to the last complete step folder, in `CHECKPOINTS`."""
_STEP_FOLDER = re.compile(r"(?P<stage>ae|wam)-(?P<step>[0-9]{6,})")
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
SAVE_ID = "save_id"
"""The key of the id that ties a saved model's weights to its config (`save_model`)."""
REFERENCES: dict[str, Path] = {
    "mt10-workspace": Path(__file__).parent / "reference-mt10-workspace",
    "mt10": Path(__file__).parent / "reference-mt10",
    "mt50": Path(__file__).parent / "reference-mt50",
}
"""The shipped checkpoints by name: ``mt10-workspace`` (the reference: MT10 seen from the
`workspace` camera), ``mt10`` (TinyWAM v2, MT10 from `corner3`, the reference before it) and
``mt50`` (all fifty tasks); docs/model-card.md."""
REFERENCE = "mt10-workspace"
"""The name of the reference: the checkpoint a `checkpoint` of None means."""
REFERENCE_BEFORE_DIGESTS = "mt10"
"""The reference when results did not yet record their weights' digest (until 2026-12-24): what
a `checkpoint` of None in such a record meant (`weights_of_record`)."""
REFERENCE_DIR = REFERENCES[REFERENCE]
"""The reference checkpoint's folder."""


def checkpoint_dir(checkpoint: str | Path | None) -> Path:
    """The folder of a checkpoint argument: None is the reference, an existing folder is itself,
    and a shipped checkpoint's name (`REFERENCES`) is that checkpoint's folder."""
    if checkpoint is None:
        return REFERENCE_DIR
    path = Path(checkpoint)
    if not path.is_dir() and str(checkpoint) in REFERENCES:
        return REFERENCES[str(checkpoint)]
    return path


def weights_file(checkpoint: str | Path | None) -> Path:
    """The weights file of a checkpoint argument (`checkpoint_dir`); FileNotFoundError naming
    the shipped checkpoints where there is none."""
    path = checkpoint_dir(checkpoint) / WEIGHTS_FILE
    if not path.exists():
        raise FileNotFoundError(
            f"no TinyWAM checkpoint in {path.parent} ({WEIGHTS_FILE} missing); "
            f"shipped checkpoints by name: {', '.join(REFERENCES)}"
        )
    return path


def weights_of_record(checkpoint: str | Path | None) -> str:
    """The weights digest a results folder or testbed written before digests were recorded ran
    on, from its `checkpoint`: None then meant `REFERENCE_BEFORE_DIGESTS`, not today's
    reference; a folder or name, the weights it holds today (the best that is known)."""
    return weights_digest(REFERENCE_BEFORE_DIGESTS if checkpoint is None else checkpoint)


def weights_digest(checkpoint: str | Path | None) -> str:
    """sha256 of a checkpoint's weights file (`checkpoint_dir`: None is the reference's): what
    says which backbone a protocol was calibrated for and a results folder ran on."""
    digest = hashlib.sha256()
    with open(weights_file(checkpoint), "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# ---------------------------------------------------------------------------------- the model
def save_model(net: TinyWAMNet, directory: str | Path, extra: dict[str, Any] | None = None) -> None:
    """Write `model.safetensors` (weights and statistics) and `config.json` (architecture plus
    `extra`, e.g. the training config and final losses) into `directory`.

    Each file is replaced atomically (`wcd.base.atomic`): a reader, or a save that fails or is
    killed part-way, never leaves a half-written file, and the previous model stays loadable.
    The config is serialized before anything is written, so a bad `extra` changes nothing. The
    weights go first and the config last; both carry one random save id, so that a save killed
    between the two renames (new weights beside the old config) is refused by `load_net`
    instead of pairing weights with another save's metadata.
    """
    directory = Path(directory)
    save_id = secrets.token_hex(8)
    meta = {"format": "wcd-tiny-wam/1", "save_id": save_id, "model": to_dict(net.cfg)}
    text = json.dumps({**meta, **(extra or {})}, indent=2) + "\n"
    tensors = {k: v.detach().contiguous().clone() for k, v in net.state_dict().items()}
    atomic_write_with(
        directory / WEIGHTS_FILE,
        lambda tmp: save_file(tensors, str(tmp), metadata={SAVE_ID: save_id}),
    )
    atomic_write(directory / CONFIG_FILE, text)


def load_config(directory: str | Path) -> tuple[TinyWAMConfig, dict[str, Any]]:
    """The architecture and the whole JSON metadata of a saved model."""
    meta = json.loads((Path(directory) / CONFIG_FILE).read_text())
    return from_dict(TinyWAMConfig, meta["model"]), meta


def load_net(directory: str | Path) -> TinyWAMNet:
    """A `TinyWAMNet` from a directory written by `save_model`.

    Raises:
        ValueError: the weights and the config come from different saves (one was killed
            between its two files, or finished between this function's two reads: read again).
    """
    cfg, meta = load_config(directory)
    path = Path(directory) / WEIGHTS_FILE
    with safe_open(str(path), framework="pt") as fh:  # tensors and save id from one open
        weights_id = (fh.metadata() or {}).get(SAVE_ID)
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118 (not a dict)
    if weights_id != meta.get(SAVE_ID):
        raise ValueError(
            f"{path} and its {CONFIG_FILE} come from different saves "
            f"({weights_id} and {meta.get(SAVE_ID)}): an interrupted save; save the model again"
        )
    net = TinyWAMNet(cfg)
    net.load_state_dict(tensors)
    return net.eval()


def load_model(directory: str | Path | None = None) -> TinyWAM:
    """The `TinyWAM` saved in `directory` (default: the shipped reference checkpoint; a name of
    `REFERENCES`, e.g. ``"mt50"``: that shipped checkpoint)."""
    directory = weights_file(directory).parent
    _, meta = load_config(directory)
    dataset = meta.get("dataset", {})
    try:
        rendering = rendering_options(dataset.get("rendering") or {})
    except ValueError as exc:  # a damaged record: name the file
        raise ValueError(f"{directory / CONFIG_FILE}: {exc}") from None
    return TinyWAM(
        load_net(directory),
        name=f"tiny-wam:{directory.name}",
        camera=dataset.get("camera"),
        weights_sha256=weights_digest(directory),
        rendering=rendering,
    )


# ---------------------------------------------------------------------------------- training state


def stage_params(net: TinyWAMNet, stage: str) -> list[tuple[str, torch.nn.Parameter]]:
    """The (name, parameter) pairs that `stage` trains: those of its `STAGE_PARTS` modules."""
    return [(n, p) for n, p in net.named_parameters() if n.split(".")[0] in STAGE_PARTS[stage]]


@dataclass
class TrainState:
    """Everything needed to continue a run: weights, EMA weights, optimizer, stage and step."""

    stage: str
    step: int
    net: TinyWAMNet
    ema: dict[str, Tensor]
    optimizer: torch.optim.Optimizer
    history: list[dict[str, Any]] = field(default_factory=list)
    """Validation records so far."""
    wall: float = 0.0
    """Seconds spent training so far (over all sessions of the run)."""
    data: str | None = None
    """The digest of the demonstrations the run trains on (`DemoArrays.digest`; None for a
    state saved before it was recorded)."""


def make_optimizer(net: TinyWAMNet, stage: str, cfg: TrainConfig) -> torch.optim.Optimizer:
    """AdamW over the parameters of `stage` (the trainer sets the learning rate of each step)."""
    params = [p for _, p in stage_params(net, stage)]
    lr = cfg.ae_lr if stage == "ae" else cfg.wam_lr
    return torch.optim.AdamW(params, lr=lr, weight_decay=cfg.weight_decay)


def checkpoint_name(stage: str, step: int) -> str:
    """The step folder of the state after `step` steps of `stage`: ``ae-003000``,
    ``wam-000500``. The stage is in the name because each stage counts its steps from 0 (the
    state that ends the autoencoder stage and the one that starts the WAM stage are two)."""
    return f"{stage}-{step:06d}"


def _order(name: str) -> tuple[int, int] | None:
    """Where a step folder's name sorts in the run (stage, then step); None for other names."""
    match = _STEP_FOLDER.fullmatch(name)
    if match is None:
        return None
    return list(STAGE_PARTS).index(match["stage"]), int(match["step"])


def _before(name: str, at: tuple[int, int]) -> bool:
    order = _order(name)
    return order is not None and order < at


def step_folders(run: Path) -> list[Path]:
    """The run's step folders, oldest first (the complete ones: see `clean_checkpoints`)."""
    try:
        entries = list(os.scandir(run / CHECKPOINTS))
    except FileNotFoundError:
        return []
    named = [(_order(e.name), Path(e.path)) for e in entries if e.is_dir(follow_symlinks=False)]
    return [path for order, path in sorted((o, p) for o, p in named if o is not None)]


def last_checkpoint(run: Path) -> Path | None:
    """The folder of the run's last complete training state, to pass to `load_state`.

    That is the step folder `checkpoints/last.json` names; for a run saved before step folders
    existed, the run folder itself when it holds `STATE_META`; None when the run saved no state.

    Raises:
        ValueError: the pointer is unreadable or names no step folder (edited or damaged by hand:
            the writers never leave it so).
    """
    pointer = run / CHECKPOINTS / LAST
    try:
        name = json.loads(pointer.read_text())["checkpoint"]
    except FileNotFoundError:
        return run if (run / STATE_META).is_file() else None
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{pointer} is not a checkpoint pointer ({exc!r})") from None
    folder = run / CHECKPOINTS / str(name)
    if _order(str(name)) is None or not folder.is_dir():
        raise ValueError(f"{pointer} names {name!r}, which is no step folder of {run}")
    return folder


def clean_checkpoints(run: Path) -> list[Path]:
    """Remove what writers of the run that died left in `checkpoints/`: their temporary
    folders, and the step folders after the one the pointer names (renamed into place, but the
    writer died before the pointer named them; without a pointer, every step folder). Call it
    before a run resumes, while no writer of the run is alive; returns what was removed.
    """
    removed = remove_stale_temporaries(run / CHECKPOINTS)
    last = last_checkpoint(run)
    folders = step_folders(run)
    start = folders.index(last) + 1 if last in folders else 0
    for folder in folders[start:]:
        shutil.rmtree(folder)
        removed.append(folder)
    return removed


def save_state(state: TrainState, run: Path, model_cfg: TinyWAMConfig, cfg: TrainConfig) -> Path:
    """Write the resumable state as the step folder of its stage and step, point the run's
    pointer at it, then delete the step folders older than the newest `cfg.keep_checkpoints`.

    The two files of a step folder must agree (tensors of step k with the JSON of step k), and
    the folder appears only once both are complete (module docstring). A step folder that exists
    already is complete and holds this very state (a resumed run stopped again where it was
    saved; runs are deterministic), so it is pointed to as it is. Returns the step folder.
    """
    if cfg.keep_checkpoints < 1:
        raise ValueError(f"keep_checkpoints must be at least 1, not {cfg.keep_checkpoints}")
    folder = run / CHECKPOINTS / checkpoint_name(state.stage, state.step)
    if not folder.is_dir():
        atomic_create_folder(folder, functools.partial(_write_state, state, model_cfg, cfg))
    pointer = {"checkpoint": folder.name, "stage": state.stage, "step": state.step}
    atomic_write_json(run / CHECKPOINTS / LAST, pointer)
    folders = step_folders(run)
    for old in folders[: max(folders.index(folder) + 1 - cfg.keep_checkpoints, 0)]:
        shutil.rmtree(old)  # older than the pointer's: never read, so its removal may be torn
    return folder


def _write_state(
    state: TrainState, model_cfg: TinyWAMConfig, cfg: TrainConfig, folder: Path
) -> None:
    """Fill a (temporary) step folder with `STATE_FILE` and `STATE_META`."""
    tensors = {
        f"net.{k}": v.detach().clone().contiguous() for k, v in state.net.state_dict().items()
    }
    tensors.update({f"ema.{k}": v.clone().contiguous() for k, v in state.ema.items()})
    opt = state.optimizer.state_dict()
    for idx, st in opt["state"].items():
        for key, val in st.items():
            tensors[f"opt.{idx}.{key}"] = torch.as_tensor(val).clone().contiguous()
    meta = {
        "stage": state.stage,
        "step": state.step,
        "wall": state.wall,
        "history": state.history,
        "param_groups": opt["param_groups"],
        "model": to_dict(model_cfg),
        "train": to_dict(cfg),
        "data": state.data,
    }
    save_file(tensors, str(folder / STATE_FILE))
    (folder / STATE_META).write_text(json.dumps(meta, indent=1))


def append_log(run: Path, record: dict[str, Any]) -> None:
    """Append one validation record to the run's log (opened per record: nothing holds the file
    between validations, and a crash loses at most the line being written)."""
    with (run / LOG_FILE).open("a") as fh:
        fh.write(json.dumps(record) + "\n")


def load_last_good_state(
    run: Path, last: Path
) -> tuple[TrainState, TinyWAMConfig, TrainConfig, Path]:
    """`load_state` of the run's last state `last` (`last_checkpoint`), or, where that folder
    is damaged, of the newest older step folder that loads (the run keeps two for this), with
    a line saying so; the first error where none loads. Also returns the folder loaded."""
    at = _order(last.name)  # None: a run saved before step folders, which has no older one
    older = [f for f in reversed(step_folders(run)) if at is not None and _before(f.name, at)]
    try:
        return (*load_state(last), last)
    except Exception as first:  # a missing or damaged file: an older folder may still load
        for folder in older:
            try:
                loaded = load_state(folder)
            except Exception:
                continue
            print(f"{last} is damaged ({first!r}); resuming from {folder}")
            return (*loaded, folder)
        raise


def load_state(directory: Path) -> tuple[TrainState, TinyWAMConfig, TrainConfig]:
    """Inverse of `save_state`: the state in `directory`, a step folder (`last_checkpoint`)."""
    meta = json.loads((directory / STATE_META).read_text())
    tensors = load_file(str(directory / STATE_FILE))
    model_cfg = from_dict(TinyWAMConfig, meta["model"])
    # a state saved before the detail weighting existed trained its autoencoder on a plain MSE
    cfg = from_dict(TrainConfig, {"ae_detail": 0.0, **meta["train"]})
    net = TinyWAMNet(model_cfg)
    net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
    ema = {k[4:]: v for k, v in tensors.items() if k.startswith("ema.")}
    optimizer = make_optimizer(net, meta["stage"], cfg)
    opt_state: dict[int, dict[str, Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, idx, key = k.split(".", 2)
            opt_state.setdefault(int(idx), {})[key] = v
    optimizer.load_state_dict({"state": opt_state, "param_groups": meta["param_groups"]})
    state = TrainState(
        stage=meta["stage"],
        step=meta["step"],
        net=net,
        ema=ema,
        optimizer=optimizer,
        history=meta["history"],
        wall=meta["wall"],
        data=meta.get("data"),
    )
    return state, model_cfg, cfg
