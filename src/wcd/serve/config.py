"""What a session reads from observations and what its replies carry."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SessionConfig:
    """How a session reads observations and what its replies carry."""

    image_keys: tuple[str, ...] = ("image",)
    """Observation keys of the camera images; several are concatenated along the width (for the
    first one the aliases in `wcd.serve.inputs.IMAGE_ALIASES` are tried as well)."""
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
