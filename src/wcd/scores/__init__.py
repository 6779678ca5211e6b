"""Candidate scores (lower is better for all of them) and planning-time features."""

from wcd.scores.effort import path_effort
from wcd.scores.features import Features, candidate_features, feature_dims
from wcd.scores.normalize import argmin_choice, fuse, zscore
from wcd.scores.surprisal import (
    Surprisal,
    SurprisalAccumulator,
    SurprisalConfig,
    base_surprisal,
    draw_probes,
    exact_divergence,
    hutchinson_divergence,
    replay_surprisal,
)

__all__ = [
    "Features",
    "Surprisal",
    "SurprisalAccumulator",
    "SurprisalConfig",
    "argmin_choice",
    "base_surprisal",
    "candidate_features",
    "draw_probes",
    "exact_divergence",
    "feature_dims",
    "fuse",
    "hutchinson_divergence",
    "path_effort",
    "replay_surprisal",
    "zscore",
]
