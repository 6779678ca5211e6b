"""Backbones: the protocol every World Action Model implements, sampling, and implementations."""

from wcd.wam.protocol import (
    ActionCondition,
    Cache,
    Candidates,
    Observation,
    WAMSpec,
    WorldActionModel,
    check_latents,
    key_frame_indices,
)
from wcd.wam.sampling import candidate_noise, derive_seed, propose

__all__ = [
    "ActionCondition",
    "Cache",
    "Candidates",
    "Observation",
    "WAMSpec",
    "WorldActionModel",
    "candidate_noise",
    "check_latents",
    "derive_seed",
    "key_frame_indices",
    "propose",
]
