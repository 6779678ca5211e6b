"""Demonstration progress: how far through a demonstration of its task a latent frame looks.

    head = load_progress_head("runs/progress-head.safetensors", wam)   # checked against wam
    s = demo_progress(head, candidates.video, "drawer-close")          # [N], lower: further

A `ProgressHead` is trained on demonstrations alone, no environment reward
(`wcd.scores.demo_progress_train`, ``wcd progress-head``): every frame of an expert episode of
T actions is labelled t / T, the fraction of the demonstration elapsed when it was seen, and the
head regresses it from the frame's latent (the backbone's own encoder E) and the task. At
decision time it reads each candidate's *imagined* last latent frame, and the score is minus
that progress, so the candidate whose imagined future looks furthest along the demonstrations
of its task wins. The gain over the head's value on the last real frame ranks a step's
candidates the same way (one value subtracted from all), so the score leaves it out. Whether
the head tracks real progress is a measurement (``wcd testbed score --progress-head``), not an
assumption.

A head is two files: ``NAME.safetensors`` (the weights) and ``NAME.json`` beside it (the latent
shape, the task names in the order of its embedding, its config, its held-out accuracy, and the
weights' SHA-256, so that a pair from two different saves is refused). It reads only latents:
any backbone whose latent frames have its shape and whose task list (if it has one) is the
head's, in order, can use it; `load_progress_head` checks both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from wcd.config import from_dict, to_dict
from wcd.scores.head_files import check_backbone_weights, read_head, write_head
from wcd.scores.head_files import head_files as files_of

FORMAT = "wcd-progress-head/1"
WHAT = "progress head"
BESIDE_CHECKPOINT = "progress_head.safetensors"
"""The head a checkpoint folder may hold beside its weights (the reference TinyWAM ships one)."""


@dataclass(frozen=True)
class ProgressHeadConfig:
    """The head and its training."""

    hidden: int = 128
    """Width of the head's hidden layers."""
    steps: int = 3000
    """Optimizer steps."""
    batch: int = 256
    """Frames per step."""
    lr: float = 1e-3
    """AdamW learning rate."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    validation: float = 0.1
    """Fraction of episodes held out to report the head's accuracy."""
    seed: int = 0
    """Seeds the split, the batches and the initial weights."""

    def __post_init__(self) -> None:
        if self.hidden < 1 or self.steps < 0 or self.batch < 1:
            raise ValueError("hidden and batch must be >= 1 and steps >= 0")
        if not 0.0 <= self.validation < 1.0:
            raise ValueError(f"validation must be in [0, 1), got {self.validation}")


class ProgressHead(nn.Module):
    """p(z, task) in [0, 1] for latent frames z [B, C, H, W] and task indices [B].

    Args:
        latent: (C, H, W) of one latent frame.
        tasks: task names, in the order of the task embedding.
        hidden: width of the hidden layers.
    """

    def __init__(self, latent: Sequence[int], tasks: Sequence[str], hidden: int = 128) -> None:
        super().__init__()
        c, h, w = (int(x) for x in latent)
        if not tasks or len(set(tasks)) != len(tasks):
            raise ValueError(f"a progress head needs distinct task names, got {list(tasks)}")
        self.latent: tuple[int, int, int] = (c, h, w)
        self.tasks: tuple[str, ...] = tuple(tasks)
        self.hidden = hidden
        self.backbone_sha256: str | None = None
        """The weights digest of the backbone whose latents it learned (its file's JSON; None:
        unknown, then only the shapes and tasks are checked)."""
        self.conv = nn.Sequential(nn.Conv2d(c, 16, 3, padding=1), nn.SiLU())
        self.task = nn.Embedding(len(self.tasks), 16)
        self.mlp = nn.Sequential(
            nn.Linear(16 * h * w + 16, hidden),
            nn.SiLU(),
            nn.Linear(hidden, hidden),
            nn.SiLU(),
            nn.Linear(hidden, 1),
        )

    def forward(self, z: Tensor, task: Tensor) -> Tensor:
        x = torch.cat([self.conv(z).flatten(1), self.task(task)], dim=1)
        return torch.sigmoid(self.mlp(x)).squeeze(1)

    def task_index(self, task: str) -> int:
        """The embedding row of `task`; a ValueError for a task the head was not trained on."""
        try:
            return self.tasks.index(task)
        except ValueError:
            raise ValueError(
                f"the progress head was trained on {', '.join(self.tasks)}; not on {task!r}"
            ) from None

    @torch.no_grad()
    def score(self, z: Tensor, task: str | int) -> Tensor:
        """[N] float32 progress of latent frames z [N, C, H, W] of one task (name or index)."""
        index = self.task_index(task) if isinstance(task, str) else int(task)
        idx = torch.full((z.shape[0],), index, dtype=torch.long)
        return self(z.detach().to(torch.float32), idx)


