"""The replay buffer of (planning-time features, revealed per-frame errors).

Each row links what was known before execution (phi of a candidate) to the reliability revealed
afterwards (its K per-frame backward errors; NaN where the episode ended before a frame was
observed). The buffer is first-in first-out with a fixed capacity and belongs to one task: it
persists across that task's episodes.
"""

from __future__ import annotations

import torch
from torch import Tensor

from wcd.scores.features import Features


class ReplayBuffer:
    """Fixed-capacity FIFO buffer of features and per-frame error targets.

    Args:
        capacity: the most rows kept; the oldest are dropped first.
        dynamics_dim: R, length of the velocity-norm feature.
        motion_dim: size of the motion feature.
        frames: K, errors per row.
    """

    def __init__(self, capacity: int, dynamics_dim: int, motion_dim: int, frames: int) -> None:
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.dynamics = torch.zeros(0, dynamics_dim)
        self.motion = torch.zeros(0, motion_dim)
        self.targets = torch.zeros(0, frames, dtype=torch.float64)
        self.added = 0
        """Rows ever added (dropped ones included)."""

    def __len__(self) -> int:
        return int(self.targets.shape[0])

    def add(self, features: Features, targets: Tensor) -> None:
        """Append rows: features of B candidates and their errors [B, K] (NaN = not observed)."""
        targets = torch.as_tensor(targets, dtype=torch.float64)
        if targets.ndim == 1:
            targets = targets.unsqueeze(0)
        if targets.shape != (features.n, self.targets.shape[1]):
            raise ValueError(
                f"targets must be [{features.n}, {self.targets.shape[1]}], got {tuple(targets.shape)}"
            )
        if (
            features.dynamics.shape[1] != self.dynamics.shape[1]
            or features.motion.shape[1] != self.motion.shape[1]
        ):
            raise ValueError(
                "feature sizes do not match the buffer: "
                f"dynamics {features.dynamics.shape[1]} vs {self.dynamics.shape[1]}, "
                f"motion {features.motion.shape[1]} vs {self.motion.shape[1]}"
            )
        targets = torch.where(torch.isinf(targets), torch.nan, targets)  # inf: not a measurement
        observed = torch.isfinite(targets)
        if not observed.any(dim=1).all():
            raise ValueError("every buffer row needs at least one observed (finite) error")
        if not (features.dynamics.isfinite().all() and features.motion.isfinite().all()):
            raise ValueError("buffer rows need finite features (a candidate imagined NaN or inf)")
        self.dynamics = torch.cat([self.dynamics, features.dynamics.float()])[-self.capacity :]
        self.motion = torch.cat([self.motion, features.motion.float()])[-self.capacity :]
        self.targets = torch.cat([self.targets, targets])[-self.capacity :]
        self.added += features.n

    def tensors(self) -> dict[str, Tensor]:
        return {"dynamics": self.dynamics, "motion": self.motion, "targets": self.targets}

    def load_tensors(self, tensors: dict[str, Tensor], added: int) -> None:
        for name in ("dynamics", "motion", "targets"):
            current = getattr(self, name)
            new = tensors[name].to(current.dtype)
            if new.ndim != 2 or new.shape[1] != current.shape[1]:
                raise ValueError(
                    f"saved buffer {name} has shape {tuple(new.shape)}, expected [*, {current.shape[1]}]"
                )
            setattr(self, name, new[-self.capacity :])
        self.added = added
