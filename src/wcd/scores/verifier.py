"""A learned verifier: each candidate's chunk progress predicted from what the model computed.

    verifier = load_verifier("runs/verifier.safetensors", wam)      # checked against wam
    s = verifier_score(verifier, candidates, last_real, state, "drawer-close")  # [N], lower better

Not reward-free: it is trained (`wcd.testbed.probe`, ``wcd testbed probe``) with the privileged
labels of a per-step testbed, each candidate's chunk progress in the simulator, on tune seeds.
It is the honest peer of V-GPS and RoboMonkey, reported beside the reward-free rules so that the
price of a verifier can be seen; and, trained on every feature, it is the foreseeability probe:
how far the model's own computation foresees the progress a candidate will make.

It reads, per candidate, the feature groups it was trained with (`GROUPS`):

- ``imagined``: the imagined latent change, video - last real frame [K, C, H, W];
- ``actions``: the action chunk [L, A];
- ``context``: the last real latent frame [C, H, W], the proprioception [S] and the task.

Its output is a progress that only its differences within a decision mean (it is trained on
within-state differences), so the score is minus it. Files as the progress head's
(`wcd.scores.head_files`), format ``wcd-verifier/1``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from wcd.config import from_dict, to_dict
from wcd.scores.head_files import check_backbone_weights, read_head, write_head

FORMAT = "wcd-verifier/1"
WHAT = "verifier"
GROUPS = ("imagined", "actions", "context")
"""The feature groups a verifier can read (see the module docstring)."""


@dataclass(frozen=True)
class VerifierConfig:
    """The verifier's network and its training."""

    groups: tuple[str, ...] = GROUPS
    """Feature groups it reads (a subset of imagined, actions, context)."""
    hidden: int = 256
    """Width of the hidden layers."""
    epochs: int = 40
    """Passes over the training states."""
    batch: int = 32
    """Decision states per step (all their candidates)."""
    lr: float = 1e-3
    """AdamW learning rate."""
    weight_decay: float = 1e-3
    """AdamW weight decay."""
    validation: float = 0.15
    """Share of the training episodes held out to pick the epoch (by within-state Spearman)."""
    seed: int = 0
    """Seeds the split, the batches and the initial weights."""

    def __post_init__(self) -> None:
        if not self.groups or any(g not in GROUPS for g in self.groups):
            raise ValueError(f"groups must be a non-empty subset of {GROUPS}, got {self.groups}")
        if len(set(self.groups)) != len(self.groups):
            raise ValueError(f"groups are named twice: {self.groups}")
        if self.hidden < 1 or self.epochs < 1 or self.batch < 1:
            raise ValueError("hidden, epochs and batch must be >= 1")
        if not 0.0 < self.validation < 1.0:
            raise ValueError(f"validation must be in (0, 1), got {self.validation}")
        if not (math.isfinite(self.lr) and self.lr > 0.0):
            raise ValueError(f"lr must be finite and > 0, got {self.lr}")
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0.0):
            raise ValueError(f"weight_decay must be finite and >= 0, got {self.weight_decay}")


@dataclass(frozen=True)
class Shapes:
    """What the verifier reads: one latent frame (C, H, W), K frames, L x A actions, S states."""

    latent: tuple[int, int, int]
    frames: int
    actions: tuple[int, int]
    state: int


