"""One typing rule for every dialect, against a real server on 127.0.0.1 and a real client: a
flag is a boolean (never 1 or "true"), and booleans are no numbers, as arrays or as lists."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from tests.serve.conftest import TASK, observation, planner_config
from wcd.serve import BackgroundServer, PolicyClient, ServerConfig
from wcd.serve.client import ServerError
from wcd.serve.wire import packb


def code_of(reply: Any) -> str | None:
    if isinstance(reply, str):  # an openpi refusal
        return reply.split("(")[1].split(")")[0]
    return reply.get("error", {}).get("code")


@pytest.mark.parametrize(
    "msg",
    [
        {"reset": 1, "prompt": TASK},  # LingBot-VA's reset
        {"reset": 1},  # openpi's bare reset
        {"reset": "true", "prompt": TASK},
        {"compute_kv_cache": 1, "obs": []},
    ],
    ids=["lingbot-reset-1", "openpi-reset-1", "reset-text", "kv-cache-1"],
)
def test_message_flags_are_booleans_in_every_dialect(wam, msg) -> None:
    with (
        BackgroundServer(wam, ServerConfig(port=0), planner_config(2)) as srv,
        PolicyClient(port=srv.port) as c,
    ):
        reply = c.send_raw(packb(msg))
        assert code_of(reply) == "bad_request", reply
        assert "must be true or false" in str(reply)
        with pytest.raises(ServerError, match="no state"):  # nothing was started
            c.request({"type": "status", "task": TASK})


def test_an_openpi_observation_with_reset_1_is_refused_as_text(wam) -> None:
    obs = observation(0)
    msg = {"observation/image": obs["image"], "prompt": TASK, "reset": 1}
    with (
        BackgroundServer(wam, ServerConfig(port=0), planner_config(2)) as srv,
        PolicyClient(port=srv.port) as c,
    ):
        reply = c.send_raw(packb(msg))
    assert isinstance(reply, str) and "(bad_request)" in reply, reply


@pytest.mark.parametrize("form", ["array", "list", "mixed-list"])
def test_bools_are_no_numbers_as_arrays_or_lists(wam, form) -> None:
    """The same rule for a state and for executed actions, whatever container carries them."""
    length, dim = wam.spec.action_shape
    obs = observation(0)
    state_dim = obs["state"].shape[-1]

    def bools(shape: tuple[int, ...]) -> Any:
        arr = np.ones(shape, dtype=bool)
        if form == "array":
            return arr
        values = arr.astype(float).tolist() if form == "mixed-list" else arr.tolist()
        flat = values if len(shape) == 1 else values[0]
        flat[0] = True  # one bool among floats: numpy would cast it to 1.0
        return values

    with (
        BackgroundServer(wam, ServerConfig(port=0), planner_config(2)) as srv,
        PolicyClient(port=srv.port) as c,
    ):
        c.reset(TASK, seed=0)
        bad = {"image": obs["image"], "state": bools((state_dim,))}
        with pytest.raises(ServerError) as err:
            c.request({"type": "infer", "observation": bad})
        assert err.value.code == "bad_observation" and "number" in str(err.value)
        c.infer(obs["image"], obs["state"])
        frames = observation(1, frames=wam.spec.frames_per_chunk)
        with pytest.raises(ServerError) as err:
            c.request(
                {
                    "type": "feedback",
                    "observation": frames,
                    "executed_actions": bools((length, dim)),
                }
            )
        assert err.value.code == "bad_request" and "number" in str(err.value)
        assert c.request({"type": "status"})["pending"]  # refused: the chunk still waits
