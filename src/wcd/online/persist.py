"""The file format of a task's online state: one safetensors file (tensors plus a JSON header;
no pickle), written atomically.

    save_state(state, path)
    state = load_state(path, expected_dims=(dynamics, motion, frames))

The tensors are the predictor's weights (``model.*``), its Adam moments (``optim.<param>.<name>``,
the optimizer's per-parameter state flattened, since safetensors holds flat tensors only), its
random stream (``rng``) and the replay buffer (``buffer.*``); the header holds the format
version, the task, the predictor config, the feature sizes, the seed and the counters.

A file is written by `wcd.base.atomic`: a temporary in the same folder, flushed and fsynced,
then renamed over the old file, so a crash mid-save leaves the previous file intact (the next
store opened on the folder deletes the dead writer's temporary).

A task's file is ``<prefix>-<sha256>.safetensors`` (`task_filename`): the prefix is the first
characters of the name with everything but ``A-Za-z0-9_.-`` replaced (readable only), the
SHA-256 of the full name makes distinct names distinct files. The header holds the name too, and
the store checks it on load.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import Tensor

from wcd.base.atomic import atomic_write_with
from wcd.config import from_dict
from wcd.online.predictor import PredictorConfig
from wcd.online.state import TaskState, short_task

FORMAT_VERSION = 1

_PREFIX_LENGTH = 48
"""Characters of the readable prefix of a task's file name (the hash does the distinguishing)."""


class CorruptStateError(ValueError):
    """A task-state file that cannot be read back: truncated, not safetensors, a broken header."""


class StateSaveError(RuntimeError):
    """`TaskStateStore.save` could not save some tasks (it saved every other one first).

    Attributes:
        failures: {task: the exception its save raised}.
    """

    def __init__(self, failures: dict[str, BaseException]) -> None:
        self.failures = failures
        listed = "; ".join(
            f"{short_task(task)} ({type(exc).__name__}: {exc})" for task, exc in failures.items()
        )
        super().__init__(f"could not save the state of {len(failures)} task(s): {listed}")


def task_filename(task: str) -> str:
    """The file name of a task's state: a readable prefix and the SHA-256 of the whole name.

    Distinct names give distinct files (also on case-insensitive file systems: the digest is
    lowercase hex and differs wherever the names do). Defined for any string; the length limit
    is enforced where states are created (`TaskStateStore.get`).
    """
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", task)[:_PREFIX_LENGTH].lstrip(".") or "task"
    # lone surrogates (possible in a str, not in UTF-8) still hash, to a name of their own
    digest = hashlib.sha256(task.encode("utf-8", "surrogatepass")).hexdigest()
    return f"{safe}-{digest}.safetensors"


def save_state(state: TaskState, path: str | Path) -> None:
    """Write `state` to `path` atomically (after any training of it in another thread)."""
    with state.lock:
        tensors = _tensors(state)
        header = {
            "format": FORMAT_VERSION,
            "task": state.task,
            "config": asdict(state.config),
            "dims": list(state.dims),
            "seed": state.seed,
            "updates": state.predictor.updates,
            "added": state.buffer.added,
            "episodes": state.episodes,
            **({"backbone_sha256": state.backbone_sha256} if state.backbone_sha256 else {}),
        }
    atomic_save_safetensors(tensors, {"wcd": json.dumps(header)}, Path(path))


def load_state(path: str | Path, expected_dims: tuple[int, int, int] | None = None) -> TaskState:
    """Read a state written by `save_state`.

    Raises:
        CorruptStateError: the file cannot be read back (a ValueError).
        ValueError: the file was written for other feature sizes (`expected_dims`) or by a
            newer format.
    """
    path = Path(path)
    header = read_header(path)
    fmt = header.get("format")
    if isinstance(fmt, int) and fmt > FORMAT_VERSION:
        raise ValueError(f"{path}: unsupported task-state format {fmt!r} (a newer version)")
    if fmt != FORMAT_VERSION:
        raise CorruptStateError(f"{path}: not a readable WCD task state (format {fmt!r})")
    try:
        dims = (int(header["dims"][0]), int(header["dims"][1]), int(header["dims"][2]))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise CorruptStateError(f"{path}: not a readable WCD task state ({exc!r})") from exc
    if expected_dims is not None and dims != tuple(expected_dims):
        raise ValueError(
            f"{path}: saved for feature sizes {dims}, but this backbone produces {tuple(expected_dims)}"
        )
    try:
        return _from_file(path, header, dims)
    except (SafetensorError, OSError, KeyError, TypeError, ValueError, RuntimeError) as exc:
        # a header that parses but does not describe the tensors (or tensors that are cut)
        raise CorruptStateError(f"{path}: not a readable WCD task state ({exc})") from exc


def read_header(path: str | Path) -> dict[str, Any]:
    """The JSON header of a task-state file, without reading its tensors.

    Raises:
        CorruptStateError: the file is not a safetensors file with a WCD header.
    """
    try:
        with safe_open(str(path), framework="pt") as fh:
            metadata = fh.metadata()
        header = json.loads(metadata["wcd"])
    except (SafetensorError, OSError, KeyError, TypeError, ValueError) as exc:
        raise CorruptStateError(f"{path}: not a readable WCD task state ({exc})") from exc
    if not isinstance(header, dict):
        raise CorruptStateError(f"{path}: not a readable WCD task state (header is not a map)")
    return header


def atomic_save_safetensors(
    tensors: dict[str, Tensor], metadata: dict[str, str], path: Path
) -> None:
    """Write a safetensors file so that `path` is always either the old or the new file."""
    atomic_write_with(path, lambda tmp: save_file(tensors, str(tmp), metadata=metadata))


def _tensors(state: TaskState) -> dict[str, Tensor]:
    predictor = state.predictor
    out = {f"model.{k}": v.detach().clone() for k, v in predictor.model.state_dict().items()}
    for i, per_param in predictor.optimizer.state_dict()["state"].items():
        for name, value in per_param.items():
            out[f"optim.{i}.{name}"] = torch.as_tensor(value).clone()
    out["rng"] = predictor.generator.get_state()
    out.update({f"buffer.{k}": v.contiguous() for k, v in state.buffer.tensors().items()})
    return out


def _from_file(path: Path, header: dict[str, Any], dims: tuple[int, int, int]) -> TaskState:
    tensors = load_file(str(path))
    config = from_dict(PredictorConfig, header["config"])
    task = header["task"]
    if not isinstance(task, str):
        raise TypeError(f"the task in the header is {type(task).__name__}, not str")
    state = TaskState(task, config, *dims, seed=int(header["seed"]))
    predictor = state.predictor
    predictor.model.load_state_dict(_prefixed(tensors, "model."))
    optim = predictor.optimizer.state_dict()
    per_param: dict[int, dict[str, Tensor]] = {}
    for key, value in _prefixed(tensors, "optim.").items():
        i, name = key.split(".", 1)
        per_param.setdefault(int(i), {})[name] = value
    optim["state"] = per_param
    predictor.optimizer.load_state_dict(optim)
    predictor.generator.set_state(tensors["rng"])
    predictor.updates = int(header["updates"])
    state.buffer.load_tensors(_prefixed(tensors, "buffer."), int(header["added"]))
    state.episodes = int(header["episodes"])
    digest = header.get("backbone_sha256")
    state.backbone_sha256 = None if digest is None else str(digest)
    return state


def _prefixed(tensors: dict[str, Tensor], prefix: str) -> dict[str, Tensor]:
    """The tensors whose key starts with `prefix`, keyed without it."""
    return {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