class Verifier(nn.Module):
    """progress(candidate | context) for the N candidates of decision states.

    Inputs are standardized with statistics of the training data (buffers, saved with it).

    Args:
        shapes: the backbone's latent, chunk and proprioception shapes.
        tasks: task names, in the order of the task embedding.
        config: the network (its groups and width).
    """

    def __init__(self, shapes: Shapes, tasks: Sequence[str], config: VerifierConfig) -> None:
        super().__init__()
        if not tasks or len(set(tasks)) != len(tasks):
            raise ValueError(f"a verifier needs distinct task names, got {list(tasks)}")
        self.shapes, self.tasks, self.groups = shapes, tuple(tasks), tuple(config.groups)
        self.backbone_sha256: str | None = None
        """The weights digest of the backbone whose candidates it learned (its file's JSON)."""
        c, h, w = shapes.latent
        pool = (max(h // 2, 1), max(w // 2, 1))
        pooled = 8 * pool[0] * pool[1]
        width = 0  # of the candidate's own features
        if "imagined" in self.groups:
            self.imagined = nn.Sequential(
                nn.Conv2d(c, 8, 3, padding=1), nn.SiLU(), nn.AdaptiveAvgPool2d(pool)
            )
            width += shapes.frames * pooled
        if "actions" in self.groups:
            width += shapes.actions[0] * shapes.actions[1]
        context = 0
        if "context" in self.groups:
            self.context = nn.Sequential(
                nn.Conv2d(c, 8, 3, padding=1), nn.SiLU(), nn.AdaptiveAvgPool2d(pool)
            )
            self.task = nn.Embedding(len(self.tasks), 16)
            context = pooled + shapes.state + 16
        self.direction: nn.Module | None = None
        if context and width:
            # the context's direction in the candidates' feature space: a state's candidates
            # differ little, so most of what tells them apart is a gradient the state sets
            self.direction = nn.Sequential(
                nn.Linear(context, config.hidden), nn.SiLU(), nn.Linear(config.hidden, width)
            )
        self.mlp = nn.Sequential(
            nn.Linear(width + context, config.hidden),
            nn.SiLU(),
            nn.Linear(config.hidden, config.hidden),
            nn.SiLU(),
            nn.Linear(config.hidden, 1),
        )
        self.register_buffer("latent_std", torch.ones(()))
        self.register_buffer("action_mean", torch.zeros(shapes.actions))
        self.register_buffer("action_std", torch.ones(shapes.actions))
        self.register_buffer("state_mean", torch.zeros(shapes.state))
        self.register_buffer("state_std", torch.ones(shapes.state))

    latent_std: Tensor
    action_mean: Tensor
    action_std: Tensor
    state_mean: Tensor
    state_std: Tensor

    def forward(
        self, video: Tensor, actions: Tensor, last_real: Tensor, state: Tensor, task: Tensor
    ) -> Tensor:
        """video [B, N, K, C, H, W], actions [B, N, L, A], last_real [B, C, H, W], state [B, S],
        task [B] long -> [B, N] progress (its mean over a state's candidates means nothing)."""
        b, n = video.shape[:2]
        parts = []
        if "imagined" in self.groups:
            change = (video - last_real[:, None, None]) / self.latent_std
            x = self.imagined(change.flatten(0, 2)).reshape(b, n, -1)
            parts.append(x)
        if "actions" in self.groups:
            parts.append(((actions - self.action_mean) / self.action_std).flatten(2))
        own = torch.cat(parts, dim=2) if parts else None
        linear = 0.0
        if "context" in self.groups:
            ctx = torch.cat(
                [
                    self.context(last_real / self.latent_std).flatten(1),
                    (state - self.state_mean) / self.state_std,
                    self.task(task),
                ],
                dim=1,
            )
            parts.append(ctx[:, None].expand(b, n, -1))
            if self.direction is not None and own is not None:
                linear = (self.direction(ctx)[:, None] * own).sum(dim=2)
        return self.mlp(torch.cat(parts, dim=2)).squeeze(2) + linear

    def task_index(self, task: str) -> int:
        """The embedding row of `task`; a ValueError for a task it was not trained on."""
        try:
            return self.tasks.index(task)
        except ValueError:
            raise ValueError(
                f"the verifier was trained on {', '.join(self.tasks)}; not on {task!r}"
            ) from None


@torch.no_grad()
def verifier_score(
    verifier: Verifier,
    video: Tensor,
    actions: Tensor,
    last_real: Tensor,
    state: Tensor | None,
    task: str,
) -> Tensor:
    """Minus the verifier's progress of each candidate: video [N, K, C, H, W], actions [N, L, A],
    last_real [C, H, W], state [S] (None: refused where the verifier reads its context) ->
    [N] float64, lower better."""
    if state is None:
        if "context" in verifier.groups:
            raise ValueError("the verifier reads the proprioception; the observation has none")
        state = torch.zeros(verifier.shapes.state)
    idx = torch.tensor([verifier.task_index(task)])
    out = verifier(
        video[None].detach().to(torch.float32),
        actions[None].detach().to(torch.float32),
        last_real[None].detach().to(torch.float32),
        state[None].to(torch.float32),
        idx,
    )
    return -out[0].to(torch.float64)


# ------------------------------------------------------------------------------------- files


def save_verifier(
    verifier: Verifier, path: str | Path, config: VerifierConfig, extra: dict[str, Any]
) -> None:
    """Write `verifier` to `path` (NAME.safetensors) and NAME.json (`wcd.scores.head_files`);
    `extra` goes into the JSON (its training data, its held-out numbers)."""
    s = verifier.shapes
    meta = {
        "format": FORMAT,
        "latent_shape": list(s.latent),
        "frames": s.frames,
        "action_shape": list(s.actions),
        "state_dim": s.state,
        "tasks": list(verifier.tasks),
        "config": to_dict(config),
        **({"backbone_sha256": verifier.backbone_sha256} if verifier.backbone_sha256 else {}),
        **extra,
    }
    write_head(path, WHAT, verifier.state_dict(), meta)


def read_verifier(path: str | Path) -> tuple[Verifier, dict[str, Any]]:
    """The verifier saved at `path` and its JSON, unchecked against any backbone."""
    tensors, meta = read_head(path, WHAT, FORMAT)
    config = from_dict(VerifierConfig, meta["config"])
    shapes = Shapes(
        tuple(meta["latent_shape"]), meta["frames"], tuple(meta["action_shape"]), meta["state_dim"]
    )
    verifier = Verifier(shapes, meta["tasks"], config)
    try:
        verifier.load_state_dict(tensors)
    except RuntimeError as exc:
        raise ValueError(f"{path} does not hold the verifier its JSON describes: {exc}") from None
    verifier.backbone_sha256 = meta.get("backbone_sha256")
    return verifier.eval(), meta


def check_verifier(verifier: Verifier, model: Any) -> None:
    """Refuse `verifier` for the backbone `model` unless its latent, chunk and task list are the
    verifier's, and unless it learned this backbone's weights where both digests are known."""
    check_backbone_weights(verifier.backbone_sha256, model, "verifier")
    spec = model.spec
    s = verifier.shapes
    mine = (tuple(spec.latent_shape), tuple(spec.action_shape))
    theirs = ((s.frames, *s.latent), s.actions)
    if mine != theirs:
        raise ValueError(
            f"the verifier reads latents {theirs[0]} and actions {theirs[1]}; the backbone "
            f"{spec.name} gives {mine[0]} and {mine[1]}: train one on this backbone"
        )
    tasks = getattr(model, "tasks", None)
    if tasks is not None and tuple(tasks) != verifier.tasks:
        raise ValueError(
            f"the verifier was trained with the tasks {', '.join(verifier.tasks)}; the backbone "
            f"{spec.name} has {', '.join(tasks)}"
        )


def load_verifier(path: str | Path, model: Any) -> Verifier:
    """The verifier saved at `path`, checked against the backbone `model`."""
    verifier, _ = read_verifier(path)
    check_verifier(verifier, model)
    return verifier
