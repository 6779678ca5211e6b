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
- Files of the earlier naming (``<prefix>-<32-bit hash>.safetensors``, same content) are renamed
  to the current names when a store is opened on their folder (only their headers are read).
- A file that cannot be read back (truncated, not safetensors, a broken header, the header of
  another task) is renamed to ``<file>.corrupt-<UTC time>`` with one logged warning, and the task
  starts afresh. A file written for other feature sizes or by a newer format is left alone and the
  task is refused with a ValueError (it belongs to another backbone or version, not to the bin).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import Tensor

from wcd.base.atomic import atomic_write_with, fsync_folder, remove_stale_temporaries
from wcd.base.seeds import derive_seed
from wcd.config import from_dict
from wcd.online.buffer import ReplayBuffer
from wcd.online.predictor import OnlinePredictor, PredictorConfig
from wcd.scores.features import Features

log = logging.getLogger(__name__)

FORMAT_VERSION = 1

MAX_TASK_NAME_LENGTH = 4096
"""The longest task name (in characters) a store accepts. The name is written into the file's
header, whose size safetensors caps (100 MB; JSON escapes a character into up to 12 bytes). A
name of a few thousand characters stays far below that whatever its characters are, and is
long enough for an instruction prompt."""

DEFAULT_MAX_TASKS = 256
"""Default bound on the task states a store keeps in memory. Each holds a predictor, its
optimizer and a replay buffer, so its size grows with the buffer's rows (up to
`PredictorConfig.capacity`) and the backbone's feature sizes."""

_PREFIX_LENGTH = 48
"""Characters of the readable prefix of a task's file name (the hash does the distinguishing)."""

_LEGACY_NAME = re.compile(r"[A-Za-z0-9_.-]{0,80}-[0-9a-f]{8}\.safetensors")
"""File names of the earlier scheme (`legacy_task_filename`); never a current name, since a
current name has a hex digit, not a dash, nine characters before its suffix."""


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
        self.predictor = OnlinePredictor(
            config, dynamics_dim, motion_dim, frames, derive_seed(seed, task, "predictor")
        )
        self.buffer = ReplayBuffer(config.capacity, dynamics_dim, motion_dim, frames)
        self.episodes = 0
        """Episodes of this task started with this state."""

    @property
    def warm(self) -> bool:
        """Post-warm: the buffer holds enough labels for the predictor to score candidates."""
        return len(self.buffer) >= self.config.warmup

    def learn(self, features: Features, errors: Tensor) -> float:
        """Add labelled rows to the buffer and train; returns the last training loss."""
        self.buffer.add(features, errors)
        return self.predictor.train(self.buffer)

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


