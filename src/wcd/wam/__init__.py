"""Backbones: the protocol every World Action Model implements, sampling, and implementations."""

from wcd.wam.protocol import (
    ActionCondition,
    Cache,
    Candidates,
    Observation,
    WAMSpec,
    WorldActionModel,
    check_latents,
)
from wcd.wam.sampling import candidate_noise, propose

__all__ = [
    "ActionCondition",
    "Cache",
    "Candidates",
    "Observation",
    "WAMSpec",
    "WorldActionModel",
    "candidate_noise",
    "check_latents",
    "propose",
]
