"""The store of every task's online state: loaded on first use, saved back, bounded in memory.

Task names are free text (a backbone such as LingBot-VA takes any prompt as its task), and
each task's state is one file (`wcd.online.persist`), named by `task_filename`. A file that
cannot be read back (truncated, not safetensors, a broken header, the header of another task) is
renamed to ``<file>.corrupt-<UTC time>`` with one logged warning, and the task starts afresh. A
file written for other feature sizes or by a newer format is left alone and the task is refused
with a ValueError (it belongs to another backbone or version, not to the bin).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
import threading
import time
from collections import OrderedDict
from pathlib import Path

from wcd.base.atomic import fsync_folder, remove_stale_temporaries
from wcd.online.persist import (
    CorruptStateError,
    StateSaveError,
    load_state,
    save_state,
    task_filename,
)
from wcd.online.predictor import PredictorConfig
from wcd.online.state import TaskState, check_task_name, short_task

log = logging.getLogger(__name__)

DEFAULT_MAX_TASKS = 256
"""Default bound on the task states a store keeps in memory. Each holds a predictor, its
optimizer and a replay buffer, so its size grows with the buffer's rows (up to
`PredictorConfig.capacity`) and the backbone's feature sizes."""


class TaskStateStore:
    """Task states keyed by task, shared by every planner (or server session) that uses it.

    With a directory, a task's state is loaded from `<directory>/<task file>` on first use and
    written back by `save`; without one, states live in memory only. Nothing is read when the
    store is opened, so a folder of thousands of tasks opens at once.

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
        backbone_sha256: the weights digest of the backbone whose features the predictors
            learn; a saved state that names other weights is refused (two trainings of one
            architecture share the feature sizes, not what the features mean).
    """

    def __init__(
        self,
        config: PredictorConfig,
        dims: tuple[int, int, int],
        directory: str | Path | None = None,
        seed: int = 0,
        max_tasks: int = DEFAULT_MAX_TASKS,
        backbone_sha256: str | None = None,
    ) -> None:
        if max_tasks < 1:
            raise ValueError(f"max_tasks must be >= 1, got {max_tasks}")
        self.backbone_sha256 = backbone_sha256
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

    def path(self, task: str) -> Path:
        if self.directory is None:
            raise ValueError("this store has no directory")
        return self.directory / task_filename(task)

    def get(self, task: str) -> TaskState:
        """The state of `task`: in memory, else from its file, else a new one.

        Raises:
            ValueError: a task name that is empty or longer than `MAX_TASK_NAME_LENGTH`; a file
                written for other feature sizes, a newer format or another predictor target; a new task beyond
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
            state.backbone_sha256 = state.backbone_sha256 or self.backbone_sha256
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
                save_state(state, self.path(name))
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
            state = load_state(path, expected_dims=self.dims)
        except CorruptStateError as exc:
            self._move_aside(path, "corrupt", str(exc))
            return None
        if state.task != task:  # a copied or renamed file: the header decides
            self._move_aside(path, "corrupt", f"{path} holds task {short_task(state.task)}")
            return None
        if self.backbone_sha256 and state.backbone_sha256 not in (None, self.backbone_sha256):
            raise ValueError(
                f"{path}: a predictor trained on the features of the backbone with weights sha256 "
                f"{state.backbone_sha256[:12]}...; this backbone's are {self.backbone_sha256[:12]}"
                "... (use another state directory)"
            )
        if state.config.target != self.config.target:
            # its buffer holds labels of another kind: training on both would mix them
            raise ValueError(
                f"{path}: a predictor trained towards {state.config.target}; this store's "
                f"predictors train towards {self.config.target} (use another state directory)"
            )
        changed = config_changes(state.config, self.config)
        if changed:  # the file's settings would win, and the ones asked for do nothing
            raise ValueError(
                f"{path}: a predictor saved with other settings ({changed}); pass the same "
                "predictor settings, or use another state directory"
            )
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
                save_state(self._states[name], self.path(name))
            except Exception as exc:  # keep it in memory rather than lose its rows
                log.warning(
                    "wcd state: could not save task %s to unload it (%s: %s); it stays in memory",
                    short_task(name),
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


def config_changes(saved: PredictorConfig, asked: PredictorConfig) -> str:
    """The fields where `asked` differs from `saved`, as ``name saved -> asked``; '' if none."""
    a, b = dataclasses.asdict(saved), dataclasses.asdict(asked)
    return ", ".join(f"{k} {a[k]!r} -> {b[k]!r}" for k in a if a[k] != b[k])
