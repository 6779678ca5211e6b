"""The loop of one episode: reset, act, execute the chunk, observe, repeat.

    episode = run_episode(PlannerAgent(planner), env, seed=0, scene="hard")
    episode.success, episode.steps

The loop is numpy only, and the robot side runs the same one through a policy server, so it
lives in the `wcd-client` distribution (`wcd_client.loop`, which documents it) and is imported
from there: the `Agent` and `Environment` interfaces, `ChunkResult`, `ChunkOutcome`, `execute`,
`EpisodeRunner` and `run_episode`.
"""

from __future__ import annotations

from wcd_client.loop import (
    Agent,
    BranchableEnvironment,
    ChunkOutcome,
    ChunkResult,
    Environment,
    Episode,
    EpisodeRunner,
    execute,
    run_episode,
)

__all__ = [
    "Agent",
    "BranchableEnvironment",
    "ChunkOutcome",
    "ChunkResult",
    "Environment",
    "Episode",
    "EpisodeRunner",
    "execute",
    "run_episode",
]
