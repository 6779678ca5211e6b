"""The online error predictor f_psi: planning-time features -> the K backward errors to come.

Its labels are the paper's by default: each imagined frame's error against the real one
(`PredictorConfig.target` mismatch). Aimed at progress instead (demo-progress), the labels are
minus the demonstration-progress head's gain on the real frames over the last real frame before
them (`wcd.online.labels`): the same mechanism, still reward-free, and still
lower is better.

Two encoders, one per kind of feature (denoising dynamics; latent motion), feed a shared head
that outputs K per-frame errors. It is trained online by masked MSE on the replay buffer. Inputs
and targets are standardized with statistics of the buffer at training time; the statistics are
part of the state, so a saved predictor predicts the same after loading.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import torch
from torch import Tensor, nn

from wcd.config import LATER
from wcd.online.buffer import ReplayBuffer
from wcd.scores.features import Features

PredictorTarget = Literal["mismatch", "demo-progress"]
PREDICTOR_TARGETS: tuple[str, ...] = ("mismatch", "demo-progress")


@dataclass(frozen=True)
class PredictorConfig:
    """The online predictor and its training."""

    hidden: int = 64
    """Width of both encoders and of the head."""
    lr: float = 1e-3
    """Adam learning rate."""
    weight_decay: float = 1e-4
    """Adam weight decay."""
    batch_size: int = 64
    """Rows per training minibatch (the whole buffer when it is smaller)."""
    train_steps: int = 20
    """Adam steps after each new label."""
    warmup: int = 16
    """Buffer rows needed to switch the video score from surprisal to the predictor."""
    capacity: int = 4096
    """Replay buffer capacity (rows)."""
    label_all_candidates: bool = False
    """Also label the candidates that were not executed, with their imagined future's error
    against the one realized future (N labels per step; exact only when candidates' actions
    barely differ). The paper labels the executed candidate alone."""
    target: PredictorTarget = field(default="mismatch", metadata=LATER)
    """What the predictor learns to foresee of the executed candidate: mismatch (the paper's:
    each imagined latent frame's error against the real one) or demo-progress (minus the
    demonstration-progress head's gain on each real frame over the last real frame before the
    chunk, so that lower is still better: the paper's mechanism aimed at task progress, known
    from demonstrations alone; needs the planner's progress_head)."""

    def __post_init__(self) -> None:
        for name in ("hidden", "batch_size", "capacity"):
            if getattr(self, name) < 1:
                raise ValueError(f"PredictorConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.train_steps < 0 or self.warmup < 0:
            raise ValueError("PredictorConfig.train_steps and warmup must be >= 0")
        if self.warmup > self.capacity:
            raise ValueError(
                f"PredictorConfig.warmup ({self.warmup}) exceeds capacity ({self.capacity}): "
                "the buffer would never hold enough rows to warm up"
            )
        if self.target not in PREDICTOR_TARGETS:
            raise ValueError(
                f"PredictorConfig.target must be one of {', '.join(PREDICTOR_TARGETS)}, "
                f"got {self.target!r}"
            )
        if self.target == "demo-progress" and self.label_all_candidates:
            # progress is measured on the one realized future: every candidate would get the
            # executed one's label
            raise ValueError("label_all_candidates labels by mismatch; target demo-progress cannot")


def _mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, hidden), nn.SiLU(), nn.Linear(hidden, out), nn.SiLU())


