"""Per-task online state (predictor, optimizer, replay buffer) and its persistence.

What persists across the episodes of a task: the predictor weights, its optimizer moments, its
random stream and the replay buffer. What does not: the backbone cache and the fusion weight,
which reset every episode (they live in the planner).

A state is saved as one safetensors file (tensors plus a JSON header; no pickle) written
atomically by `wcd.base.atomic`: a temporary file in the same folder, flushed and fsynced, then
renamed over the old one. A crash mid-save leaves the previous file intact, and the next store
opened on the folder deletes the dead writer's temporary.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import Tensor

from wcd.base.atomic import atomic_write_with, remove_stale_temporaries
from wcd.base.seeds import derive_seed
from wcd.config import from_dict
from wcd.online.buffer import ReplayBuffer
from wcd.online.predictor import OnlinePredictor, PredictorConfig
from wcd.scores.features import Features

FORMAT_VERSION = 1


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
        """Read a state written by `save`; raises ValueError on a corrupt or mismatched file."""
        path = Path(path)
        try:
            tensors = load_file(str(path))
            with safe_open(str(path), framework="pt") as fh:
                header = json.loads(fh.metadata()["wcd"])
        except (SafetensorError, OSError, KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: not a readable WCD task state ({exc})") from exc
        if header.get("format") != FORMAT_VERSION:
            raise ValueError(f"{path}: unsupported task-state format {header.get('format')!r}")
        dims: tuple[int, int, int] = tuple(header["dims"])
        if expected_dims is not None and dims != tuple(expected_dims):
            raise ValueError(
                f"{path}: saved for feature sizes {dims}, but this backbone produces {tuple(expected_dims)}"
            )
        config = from_dict(PredictorConfig, header["config"])
        state = cls(header["task"], config, *dims, seed=header["seed"])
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


def atomic_save_safetensors(
    tensors: dict[str, Tensor], metadata: dict[str, str], path: Path
) -> None:
    """Write a safetensors file so that `path` is always either the old or the new file."""
    atomic_write_with(path, lambda tmp: save_file(tensors, str(tmp), metadata=metadata))


def task_filename(task: str) -> str:
    """A file name for a task's state: safe characters plus a short hash (distinct tasks never collide)."""
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", task)[:80]
    return f"{safe}-{derive_seed(task) % 16**8:08x}.safetensors"


class TaskStateStore:
    """Task states keyed by task, shared by every planner (or server session) that uses it.

    With a directory, a task's state is loaded from `<directory>/<task file>` on first use and
    written back by `save`; without one, states live in memory only.
    """

    def __init__(
        self,
        config: PredictorConfig,
        dims: tuple[int, int, int],
        directory: str | Path | None = None,
        seed: int = 0,
    ) -> None:
        self.config = config
        self.dims = dims
        self.directory = None if directory is None else Path(directory)
        self.seed = seed
        self._states: dict[str, TaskState] = {}
        if self.directory is not None and self.directory.is_dir():
            # the temporaries of saves whose writer died (a live writer's are kept)
            remove_stale_temporaries(self.directory)

    def path(self, task: str) -> Path:
        if self.directory is None:
            raise ValueError("this store has no directory")
        return self.directory / task_filename(task)

    def get(self, task: str) -> TaskState:
        if task not in self._states:
            if self.directory is not None and self.path(task).exists():
                state = TaskState.load(self.path(task), expected_dims=self.dims)
                if state.task != task:
                    raise ValueError(f"{self.path(task)} holds task {state.task!r}, not {task!r}")
            else:
                state = TaskState(task, self.config, *self.dims, seed=self.seed)
            self._states[task] = state
        return self._states[task]

    def save(self, task: str | None = None) -> None:
        """Persist one task's state, or all of them (no-op without a directory)."""
        if self.directory is None:
            return
        for name in [task] if task is not None else list(self._states):
            self._states[name].save(self.path(name))

    def tasks(self) -> list[str]:
        return sorted(self._states)
