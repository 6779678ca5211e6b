"""The robot side of WCD's policy server: the client, the wire format and the episode loop.

    from wcd_client import PolicyClient, run_remote_episode

    with PolicyClient("127.0.0.1", 8000) as client:
        result = run_remote_episode(client, env, seed=0)

Its own distribution, `wcd-client` (numpy, msgpack and websockets; no torch, no wcd), so that it
installs in a robot's environment as it is. The server (`wcd serve`, the `wcd` distribution)
imports its wire format and episode loop from here, so both ends share one codec and one loop.

- `wcd_client.client`: `PolicyClient`, `ServerError`;
- `wcd_client.runtime`: `RemoteAgent`, `LingBotAgent`, `run_remote_episode`,
  `run_lingbot_episode`, `RemoteEpisode`;
- `wcd_client.loop`: the `Agent` and `Environment` interfaces, `ChunkResult`, `run_episode`;
- `wcd_client.stepwise`: `StepwiseAgent`, an agent fed one observation per control step (hosts
  that own the loop, as LeRobot's evaluation does);
- `wcd_client.wire`: the msgpack-numpy codec (`packb`, `unpackb`, `WireError`);
- `wcd_client.errors`: the error codes a refusal carries.
"""

from __future__ import annotations

from wcd_client.client import PolicyClient, ServerError
from wcd_client.errors import ERROR_CODES
from wcd_client.loop import Agent, ChunkOutcome, ChunkResult, Environment, Episode, run_episode
from wcd_client.runtime import (
    LingBotAgent,
    RemoteAgent,
    RemoteEpisode,
    run_lingbot_episode,
    run_remote_episode,
)
from wcd_client.stepwise import StepwiseAgent
from wcd_client.wire import DecodeLimits, WireError, packb, unpackb

__version__ = "0.1.0"

__all__ = [
    "ERROR_CODES",
    "Agent",
    "ChunkOutcome",
    "ChunkResult",
    "DecodeLimits",
    "Environment",
    "Episode",
    "LingBotAgent",
    "PolicyClient",
    "RemoteAgent",
    "RemoteEpisode",
    "ServerError",
    "StepwiseAgent",
    "WireError",
    "__version__",
    "packb",
    "run_episode",
    "run_lingbot_episode",
    "run_remote_episode",
    "unpackb",
]
