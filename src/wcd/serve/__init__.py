"""Deployment: WCD behind a websocket policy server (openpi's wire format, LingBot-VA's messages).

Server side: `PolicyServer` / `BackgroundServer` with `ServerConfig` (`wcd serve`). Robot side:
`PolicyClient` and `run_remote_episode` (`wcd client`). The wire format is in `wcd.serve.wire`,
the messages in `wcd.serve.session`; docs/serving.md describes both.

The names below are imported on first access (module ``__getattr__``), so that the robot side
(`wcd.serve.client`, `wcd.serve.runtime`, `wcd.serve.wire`) imports with numpy, msgpack and
websockets alone: the server side needs torch and the planner, and a robot's environment may
have neither. ``from wcd.serve import BackgroundServer, PolicyClient`` works as before.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from wcd.serve.background import BackgroundServer
    from wcd.serve.client import PolicyClient, ServerError
    from wcd.serve.runtime import RemoteEpisode, run_lingbot_episode, run_remote_episode
    from wcd.serve.server import PolicyServer, ServerConfig
    from wcd.serve.session import (
        ERROR_CODES,
        PROTOCOL_VERSION,
        ProtocolError,
        Session,
        SessionConfig,
    )
    from wcd.serve.wire import WireError, packb, unpackb

_WHERE = {
    "PolicyClient": "wcd.serve.client",
    "ServerError": "wcd.serve.client",
    "RemoteEpisode": "wcd.serve.runtime",
    "run_lingbot_episode": "wcd.serve.runtime",
    "run_remote_episode": "wcd.serve.runtime",
    "BackgroundServer": "wcd.serve.background",
    "PolicyServer": "wcd.serve.server",
    "ServerConfig": "wcd.serve.server_config",
    "ERROR_CODES": "wcd.serve.session",
    "PROTOCOL_VERSION": "wcd.serve.session",
    "ProtocolError": "wcd.serve.session",
    "Session": "wcd.serve.session",
    "SessionConfig": "wcd.serve.session",
    "WireError": "wcd.serve.wire",
    "packb": "wcd.serve.wire",
    "unpackb": "wcd.serve.wire",
}
"""Each public name and the module that defines (or re-exports) it."""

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


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
