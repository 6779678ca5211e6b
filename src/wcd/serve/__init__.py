"""Deployment: WCD behind a websocket policy server (openpi's wire format, LingBot-VA's messages).

Server side: `PolicyServer` / `BackgroundServer` with `ServerConfig` (`wcd serve`); the messages
are in `wcd.serve.session`, and docs/serving.md describes them. The robot side is its own
distribution, `wcd-client` (numpy, msgpack, websockets; no torch): `wcd_client.PolicyClient`,
`wcd_client.run_remote_episode`, and the wire format `wcd_client.wire`, which this server
imports. Its names are re-exported here for code that imports them from `wcd.serve` (as are the
modules `wcd.serve.client`, `wcd.serve.runtime` and `wcd.serve.wire`); importing `wcd.serve`
imports the server and so torch, and a robot's environment imports `wcd_client` instead.
"""

from __future__ import annotations

from wcd.serve.background import BackgroundServer
from wcd.serve.server import PolicyServer
from wcd.serve.server_config import ServerConfig
from wcd.serve.session import (
    ERROR_CODES,
    PROTOCOL_VERSION,
    ProtocolError,
    Session,
    SessionConfig,
)
from wcd_client import (
    PolicyClient,
    RemoteEpisode,
    ServerError,
    WireError,
    packb,
    run_lingbot_episode,
    run_remote_episode,
    unpackb,
)

__all__ = [
    "ERROR_CODES",
    "PROTOCOL_VERSION",
    "BackgroundServer",
    "PolicyClient",
    "PolicyServer",
    "ProtocolError",
    "RemoteEpisode",
    "ServerConfig",
    "ServerError",
    "Session",
    "SessionConfig",
    "WireError",
    "packb",
    "run_lingbot_episode",
    "run_remote_episode",
    "unpackb",
]
