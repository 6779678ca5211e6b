"""Episodes: one loop over an environment and an agent, and the branching that measures them.

- `wcd.rollout.loop`: the `Agent` and `Environment` interfaces, `run_episode` and
  `EpisodeRunner` (numpy only: the robot-side client runs the same loop);
- `wcd.rollout.agents`: the in-process planner (`PlannerAgent`) and the backbone's base policy
  (`BaseAgent`), `make_env`;
- `wcd.rollout.branching`: privileged hooks that execute every candidate from one simulator
  state (`BranchHindsight`, `branch_prefix`).

The robot-side agents that talk to a policy server live with the client (`wcd.serve.runtime`).
"""

from wcd.rollout.loop import (
    Agent,
    BranchableEnvironment,
    Environment,
    Episode,
    EpisodeRunner,
    execute,
    run_episode,
)

__all__ = [
    "Agent",
    "BranchableEnvironment",
    "Environment",
    "Episode",
    "EpisodeRunner",
    "execute",
    "run_episode",
]
