"""The robot-side agents, under their former name: they are `wcd_client.runtime` (the
`wcd-client` distribution, which installs without torch)."""

from __future__ import annotations

from wcd_client.runtime import (
    AGENTS,
    LingBotAgent,
    RemoteAgent,
    RemoteEpisode,
    run_lingbot_episode,
    run_remote_episode,
)

__all__ = [
    "AGENTS",
    "LingBotAgent",
    "RemoteAgent",
    "RemoteEpisode",
    "run_lingbot_episode",
    "run_remote_episode",
]
