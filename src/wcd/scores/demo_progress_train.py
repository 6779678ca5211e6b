"""Training a demonstration-progress head (`wcd.scores.demo_progress`) from demonstrations.

    demos = load_demos(DemoDataset("data/mt10"), wam.tasks)
    head, accuracy = train_progress_head(wam, demos, ProgressHeadConfig())

Every frame of an episode of T actions is labelled t / T and encoded with the backbone's E; the
head regresses the label from the latent and the task. Whole episodes are held out to report
its accuracy. No environment reward is read.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from wcd.base.stats import spearman
from wcd.scores.demo_progress import ProgressHead, ProgressHeadConfig
from wcd.wam.tiny.batches import DemoArrays


def _labels(demos: DemoArrays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame [F]: progress t / T, task index (into `demos.tasks`), episode index."""
    progress, task, episode = [], [], []
    for e, (length, t) in enumerate(zip(demos.lengths, demos.task_index, strict=True)):
        progress.append(np.arange(length + 1, dtype=np.float32) / max(int(length), 1))
        task.append(np.full(length + 1, t))
        episode.append(np.full(length + 1, e))
    return np.concatenate(progress), np.concatenate(task), np.concatenate(episode)


def _encode(model: Any, frames: np.ndarray, batch: int = 512) -> Tensor:
    """E of frames [F, *frame_shape] in batches: [F, C, H, W] float32."""
    with torch.no_grad():
        return torch.cat(
            [model.encode(frames[i : i + batch]) for i in range(0, len(frames), batch)]
        ).to(torch.float32)


def train_progress_head(
    model: Any,
    demos: DemoArrays,
    config: ProgressHeadConfig | None = None,
    progress: bool = False,
) -> tuple[ProgressHead, dict[str, float]]:
    """Train a head on `demos` over `model`'s latents, with the model's task order.

    Returns the head and its held-out accuracy: the MSE of the progress and the mean
    within-episode Spearman correlation of predicted with true progress.
    """
    cfg = config or ProgressHeadConfig()
    tasks = list(model.tasks)
    unknown = [t for t in demos.tasks if t not in tasks]
    if unknown:
        raise ValueError(f"the backbone was trained on {', '.join(tasks)}; not on {unknown}")
    remap = np.asarray([tasks.index(t) for t in demos.tasks])
    latents = _encode(model, demos.frames)
    target, task, episode = _labels(demos)
    task = remap[task]
    rng = np.random.default_rng(cfg.seed)
    held = rng.random(demos.n_episodes) < cfg.validation
    if held.all():  # keep at least one episode to train on
        held[0] = False
    train_rows = np.flatnonzero(~held[episode])
    torch.manual_seed(cfg.seed)
    head = ProgressHead(tuple(latents.shape[1:]), tasks, cfg.hidden)
    head.backbone_sha256 = getattr(model, "weights_sha256", None)
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    g = torch.Generator().manual_seed(cfg.seed)
    y, t = torch.as_tensor(target), torch.as_tensor(task)
    rows_all = torch.as_tensor(train_rows)
    for _ in tqdm(range(cfg.steps), desc="progress head", disable=not progress, dynamic_ncols=True):
        rows = rows_all[torch.randint(len(train_rows), (cfg.batch,), generator=g)]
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
