"""Rendering settings beside the camera: read back from JSON, checked, never guessed."""

from __future__ import annotations

import pytest

from wcd.base.rendering import RENDERING_FIELDS, rendering_options


def test_json_values_become_env_config_values() -> None:
    options = rendering_options(
        {
            "fast_render": False,
            "goal_marker": True,
            "goal_marker_size": 1,
            "goal_marker_rgba": [0, 1, 0.5, 1],
        }
    )
    assert options == {
        "fast_render": False,
        "goal_marker": True,
        "goal_marker_size": 1.0,
        "goal_marker_rgba": (0.0, 1.0, 0.5, 1.0),
    }
    assert isinstance(options["goal_marker_size"], float)
    assert rendering_options({}) == {}


def test_every_field_is_an_env_config_field_with_that_default_kind() -> None:
    from wcd.envs import EnvConfig

    defaults = EnvConfig()
    record = {name: getattr(defaults, name) for name in RENDERING_FIELDS}
    assert rendering_options(record) == record  # the defaults pass unchanged


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"camera": "corner4"}, "unknown rendering settings 'camera'"),
        ({"fast_render": "false"}, "fast_render must be true or false"),
        ({"goal_marker": 1}, "goal_marker must be true or false"),
        ({"goal_marker_size": 0}, "goal_marker_size must be a positive number"),
        ({"goal_marker_size": float("nan")}, "goal_marker_size must be a positive number"),
        ({"goal_marker_size": True}, "goal_marker_size must be a positive number"),
        ({"goal_marker_rgba": [0, 1, 0]}, "goal_marker_rgba must be 4 numbers"),
        ({"goal_marker_rgba": [0, 1, 0, 2]}, "goal_marker_rgba must be 4 numbers"),
        ({"goal_marker_rgba": "green"}, "goal_marker_rgba must be 4 numbers"),
    ],
)
def test_a_damaged_record_is_refused(settings: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        rendering_options(settings)
