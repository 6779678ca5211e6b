"""Per-task online state (predictor, optimizer, replay buffer) and its persistence.

What persists across the episodes of a task: the predictor weights, its optimizer moments, its
random stream and the replay buffer. What does not: the backbone cache and the fusion weight,
which reset every episode (they live in the planner).

A state is saved as one safetensors file (tensors plus a JSON header; no pickle) written
atomically by `wcd.base.atomic`: a temporary file in the same folder, flushed and fsynced, then
renamed over the old one. A crash mid-save leaves the previous file intact, and the next store
opened on the folder deletes the dead writer's temporary.

Task names are free text (a backbone such as LingBot-VA takes any prompt as its task), so:

- A task's file is ``<prefix>-<sha256>.safetensors``: the prefix is the first characters of the
  name with everything but ``A-Za-z0-9_.-`` replaced (readable only), the SHA-256 of the full
  name makes distinct names distinct files. The header holds the name too and is checked on load.
- A name is at most `MAX_TASK_NAME_LENGTH` characters; `TaskStateStore.get` refuses a longer one
  with a ValueError before anything is created.

The store of all tasks' states, with its handling of old and unreadable files, is
`wcd.online.store`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import Tensor

from wcd.base.atomic import atomic_write_with
from wcd.base.seeds import derive_seed
from wcd.config import from_dict
from wcd.online.buffer import ReplayBuffer
from wcd.online.predictor import OnlinePredictor, PredictorConfig
from wcd.online.training import in_background
from wcd.scores.features import Features

log = logging.getLogger(__name__)

FORMAT_VERSION = 1

MAX_TASK_NAME_LENGTH = 4096
"""The longest task name (in characters) a store accepts. The name is written into the file's
header, whose size safetensors caps (100 MB; JSON escapes a character into up to 12 bytes). A
name of a few thousand characters stays far below that whatever its characters are, and is
long enough for an instruction prompt."""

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
            f"{_short(task)} ({type(exc).__name__}: {exc})" for task, exc in failures.items()
        )
        super().__init__(f"could not save the state of {len(failures)} task(s): {listed}")


def _short(task: str, limit: int = 80) -> str:
    """A task name for a message: its repr, cut to `limit` characters."""
    text = repr(task)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_task_name(task: object) -> str:
    """Return `task` if a store accepts it as a task name, else raise a ValueError saying why."""
    if not isinstance(task, str) or not task:
        raise ValueError("task must be a non-empty string")
    if len(task) > MAX_TASK_NAME_LENGTH:
        raise ValueError(
            f"task name has {len(task)} characters; at most {MAX_TASK_NAME_LENGTH} are accepted"
        )
    return task


TrainingDone = Callable[[float, float], None]
"""Told a finished training's last loss and its seconds (by the thread that ran it)."""


