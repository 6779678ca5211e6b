"""The processors ``--policy.type=wcd`` runs with: LeRobot's defaults, identity-normalized."""

from __future__ import annotations

from typing import Any


def make_wcd_pre_post_processors(config: Any, dataset_stats: Any = None) -> Any:
    """LeRobot's default pipeline pair (batch dimension, device, identity normalization)."""
    from lerobot.processor import make_default_pre_post_processors

    return make_default_pre_post_processors(config, dataset_stats)
