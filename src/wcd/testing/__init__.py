"""Backbones and worlds with closed-form answers, for exact tests and benchmarks."""

from wcd.testing.gaussian import (
    GaussianActionCondition,
    GaussianCache,
    GaussianFlowWAM,
    LinearWorld,
    gaussian_velocity,
    mixture_log_prob,
)

__all__ = [
    "GaussianActionCondition",
    "GaussianCache",
    "GaussianFlowWAM",
    "LinearWorld",
    "gaussian_velocity",
    "mixture_log_prob",
]