class TaskState:
    """The online state of one task: an `OnlinePredictor` and its `ReplayBuffer`.

    Args:
        task: the task it belongs to.
        config: predictor and buffer settings.
        dynamics_dim, motion_dim, frames: feature and target sizes (from the backbone's spec).
        seed: seeds the predictor's weights and minibatches.
    """

    def __init__(
        self,
        task: str,
        config: PredictorConfig,
        dynamics_dim: int,
        motion_dim: int,
        frames: int,
        seed: int = 0,
    ) -> None:
        self.task = task
        self.config = config
        self.dims = (dynamics_dim, motion_dim, frames)
        self.seed = seed
        self._predictor = OnlinePredictor(
            config, dynamics_dim, motion_dim, frames, derive_seed(seed, task, "predictor")
        )
        self.buffer = ReplayBuffer(config.capacity, dynamics_dim, motion_dim, frames)
        self.episodes = 0
        """Episodes of this task started with this state."""
        self._training: Future[float] | None = None
        self._owed: list[TrainingDone | None] = []

    @property
    def predictor(self) -> OnlinePredictor:
        """The predictor, once any training in the background has finished."""
        self.settle()
        return self._predictor

    def settle(self) -> float:
        """Wait for the training started by `learn_in_background`, if any; returns the seconds
        waited. An exception the training raised is raised here (once)."""
        pending = self._training
        if pending is None:
            return 0.0
        t0 = time.perf_counter()
        try:
            pending.result()
        finally:
            self._training = None
        return time.perf_counter() - t0

    @property
    def warm(self) -> bool:
        """Post-warm: the buffer holds enough labels for the predictor to score candidates."""
        return len(self.buffer) >= self.config.warmup

    def learn(self, features: Features, errors: Tensor) -> float:
        """Add labelled rows to the buffer and train; returns the last training loss."""
        self.settle()
        self.buffer.add(features, errors)
        return self._predictor.train(self.buffer)

    def learn_in_background(
        self, features: Features, errors: Tensor, done: TrainingDone | None = None
    ) -> None:
        """`learn`, with the training in a background thread (`wcd.online.training`).

        The rows are in the buffer when this returns (so `warm` is up to date); reading
        `predictor`, saving, or learning again waits for the training. `done(loss, seconds)` is
        called by the training thread when it finishes.
        """
        self.settle()
        self.buffer.add(features, errors)
        self._train([done], background=True)

    def learn_later(
        self, features: Features, errors: Tensor, done: TrainingDone | None = None
    ) -> None:
        """Add labelled rows now and owe their training until `pay` (a deferred update)."""
        self.settle()
        self.buffer.add(features, errors)
        self._owed.append(done)

    @property
    def owed(self) -> int:
        """Trainings owed by `learn_later` and not started yet."""
        return len(self._owed)

    def pay(self, background: bool) -> None:
        """Start the owed trainings, one per labelled step in order (in a background thread,
        or here)."""
        if self._owed:
            self.settle()
            owed, self._owed = self._owed, []
            self._train(owed, background)

    def _train(self, done: list[TrainingDone | None], background: bool) -> None:
        """One training on the buffer per entry of `done`, each told its loss and seconds."""
        predictor, buffer = self._predictor, self.buffer

        def train() -> float:
            loss = float("nan")
            for callback in done:
                t0 = time.perf_counter()
                loss = predictor.train(buffer)
                if callback is not None:
                    callback(loss, time.perf_counter() - t0)
            return loss

        if background:
            self._training = in_background(train)
        else:
            train()

    # -- persistence --------------------------------------------------------------------------
    def tensors(self) -> dict[str, Tensor]:
        out = {
            f"model.{k}": v.detach().clone() for k, v in self.predictor.model.state_dict().items()
        }
        for i, group_state in self.predictor.optimizer.state_dict()["state"].items():
            for key, value in group_state.items():
                out[f"optim.{i}.{key}"] = torch.as_tensor(value).clone()
        out["rng"] = self.predictor.generator.get_state()
        out.update({f"buffer.{k}": v.contiguous() for k, v in self.buffer.tensors().items()})
        return out

    def metadata(self) -> dict[str, str]:
        header = {
            "format": FORMAT_VERSION,
            "task": self.task,
            "config": asdict(self.config),
            "dims": list(self.dims),
            "seed": self.seed,
            "updates": self.predictor.updates,
            "added": self.buffer.added,
            "episodes": self.episodes,
            # a deferred update's labels whose training has not run: it runs after loading
            "owed": self.owed,
        }
        return {"wcd": json.dumps(header)}

    def save(self, path: str | Path) -> None:
        """Write the state to `path` atomically."""
        atomic_save_safetensors(self.tensors(), self.metadata(), Path(path))

    @classmethod
    def load(cls, path: str | Path, expected_dims: tuple[int, int, int] | None = None) -> TaskState:
        """Read a state written by `save`.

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
            return cls._from_file(path, header, dims)
        except (SafetensorError, OSError, KeyError, TypeError, ValueError, RuntimeError) as exc:
            # a header that parses but does not describe the tensors (or tensors that are cut)
            raise CorruptStateError(f"{path}: not a readable WCD task state ({exc})") from exc

    @classmethod
    def _from_file(
        cls, path: Path, header: dict[str, Any], dims: tuple[int, int, int]
    ) -> TaskState:
        tensors = load_file(str(path))
        config = from_dict(PredictorConfig, header["config"])
        task = header["task"]
        if not isinstance(task, str):
            raise TypeError(f"the task in the header is {type(task).__name__}, not str")
        state = cls(task, config, *dims, seed=int(header["seed"]))
        model_sd = {k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")}
        state.predictor.model.load_state_dict(model_sd)
        optim_sd = state.predictor.optimizer.state_dict()
        per_param: dict[int, dict[str, Tensor]] = {}
        for key, value in tensors.items():
            if key.startswith("optim."):
                _, i, name = key.split(".", 2)
                per_param.setdefault(int(i), {})[name] = value
        optim_sd["state"] = per_param
        state.predictor.optimizer.load_state_dict(optim_sd)
        state.predictor.generator.set_state(tensors["rng"])
        state.predictor.updates = int(header["updates"])
        buf = {k[len("buffer.") :]: v for k, v in tensors.items() if k.startswith("buffer.")}
        state.buffer.load_tensors(buf, int(header["added"]))
        state.episodes = int(header["episodes"])
        state._owed = [None] * int(header.get("owed", 0))
        return state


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


def legacy_task_filename(task: str) -> str:
    """The file name of the earlier scheme: 80 safe characters and a 32-bit hash (which can
    collide). Only used to recognise and rename such files."""
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", task)[:80]
    return f"{safe}-{derive_seed(task) % 16**8:08x}.safetensors"