class TaskStateStore:
    """Task states keyed by task, shared by every planner (or server session) that uses it.

    With a directory, a task's state is loaded from `<directory>/<task file>` on first use and
    written back by `save`; without one, states live in memory only. Nothing is read when the
    store is opened (beyond renaming files of the earlier naming scheme), so a folder of
    thousands of tasks opens at once.

    At most `max_tasks` states stay in memory. With a directory, going over it saves the least
    recently used states to their files and drops them from memory; a later `get` loads them
    again, so no row is lost. A state that a planner still holds (a running episode) is never
    dropped, so the bound can be exceeded by the number of tasks in use. Without a directory
    nothing can be dropped, and `get` refuses a new task beyond the bound with a ValueError.

    Thread-safe: the server's worker plans while other threads may read a task's status, so
    every change to the set of states in memory holds one lock (saves of single tasks do not).

    Args:
        config: predictor and buffer settings of new states.
        dims: feature sizes (dynamics, motion, frames) from the backbone.
        directory: where task files live (None: memory only).
        seed: seeds new states.
        max_tasks: the most states kept in memory (>= 1).
    """

    def __init__(
        self,
        config: PredictorConfig,
        dims: tuple[int, int, int],
        directory: str | Path | None = None,
        seed: int = 0,
        max_tasks: int = DEFAULT_MAX_TASKS,
    ) -> None:
        if max_tasks < 1:
            raise ValueError(f"max_tasks must be >= 1, got {max_tasks}")
        self.config = config
        self.dims = dims
        self.directory = None if directory is None else Path(directory)
        self.seed = seed
        self.max_tasks = max_tasks
        # least recently used first
        self._states: OrderedDict[str, TaskState] = OrderedDict()
        self._lock = threading.RLock()
        if self.directory is not None and self.directory.is_dir():
            # the temporaries of saves whose writer died (a live writer's are kept)
            remove_stale_temporaries(self.directory)
            self._rename_legacy_files()

    def path(self, task: str) -> Path:
        if self.directory is None:
            raise ValueError("this store has no directory")
        return self.directory / task_filename(task)

    def get(self, task: str) -> TaskState:
        """The state of `task`: in memory, else from its file, else a new one.

        Raises:
            ValueError: a task name that is empty or longer than `MAX_TASK_NAME_LENGTH`; a file
                written for other feature sizes or a newer format; a new task beyond
                `max_tasks` in a store without a directory.
        """
        check_task_name(task)
        with self._lock:
            state = self._states.get(task)
            if state is not None:
                self._states.move_to_end(task)
                return state
            if self.directory is None and len(self._states) >= self.max_tasks:
                raise ValueError(
                    f"this in-memory task-state store already holds max_tasks={self.max_tasks} "
                    "tasks; give it a directory (least recently used tasks are then saved and "
                    "unloaded) or a larger max_tasks"
                )
            state = self._load(task) if self.directory is not None else None
            if state is None:
                state = TaskState(task, self.config, *self.dims, seed=self.seed)
            self._states[task] = state
            self._evict(keep=task)
            return state

    def save(self, task: str | None = None) -> None:
        """Persist one task's state, or every state in memory (no-op without a directory).

        Each task is tried even when an earlier one fails; a task not in memory was saved when
        it was dropped, so there is nothing to write for it.

        Raises:
            StateSaveError: naming every task that could not be saved (after the others were).
        """
        if self.directory is None:
            return
        with self._lock:
            names = [task] if task is not None else list(self._states)
            states = [(name, self._states.get(name)) for name in names]
        failures: dict[str, BaseException] = {}
        for name, state in states:
            if state is None:
                continue
            try:
                state.save(self.path(name))
            except Exception as exc:  # a full disk, a permission: the other tasks still get saved
                failures[name] = exc
        if failures:
            raise StateSaveError(failures) from next(iter(failures.values()))

    def tasks(self) -> list[str]:
        """The tasks whose state is in memory now (not those only on disk)."""
        with self._lock:
            return sorted(self._states)

    # -- internals ------------------------------------------------------------------------------
    def _load(self, task: str) -> TaskState | None:
        """The saved state of `task`, or None where there is none or its file was unusable."""
        path = self.path(task)
        if not path.exists():
            return None
        try:
            state = TaskState.load(path, expected_dims=self.dims)
        except CorruptStateError as exc:
            self._move_aside(path, "corrupt", str(exc))
            return None
        if state.task != task:  # a copied or renamed file: the header decides
            self._move_aside(path, "corrupt", f"{path} holds task {_short(state.task)}")
            return None
        return state

    def _evict(self, keep: str) -> None:
        """Save and drop least recently used states while more than `max_tasks` are in memory."""
        if self.directory is None:
            return
        for name in list(self._states):
            if len(self._states) <= self.max_tasks:
                return
            if name == keep or self._in_use(name):
                continue
            try:
                self._states[name].save(self.path(name))
            except Exception as exc:  # keep it in memory rather than lose its rows
                log.warning(
                    "wcd state: could not save task %s to unload it (%s: %s); it stays in memory",
                    _short(name),
                    type(exc).__name__,
                    exc,
                )
                continue
            del self._states[name]

    def _in_use(self, task: str) -> bool:
        """Whether anything besides the store holds the task's state (a planner's episode).

        Dropping such a state would let its holder go on learning into an object the store no
        longer saves, while a later `get` loaded a second copy from the file.
        """
        # CPython reference count: the store's dict and getrefcount's own argument make 2
        return sys.getrefcount(self._states[task]) > 2

    def _move_aside(self, path: Path, reason: str, why: str) -> None:
        """Rename an unusable task file to `<file>.<reason>-<UTC time>`, with one warning."""
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        target = path.with_name(f"{path.name}.{reason}-{stamp}")
        n = 1
        while target.exists():
            target = path.with_name(f"{path.name}.{reason}-{stamp}.{n}")
            n += 1
        try:
            os.replace(path, target)
            fsync_folder(path.parent)
        except OSError as exc:
            log.warning(
                "wcd state: %s; could not move it aside (%s), the task starts afresh", why, exc
            )
            return
        log.warning("wcd state: %s; moved it to %s, the task starts afresh", why, target.name)

    def _rename_legacy_files(self) -> None:
        """Rename files of the earlier naming scheme to `task_filename` of the task in their
        header (the content is the same format). Only the headers of those files are read."""
        assert self.directory is not None
        renamed = 0
        for path in sorted(self.directory.iterdir()):
            if not _LEGACY_NAME.fullmatch(path.name) or not path.is_file():
                continue
            try:
                task = read_header(path).get("task")
                if not isinstance(task, str):
                    raise CorruptStateError(f"{path}: not a readable WCD task state (no task)")
                check_task_name(task)
            except ValueError as exc:  # CorruptStateError, or a name over the limit
                self._move_aside(path, "corrupt", str(exc))
                continue
            target = self.path(task)
            if target.exists():  # the task was saved under its current name since
                self._move_aside(path, "superseded", f"{path} is older than {target.name}")
                continue
            os.replace(path, target)
            renamed += 1
        if renamed:
            fsync_folder(self.directory)
            log.info("wcd state: renamed %d task file(s) to the current naming", renamed)
