"""``--policy.type=wcd``: WCD's planner over a frozen World Action Model, as a LeRobot policy.

    lerobot-eval --policy.type=wcd --policy.n_candidates=8 --policy.selector=wcd \\
        --env.type=wcd_metaworld --env.task=mt10 --eval.batch_size=1 --eval.n_episodes=10

``--policy.n_candidates=1`` is the backbone's base policy (Base: one candidate per chunk).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig


@PreTrainedConfig.register_subclass("wcd")
@dataclass
class WCDConfig(PreTrainedConfig):
    """WCD's planner settings; everything else is the backbone's."""

    backbone: str = "reference"
    """A TinyWAM folder (``wcd train``'s run folder), ``reference`` (the shipped reference
    TinyWAM), a shipped TinyWAM's name (``mt10-workspace``, ``mt10``, ``mt50``), or
    a LeRobot LingBot-VA checkpoint folder (``lerobot-train``'s, with its postprocessor; its
    cameras are read under its own ``obs_cam_keys`` and its actions served in robot units)."""
    n_candidates: int = 8
    """Candidates sampled and ranked per chunk (1: the base policy, whatever the selector)."""
    selector: str = "wcd"
    """How a chunk is chosen: wcd (the paper's rule), random, action, surprisal, predictor, ...
    (``wcd eval --help`` lists them; privileged oracles need a simulator and are refused)."""
    seed: int = 0
    """Seed of the candidates' noise; episode k of the run uses seed + k."""
    predictor_update: str = "inline"
    """When the online predictor trains on an audited chunk: inline or deferred."""
    threads: int = 1
    """torch threads of the planner (one is fastest on a machine that also runs the
    simulator; 0 keeps torch's default)."""
    resize_images: bool = True
    """Resize frames of another size to the backbone's (else refuse them)."""
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            # the planner reads raw frames and states, and its actions are the environment's
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_candidates < 1:
            raise ValueError(f"n_candidates must be >= 1, got {self.n_candidates}")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0, got {self.threads}")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return [0]

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        # nothing trains through LeRobot (the backbone is frozen, the predictor learns online)
        return AdamWConfig(lr=0.0)

    def get_scheduler_preset(self) -> Any:
        return None

    def validate_features(self) -> None:
        """Any image and state features: the batch's are checked at the first call."""
