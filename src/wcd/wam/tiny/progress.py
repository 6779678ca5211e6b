"""A demonstration-progress head: how far through a demonstration of its task a latent looks.

    head, report = train_progress_head(load_model(), load_demos(DemoDataset("data/mt10")))
    p = head.score(video[:, -1], task_index)      # [N] in [0, 1], higher: further along

Trained on the demonstrations alone (no environment reward): every frame of an expert episode
of T actions is labelled t / T, the fraction of the demonstration elapsed when it was seen, and
the head regresses it from the frame's latent (the backbone's own encoder E) and the task. At
decision time it reads each candidate's *imagined* last latent frame: a candidate whose imagined
future looks further along the demonstrations of its task is preferred. Whether that tracks
real progress is a measurement (`wcd testbed score`), not an assumption.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from wcd.base.stats import spearman
from wcd.wam.protocol import WorldActionModel
from wcd.wam.tiny.batches import DemoArrays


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


class ProgressHead(nn.Module):
    """p(z, task) in [0, 1] for latent frames z [B, C, H, W] and task indices [B]."""

    def __init__(self, latent: tuple[int, int, int], tasks: int, hidden: int = 128) -> None:
        super().__init__()
        c, h, w = latent
        self.conv = nn.Sequential(nn.Conv2d(c, 16, 3, padding=1), nn.SiLU())
        self.task = nn.Embedding(tasks, 16)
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

    @torch.no_grad()
    def score(self, z: Tensor, task: int) -> Tensor:
        """[N] progress of latent frames z [N, C, H, W] of one task."""
        idx = torch.full((z.shape[0],), int(task), dtype=torch.long)
        return self(z.to(torch.float32), idx)


def _labels(demos: DemoArrays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame: progress t / T, task index, episode index."""
    progress, task, episode = [], [], []
    for e, (length, t) in enumerate(zip(demos.lengths, demos.task_index, strict=True)):
        progress.append(np.arange(length + 1, dtype=np.float32) / max(int(length), 1))
        task.append(np.full(length + 1, t))
        episode.append(np.full(length + 1, e))
    return np.concatenate(progress), np.concatenate(task), np.concatenate(episode)


def _encode(model: WorldActionModel, frames: np.ndarray, batch: int = 512) -> Tensor:
    with torch.no_grad():
        return torch.cat(
            [model.encode(frames[i : i + batch]) for i in range(0, len(frames), batch)]
        )


def train_progress_head(
    model: Any, demos: DemoArrays, config: ProgressHeadConfig | None = None
) -> tuple[ProgressHead, dict[str, float]]:
    """Train a head on `demos` over `model`'s latents, with the model's task order.

    Returns the head and its held-out accuracy: the MSE of the progress and the mean
    within-episode Spearman correlation of predicted with true progress.
    """
    cfg = config or ProgressHeadConfig()
    tasks = list(model.tasks)
    remap = np.asarray([tasks.index(t) for t in demos.tasks])
    latents = _encode(model, demos.frames)
    target, task, episode = _labels(demos)
    task = remap[task]
    rng = np.random.default_rng(cfg.seed)
    held = rng.random(demos.n_episodes) < cfg.validation
    train_rows = np.flatnonzero(~held[episode])
    torch.manual_seed(cfg.seed)
    head = ProgressHead(tuple(latents.shape[1:]), len(tasks), cfg.hidden)  # type: ignore[arg-type]
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    g = torch.Generator().manual_seed(cfg.seed)
    y, t = torch.as_tensor(target), torch.as_tensor(task)
    for _ in range(cfg.steps):
        rows = torch.as_tensor(train_rows)[
            torch.randint(len(train_rows), (cfg.batch,), generator=g)
        ]
        loss = nn.functional.mse_loss(head(latents[rows], t[rows]), y[rows])
        opt.zero_grad()
        loss.backward()
        opt.step()
    head.eval()
    return head, _accuracy(head, latents, y, t, episode, held)


def _accuracy(
    head: ProgressHead, latents: Tensor, y: Tensor, t: Tensor, episode: np.ndarray, held: np.ndarray
) -> dict[str, float]:
    rows = np.flatnonzero(held[episode])
    if not len(rows):
        return {"val_mse": float("nan"), "val_spearman": float("nan"), "val_episodes": 0}
    with torch.no_grad():
        pred = head(latents[rows], t[rows]).numpy()
    truth = y[rows].numpy()
    rhos = [
        spearman(pred[episode[rows] == e], truth[episode[rows] == e])
        for e in np.unique(episode[rows])
    ]
    return {
        "val_mse": float(np.mean((pred - truth) ** 2)),
        "val_spearman": float(np.nanmean(rhos)),
        "val_episodes": int(held.sum()),
    }