class ErrorPredictor(nn.Module):
    """f_psi(phi) -> [B, K] predicted per-frame backward errors (in the targets' units).

    Args:
        dynamics_dim: R, the velocity-norm sequence length.
        motion_dim: size of the pooled-latent + frame-difference feature.
        frames: K.
        hidden: width.
    """

    dyn_mean: Tensor
    dyn_std: Tensor
    mot_mean: Tensor
    mot_std: Tensor
    target_mean: Tensor
    target_std: Tensor

    def __init__(self, dynamics_dim: int, motion_dim: int, frames: int, hidden: int) -> None:
        super().__init__()
        self.dynamics_encoder = _mlp(dynamics_dim, hidden, hidden)
        self.motion_encoder = _mlp(motion_dim, hidden, hidden)
        self.head = nn.Sequential(
            nn.Linear(2 * hidden, hidden), nn.SiLU(), nn.Linear(hidden, frames)
        )
        # standardization statistics, fitted on the buffer (identity until then)
        self.register_buffer("dyn_mean", torch.zeros(dynamics_dim))
        self.register_buffer("dyn_std", torch.ones(dynamics_dim))
        self.register_buffer("mot_mean", torch.zeros(motion_dim))
        self.register_buffer("mot_std", torch.ones(motion_dim))
        self.register_buffer("target_mean", torch.zeros(()))
        self.register_buffer("target_std", torch.ones(()))

    def forward_normalized(self, dynamics: Tensor, motion: Tensor) -> Tensor:
        """Prediction in standardized target units: [B, R], [B, M] -> [B, K]."""
        d = (dynamics - self.dyn_mean) / self.dyn_std
        m = (motion - self.mot_mean) / self.mot_std
        return self.head(torch.cat([self.dynamics_encoder(d), self.motion_encoder(m)], dim=-1))

    def forward(self, dynamics: Tensor, motion: Tensor) -> Tensor:
        return self.forward_normalized(dynamics, motion) * self.target_std + self.target_mean

    @torch.no_grad()
    def fit_statistics(self, buffer: ReplayBuffer) -> None:
        """Standardization statistics from the buffer's current rows."""
        self.dyn_mean.copy_(buffer.dynamics.mean(0))
        self.dyn_std.copy_(buffer.dynamics.std(0, unbiased=False).clamp_min(1e-6))
        self.mot_mean.copy_(buffer.motion.mean(0))
        self.mot_std.copy_(buffer.motion.std(0, unbiased=False).clamp_min(1e-6))
        t = buffer.targets[torch.isfinite(buffer.targets)]
        self.target_mean.copy_(t.mean().float())
        self.target_std.copy_(
            t.std(unbiased=False).float().clamp_min(1e-8) if t.numel() > 1 else torch.ones(())
        )


class OnlinePredictor:
    """An `ErrorPredictor` with its optimizer and its own random stream (minibatches)."""

    def __init__(
        self, config: PredictorConfig, dynamics_dim: int, motion_dim: int, frames: int, seed: int
    ) -> None:
        self.config = config
        torch_state = torch.random.get_rng_state()
        torch.manual_seed(seed)  # deterministic initial weights for a seed
        self.model = ErrorPredictor(dynamics_dim, motion_dim, frames, config.hidden)
        torch.random.set_rng_state(torch_state)
        # foreach: the same numbers as the per-tensor loop, with fewer kernel launches
        self.optimizer = torch.optim.Adam(
            self.model.parameters(), lr=config.lr, weight_decay=config.weight_decay, foreach=True
        )
        self.generator = torch.Generator().manual_seed(seed)
        self.updates = 0

    @torch.no_grad()
    def predict(self, features: Features) -> Tensor:
        """Predicted per-frame errors [N, K] (float64)."""
        self.model.eval()
        return self.model(features.dynamics.float(), features.motion.float()).to(torch.float64)

    def score(self, features: Features) -> Tensor:
        """s_v^pred = mean_k predicted e_k: [N]."""
        return self.predict(features).mean(1)

    def train(self, buffer: ReplayBuffer, steps: int | None = None) -> float:
        """Adam steps of masked MSE on minibatches of the buffer; returns the last loss (NaN if
        the buffer is empty or no step was taken)."""
        steps = self.config.train_steps if steps is None else steps
        if len(buffer) == 0 or steps == 0:
            return float("nan")
        self.model.fit_statistics(buffer)
        self.model.train()
        loss_value = float("nan")
        for _ in range(steps):
            size = min(self.config.batch_size, len(buffer))
            idx = torch.randperm(len(buffer), generator=self.generator)[:size]
            targets = buffer.targets[idx]
            mask = torch.isfinite(targets)
            y = (
                (torch.where(mask, targets, 0.0) - self.model.target_mean.double())
                / self.model.target_std.double()
            ).float()
            pred = self.model.forward_normalized(buffer.dynamics[idx], buffer.motion[idx])
            loss = torch.where(mask, (pred - y) ** 2, 0.0).sum() / mask.sum()
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            loss_value = float(loss.detach())
        self.updates += steps
        return loss_value
