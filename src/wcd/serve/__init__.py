"""Deployment: WCD behind a websocket policy server (openpi's wire format, LingBot-VA's messages).

Server side: `PolicyServer` / `BackgroundServer` with `ServerConfig` (`wcd serve`). Robot side:
`PolicyClient` and `run_remote_episode` (`wcd client`). The wire format is in `wcd.serve.wire`,
the messages in `wcd.serve.session`; docs/serving.md describes both.

Importing this package needs the ``serve`` extra (websockets, msgpack).
"""

from wcd.serve.client import PolicyClient, ServerError
from wcd.serve.runtime import RemoteEpisode, run_lingbot_episode, run_remote_episode
from wcd.serve.server import BackgroundServer, PolicyServer, ServerConfig
from wcd.serve.session import ERROR_CODES, PROTOCOL_VERSION, ProtocolError, Session, SessionConfig
from wcd.serve.wire import WireError, packb, unpackb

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
