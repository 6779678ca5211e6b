"""The server's budget of task-state files on disk.

A backbone that takes any prompt as its task (LingBot-VA) makes every new prompt a new task,
and every task a file in ``state_dir`` once it is saved (at the end of its session, or of the
server, also without any feedback). `TaskStateStore.max_tasks` bounds what is in memory, not
what is on disk: 3,000 resets with new prompts left 3,000 files. `BudgetedTaskStore` refuses a
new task instead, once the folder holds `ServerConfig.max_task_files` task files (counting
the new tasks in memory that are not saved yet) or `ServerConfig.max_task_bytes` bytes.

Refusing, not evicting: a task's file holds what its predictor learned, and deleting the least
recently used one to make room for a stranger's prompt would let any client erase what the
robots taught the server. A task that has a file or a state in memory is never refused, so
the tasks in use keep working; making room is the operator's decision (move files out of the
folder, or raise the budget). The refusal reaches the client as ``bad_request`` naming the
option, before anything is created for the task.
"""

from __future__ import annotations

from pathlib import Path

from wcd.online.predictor import PredictorConfig
from wcd.online.state import TaskState
from wcd.online.store import TaskStateStore

SUFFIX = ".safetensors"
"""Task files end so (`wcd.online.persist.task_filename`); renamed-aside files do not."""


class TaskBudgetError(ValueError):
    """A new task refused because the state folder is at its budget."""


class BudgetedTaskStore(TaskStateStore):
    """A `TaskStateStore` that refuses new tasks beyond a budget of files and bytes on disk.

    Args:
        config, dims, directory, seed, backbone_sha256: as `TaskStateStore`'s.
        max_files: most task files (0: no bound), counting new tasks in memory not saved yet.
        max_bytes: most bytes of task files on disk (0: no bound). A task already admitted
            still grows its file with its buffer, so the folder can exceed this by that growth.
    """

    def __init__(
        self,
        config: PredictorConfig,
        dims: tuple[int, int, int],
        directory: str | Path | None,
        seed: int,
        max_files: int,
        max_bytes: int,
        backbone_sha256: str | None = None,
    ) -> None:
        super().__init__(
            config, dims, directory=directory, seed=seed, backbone_sha256=backbone_sha256
        )
        self.max_files = max_files
        self.max_bytes = max_bytes

    def get(self, task: str) -> TaskState:
        """The state of `task` (see `TaskStateStore.get`); a new one only within the budget.

        Raises:
            TaskBudgetError: a task with neither a state in memory nor a file, while the folder
                is at its budget (a ValueError, refused as ``bad_request`` by the server).
        """
        if self.directory is not None and (self.max_files or self.max_bytes):
            self._check_budget(task)
        return super().get(task)

    def usage(self) -> tuple[int, int]:
        """Task files (on disk, or in memory and not saved yet) and their bytes on disk."""
        if self.directory is None or not self.directory.is_dir():
            return len(self.tasks()), 0
        names, size = set(), 0
        for path in self.directory.iterdir():
            if path.name.endswith(SUFFIX):
                try:
                    size += path.stat().st_size
                except OSError:  # removed meanwhile
                    continue
                names.add(path.name)
        names.update(self.path(t).name for t in self.tasks())
        return len(names), size

    def _check_budget(self, task: str) -> None:
        if task in self.tasks() or self.path(task).exists():
            return  # a task the server already has: never refused
        files, size = self.usage()
        if self.max_files and files >= self.max_files:
            raise TaskBudgetError(
                f"the task-state folder already holds {files} tasks (max_task_files="
                f"{self.max_files}); a new task is refused, the tasks there keep working "
                "(raise --server.max_task_files, or move task files out of the folder)"
            )
        if self.max_bytes and size >= self.max_bytes:
            raise TaskBudgetError(
                f"the task-state folder already holds {size} bytes (max_task_bytes="
                f"{self.max_bytes}); a new task is refused, the tasks there keep working "
                "(raise --server.max_task_bytes, or move task files out of the folder)"
            )
