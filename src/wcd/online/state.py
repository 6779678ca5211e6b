"""Per-task online state in memory: the predictor, its optimizer and random stream, the replay
buffer, and how many episodes used them.

What persists across the episodes of a task is this state; what does not (the backbone cache,
the fusion weight) lives in the planner and resets every episode. When a state trains is the
planner's updater's business (`wcd.online.updater`); how it is written to a file,
`wcd.online.persist`; the store of every task's state, `wcd.online.store`.

Task names are free text (a backbone such as LingBot-VA takes any prompt as its task), at most
`MAX_TASK_NAME_LENGTH` characters (`check_task_name`).
"""

from __future__ import annotations

import threading

from torch import Tensor

from wcd.base.seeds import derive_seed
from wcd.online.buffer import ReplayBuffer
from wcd.online.predictor import OnlinePredictor, PredictorConfig
from wcd.scores.features import Features

MAX_TASK_NAME_LENGTH = 4096
"""The longest task name (in characters) a store accepts. The name is written into the file's
header, whose size safetensors caps (100 MB; JSON escapes a character into up to 12 bytes). A
name of a few thousand characters stays far below that whatever its characters are, and is
long enough for an instruction prompt."""


def check_task_name(task: object) -> str:
    """Return `task` if a store accepts it as a task name, else raise a ValueError saying why."""
    if not isinstance(task, str) or not task:
        raise ValueError("task must be a non-empty string")
    if len(task) > MAX_TASK_NAME_LENGTH:
        raise ValueError(
            f"task name has {len(task)} characters; at most {MAX_TASK_NAME_LENGTH} are accepted"
        )
    return task


def short_task(task: str, limit: int = 80) -> str:
    """A task name for a message: its repr, cut to `limit` characters."""
    text = repr(task)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class TaskState:
    """The online state of one task: an `OnlinePredictor` and its `ReplayBuffer`.

    Planners that share a task (a server's sessions) share its state, and a deferred update
    trains it in another thread: `lock` is held by every change to the predictor or the buffer
    and by every read of the predictor's weights (`add`, `train`, `score`, saving).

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
        self.backbone_sha256: str | None = None
        """The weights digest of the backbone whose features it learned (set by its store; None:
        not known, as in files saved before it was recorded)."""
        self.lock = threading.Lock()

    @property
    def warm(self) -> bool:
        """Post-warm: the buffer holds enough labels for the predictor to score candidates."""
        return len(self.buffer) >= self.config.warmup

    def add(self, features: Features, errors: Tensor) -> None:
        """Add labelled rows ([B] features, [B, K] per-frame errors) to the buffer."""
        with self.lock:
            self.buffer.add(features, errors)

    def train(self) -> float:
        """One training of the predictor on the buffer; returns its last loss."""
        with self.lock:
            return self.predictor.train(self.buffer)

    def learn(self, features: Features, errors: Tensor) -> float:
        """`add`, then `train`: the inline update of one label."""
        self.add(features, errors)
        return self.train()

    def score(self, features: Features) -> Tensor:
        """[N] the predictor's video score of N candidates' features."""
        with self.lock:
            return self.predictor.score(features)
