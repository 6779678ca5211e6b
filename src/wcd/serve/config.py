"""What a session reads from observations and what its replies carry."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SessionConfig:
    """How a session reads observations and what its replies carry."""

    image_keys: tuple[str, ...] = ("image",)
    """Observation keys of the camera images; several are concatenated along the width, so each
    is [H, W / n, C] of the backbone's [H, W, C] frame, as the metadata announces (for the first
    one the aliases in `wcd.serve.inputs.IMAGE_ALIASES` are tried as well)."""
    state_key: str = "state"
    """Observation key of the proprioception."""
    default_task: str | None = None
    """Task of an episode started implicitly by an infer before any reset (openpi clients never
    send one); None: a reset is required."""
    lingbot_first_frame_pad: bool = True
    """LingBot-VA's clients skip the first latent frame of the first chunk (it stands for the
    initial observation there): prepend a zero frame to the first `action` reply so that the
    whole chosen chunk is executed. Never for a backbone whose first chunk already holds the
    observation (`WAMSpec.first_chunk_holds_observation`)."""
    return_candidates: bool = False
    """Attach every candidate's actions and scores to each infer reply by default."""
    return_latents: bool = False
    """Attach every candidate's imagined latents to each infer reply by default."""
    max_abs_value: float = 1e6
    """Largest magnitude accepted in a state or an executed action (robot units, as float32).
    Larger values are refused: they carry no robot's reading, and they drive the backbone's
    float32 arithmetic to inf and its actions to NaN."""

    action_limit: float | None = None
    """The largest |action| component the robot takes, in robot units: every action sent (the
    chosen chunk, in every dialect) is clipped to [-action_limit, action_limit], and the
    metadata announces it. None: actions are sent as the backbone gives them (the embedded
    Meta-World clips to [-1, 1] itself; a flow's samples can exceed the range it learned)."""

    def __post_init__(self) -> None:
        if not self.image_keys or any(not k for k in self.image_keys):
            raise ValueError("image_keys must name at least one non-empty key")
        if self.action_limit is not None and not (
            0 < self.action_limit < float(np.finfo(np.float32).max)
        ):
            raise ValueError(f"action_limit must be a positive float32, got {self.action_limit}")
        if not 0 < self.max_abs_value < float(np.finfo(np.float32).max):
            raise ValueError(f"max_abs_value must be a positive float32, got {self.max_abs_value}")
