"""How a camera frame was rendered, beside the camera's name and the image size.

A backbone sees the pixels of its training frames: a dataset collected with
``--collect.env.fast_render false --collect.env.goal_marker false`` (the multisampled, shadowed
view of LeRobot's own Meta-World environment, no goal sphere) trains a backbone that must be
observed the same way. The dataset records these `wcd.envs.EnvConfig` fields, training copies
them into the model's config (``dataset.rendering``), and every runner that renders for a
backbone (`wcd.rollout.agents.make_env`, ``wcd client`` from the server's metadata) applies
them. Plain values, so that backbones and configs carry them without importing the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

RENDERING_FIELDS: tuple[str, ...] = (
    "fast_render",
    "goal_marker",
    "goal_marker_size",
    "goal_marker_rgba",
)
"""The `wcd.envs.EnvConfig` fields, beside the camera and the image size, that change the pixels
of an Easy scene's frame."""


def rendering_options(settings: Mapping[str, Any]) -> dict[str, Any]:
    """`settings` (a map of `RENDERING_FIELDS`, as JSON reads them back) as `EnvConfig` keyword
    values: lists become tuples. Raises ValueError for another name or a value of the wrong
    kind, so that a damaged record never renders a view the backbone was not trained on."""
    unknown = sorted(set(settings) - set(RENDERING_FIELDS))
    if unknown:
        raise ValueError(
            f"unknown rendering settings {', '.join(map(repr, unknown))}; "
            f"known: {', '.join(RENDERING_FIELDS)}"
        )
    options: dict[str, Any] = {}
    for name, value in settings.items():
        if name in ("fast_render", "goal_marker"):
            if not isinstance(value, bool):
                raise ValueError(f"rendering setting {name} must be true or false, got {value!r}")
        elif name == "goal_marker_size":
            if not (_number(value) and value > 0):
                raise ValueError(f"goal_marker_size must be a positive number, got {value!r}")
            value = float(value)
        else:  # goal_marker_rgba
            if not (
                isinstance(value, (list, tuple))
                and len(value) == 4
                and all(_number(c) and 0.0 <= c <= 1.0 for c in value)
            ):
                raise ValueError(f"goal_marker_rgba must be 4 numbers in [0, 1], got {value!r}")
            value = tuple(float(c) for c in value)
        options[name] = value
    return options


def _number(value: Any) -> bool:
    """A finite int or float that is not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
