"""The wcd dialect: maps with a ``type`` field, answered by maps with the same ``type``.

    {"type": "reset", "task": str, "seed": int?}             -> episode, buffer size, warm
    {"type": "infer", "observation": {...}?}                 -> "actions" [L, A] and the summary
    {"type": "feedback", "observation": {...},
     "executed_actions": [L', A]?}                           -> "record" of the audited step
    {"type": "metadata"}                                     -> the server's metadata
    {"type": "status", "task": str?}                         -> the task's stored online state

Only the first infer of an episode reads its observation; later frames arrive through feedback.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from wcd.serve.core import SessionCore
from wcd.serve.errors import ProtocolError
from wcd.serve.inputs import InputReader


class WcdDialect:
    """Translates wcd messages into calls of the session core.

    Args:
        core: the session's episode and planner.
        inputs: the reader of observations and executed actions.
        metadata: the server's metadata map (the reply to ``metadata``).
    """

    def __init__(
        self,
        core: SessionCore,
        inputs: InputReader,
        metadata: Callable[[], dict[str, Any]],
    ) -> None:
        self.core = core
        self.inputs = inputs
        self.metadata = metadata

    def handle(self, msg: dict[str, Any]) -> dict[str, Any]:
        """Answer a map with a ``type`` field."""
        kind = msg["type"]
        handler = (
            {
                "reset": self.reset,
                "infer": self.infer,
                "feedback": self.feedback,
                "metadata": lambda m: {"type": "metadata", **self.metadata()},
                "status": self.status,
            }.get(kind)
            if isinstance(kind, str)
            else None
        )
        if handler is None:
            raise ProtocolError(
                "unknown_message",
                f"unknown message type {kind!r}; expected reset, infer, feedback, metadata or status",
            )
        return handler(msg)

    def reset(self, msg: dict[str, Any]) -> dict[str, Any]:
        task = msg.get("task", msg.get("prompt"))
        if not isinstance(task, str) or not task.strip():
            raise ProtocolError(
                "bad_request", "reset needs a non-empty string 'task' (or 'prompt')"
            )
        seed = msg.get("seed")
        if seed is not None and (
            not isinstance(seed, int | np.integer)
            or isinstance(seed, bool)
            or not 0 <= seed < 2**63
        ):
            raise ProtocolError(
                "bad_request", f"seed must be an integer in [0, 2^63), got {seed!r}"
            )
        core = self.core
        core.start(task, None if seed is None else int(seed))
        state = core.planner.state
        assert state is not None
        return {
            "type": "reset",
            "task": task,
            "seed": core.seed,
            "episode": state.episodes,
            "buffer": len(state.buffer),
            "warm": state.warm,
        }

    def infer(self, msg: dict[str, Any]) -> dict[str, Any]:
        core = self.core
        core.ready_to_infer()
        # later frames arrive through feedback; an observation on a later infer is ignored
        observation = (
            self.inputs.observation(msg.get("observation"), first=True) if core.step == 0 else None
        )
        decision = core.act(observation)
        actions = core.to_robot(decision.actions)
        return {"type": "infer", "actions": actions, **core.summary(decision, msg)}

    def feedback(self, msg: dict[str, Any]) -> dict[str, Any]:
        if not self.core.pending:
            raise ProtocolError("out_of_order", "feedback needs an infer first (nothing to audit)")
        observation = self.inputs.observation(msg.get("observation"), first=False)
        executed = msg.get("executed_actions")
        if executed is not None:
            executed = self.inputs.actions(executed, "executed_actions")
        record = self.core.observe(observation, executed)
        return {"type": "feedback", "record": record}

    def status(self, msg: dict[str, Any]) -> dict[str, Any]:
        task = msg.get("task", self.core.task)
        if not isinstance(task, str):
            raise ProtocolError("bad_request", "status needs a 'task' (or a reset first)")
        return {"type": "status", **self.core.status(task)}