def demo_progress(head: ProgressHead, video: Tensor, task: str) -> Tensor:
    """Minus the head's progress of each candidate's last imagined latent frame:
    video [N, K, C, H, W] -> [N] float64 (lower: further along the demonstrations)."""
    return -head.score(video[:, -1], task).to(torch.float64)


# ------------------------------------------------------------------------------------- files


def head_files(path: str | Path) -> tuple[Path, Path]:
    """The weights file and the JSON beside it of the head file `path` (NAME.safetensors)."""
    return files_of(path, WHAT)


def save_progress_head(
    head: ProgressHead,
    path: str | Path,
    config: ProgressHeadConfig,
    accuracy: dict[str, float] | None = None,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write `head` to `path` (NAME.safetensors) and NAME.json (`wcd.scores.head_files`),
    with the backbone's weights digest where the head knows it."""
    meta = {
        "format": FORMAT,
        "latent_shape": list(head.latent),
        "tasks": list(head.tasks),
        "config": to_dict(config),
        "accuracy": accuracy or {},
        **({"backbone_sha256": head.backbone_sha256} if head.backbone_sha256 else {}),
        **(extra or {}),
    }
    write_head(path, WHAT, head.state_dict(), meta)


def read_progress_head(path: str | Path) -> tuple[ProgressHead, dict[str, Any]]:
    """The head saved at `path` and its JSON, unchecked against any backbone (see
    `load_progress_head`); FileNotFoundError or a ValueError naming what is wrong."""
    tensors, meta = read_head(path, WHAT, FORMAT)
    config = from_dict(ProgressHeadConfig, meta["config"])
    head = ProgressHead(meta["latent_shape"], meta["tasks"], config.hidden)
    try:
        head.load_state_dict(tensors)
    except RuntimeError as exc:
        raise ValueError(f"{path} does not hold the head its JSON describes: {exc}") from None
    head.backbone_sha256 = meta.get("backbone_sha256")
    return head.eval(), meta


def check_progress_head(head: ProgressHead, model: Any) -> None:
    """Refuse `head` for the backbone `model` unless its latent frames have the head's shape and
    its task list, where it has one, is the head's in the same order (the head's task embedding
    rows are the backbone's task indices), and unless it learned this backbone's weights' latents
    where both digests are known (`check_backbone_weights`). A backbone without a task list
    (free-text instructions) is checked on its latents only; its tasks must then be among the
    head's."""
    check_backbone_weights(head.backbone_sha256, model, "progress head")
    spec = model.spec
    latent = tuple(int(x) for x in spec.latent_shape[1:])
    if head.latent != latent:
        raise ValueError(
            f"the progress head reads latent frames of shape {head.latent}; the backbone "
            f"{spec.name} gives {latent}: train a head on this backbone (wcd progress-head)"
        )
    tasks = getattr(model, "tasks", None)
    if tasks is not None and tuple(tasks) != head.tasks:
        raise ValueError(
            f"the progress head was trained with the tasks {', '.join(head.tasks)} (in this "
            f"order); the backbone {spec.name} has {', '.join(tasks)}: train a head on this "
            "backbone (wcd progress-head)"
        )


def load_progress_head(path: str | Path, model: Any) -> ProgressHead:
    """The head saved at `path`, checked against the backbone `model` (`check_progress_head`)."""
    head, _ = read_progress_head(path)
    check_progress_head(head, model)
    return head
