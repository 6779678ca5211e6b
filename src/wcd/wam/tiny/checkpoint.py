"""TinyWAM's files: the saved model, and the resumable state of a training run.

A saved model is a folder with `WEIGHTS_FILE` (weights and statistics) and `CONFIG_FILE` (the
architecture plus metadata): `save_model`, `load_config`, `load_net`, `load_model`.

A run folder holds `STATE_FILE` (weights, EMA weights, optimizer moments) with `STATE_META`
(stage, step, history, configs), written together as one unit, and `LOG_FILE`, one JSON record
per validation. `load_state` rebuilds exactly what `save_state` wrote, so a resumed run continues
bit for bit where the saved one stopped.
"""

from __future__ import annotations

import json
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import Tensor

from wcd.base.atomic import atomic_write, atomic_write_folder, atomic_write_with
from wcd.config import from_dict, to_dict
from wcd.wam.tiny.model import TinyWAM, TinyWAMConfig, TinyWAMNet
from wcd.wam.tiny.train_config import TrainConfig

STAGE_PARTS = {"ae": ("encoder", "decoder"), "wam": ("context", "video", "action")}
STATE_FILE = "train_state.safetensors"
STATE_META = "train_state.json"
LOG_FILE = "log.jsonl"
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
SAVE_ID = "save_id"
"""The key of the id that ties a saved model's weights to its config (`save_model`)."""
REFERENCE_DIR = Path(__file__).parent / "reference"
"""The reference checkpoint shipped with the package (trained on Meta-World MT10)."""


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
    """The `TinyWAM` saved in `directory` (default: the shipped reference checkpoint)."""
    directory = REFERENCE_DIR if directory is None else Path(directory)
    if not (directory / WEIGHTS_FILE).exists():
        raise FileNotFoundError(f"no TinyWAM checkpoint in {directory} ({WEIGHTS_FILE} missing)")
    _, meta = load_config(directory)
    camera = meta.get("dataset", {}).get("camera")
    return TinyWAM(load_net(directory), name=f"tiny-wam:{directory.name}", camera=camera)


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


def make_optimizer(net: TinyWAMNet, stage: str, cfg: TrainConfig) -> torch.optim.Optimizer:
    """AdamW over the parameters of `stage` (the trainer sets the learning rate of each step)."""
    params = [p for _, p in stage_params(net, stage)]
    lr = cfg.ae_lr if stage == "ae" else cfg.wam_lr
    return torch.optim.AdamW(params, lr=lr, weight_decay=cfg.weight_decay)


def save_state(
    state: TrainState, directory: Path, model_cfg: TinyWAMConfig, cfg: TrainConfig
) -> None:
    """Write the resumable state (`STATE_FILE` tensors, `STATE_META` JSON) as one unit.

    The two files must agree (tensors of step k with the JSON of step k), so `directory` is
    replaced whole by a copy holding both (`atomic_write_folder`, its other files carried over
    as hard links): a crash at any point leaves the previous pair or the new one.
    """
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
    }

    def write(folder: Path) -> None:
        save_file(tensors, str(folder / STATE_FILE))
        (folder / STATE_META).write_text(json.dumps(meta, indent=1))

    atomic_write_folder(directory, write, keep_other_entries=True)


def append_log(directory: Path, record: dict[str, Any]) -> None:
    """Append one validation record to the run's log; opened per record because checkpoint
    writes replace the run folder, so a handle held across them could point at an old copy."""
    with (directory / LOG_FILE).open("a") as fh:
        fh.write(json.dumps(record) + "\n")


def load_state(directory: Path) -> tuple[TrainState, TinyWAMConfig, TrainConfig]:
    """Inverse of `save_state`."""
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
    )
    return state, model_cfg, cfg
