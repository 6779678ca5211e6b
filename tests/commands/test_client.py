"""``wcd client`` renders what the server's backbone was trained on."""

from __future__ import annotations

import pytest

from wcd.commands.client import env_options


def test_the_client_renders_the_announced_camera_and_image_size() -> None:
    meta = {
        "camera": "corner4",
        "observation": {"image": {"shape": [96, 128, 3], "dtype": "|u1"}, "state": {"shape": [4]}},
    }
    assert env_options(meta) == {"camera": "corner4", "height": 96, "width": 128}


def test_an_unknown_camera_or_any_size_leaves_the_environments_defaults() -> None:
    any_size = {"camera": None, "observation": {"image": {"shape": [-1, -1, 3], "dtype": "|u1"}}}
    assert env_options(any_size) == {}
    assert env_options({}) == {}  # a server that announces neither
    assert env_options({"observation": {"cam": {"shape": [64, 64, 3]}}}, image_key="cam") == {
        "height": 64,
        "width": 64,
    }


@pytest.mark.integration
def test_wcd_client_runs_episodes_on_a_backbone_of_another_camera_and_size(capsys) -> None:
    """A served backbone trained on 96x96 corner4 frames without the goal sphere: the client
    renders those, so the server accepts every observation (a 64x64 frame would be refused)."""
    from tests.serve.conftest import planner_config
    from wcd.cli import main
    from wcd.serve import BackgroundServer, ServerConfig
    from wcd.testing.tiny import random_tiny_wam
    from wcd.wam.tiny.backbone import TinyWAM
    from wcd_client import PolicyClient

    net = random_tiny_wam(("reach",), image_size=96).net
    wam = TinyWAM(net, name="tiny-wam:96", camera="corner4", rendering={"goal_marker": False})
    with BackgroundServer(wam, ServerConfig(port=0), planner_config(2)) as srv:
        port = str(srv.port)
        with PolicyClient(port=srv.port) as client:  # what the client renders with
            assert client.metadata["rendering"] == {"goal_marker": False}
            assert env_options(client.metadata)["goal_marker"] is False
        code = main(
            ["client", "--port", port, "--task", "reach", "--seeds", "0,1", "--max_steps", "16"]
        )
    out = capsys.readouterr().out
    assert code == 0, out
    assert out.count("reach easy seed") == 2 and "in 16 steps" in out


def test_the_client_renders_with_the_announced_rendering_settings() -> None:
    meta = {
        "camera": "corner4",
        "rendering": {"fast_render": False, "goal_marker_rgba": [1, 0, 0, 1]},
    }
    assert env_options(meta) == {
        "camera": "corner4",
        "fast_render": False,
        "goal_marker_rgba": (1.0, 0.0, 0.0, 1.0),
    }
    assert env_options({"rendering": {}}) == {}
    with pytest.raises(ValueError, match="unknown rendering settings 'shadows'"):
        env_options({"rendering": {"shadows": False}})
    with pytest.raises(ValueError, match="no map"):
        env_options({"rendering": [["fast_render", False]]})
