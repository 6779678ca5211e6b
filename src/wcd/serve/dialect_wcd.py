"""The wcd dialect: maps with a ``type`` field, answered by maps with the same ``type``.

    {"type": "reset", "task": str, "seed": int?}             -> episode, buffer size, warm
    {"type": "infer", "observation": {...}?}                 -> "actions" [L, A] and the summary
    {"type": "feedback", "observation": {...},
     "executed_actions": [L', A]?}                           -> "record" of the audited step
    {"type": "metadata"}                                     -> the server's metadata
    {"type": "status", "task": str?}                         -> the task's stored online state
    {"type": "trained"}                                      -> "trained": the training results
                                                                not reported yet, waited for

Where the predictor trains in the background (`PlannerConfig.predictor_update` deferred, the
default of `wcd serve`), a feedback is answered first:
the feedback's record then has ``"training": "background"`` and no ``train_loss`` yet, and the
results arrive as ``"trained": [{"step", "train_loss", "predictor_train"}]`` in later infer
replies, or all at once from ``trained`` (at the end of an episode).

Only the first infer of an episode reads its observation; later frames arrive through feedback.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from wcd.serve.core import SessionCore
from wcd.serve.errors import ProtocolError, brief
from wcd.serve.inputs import InputReader, parse_seed, parse_task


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
                "trained": lambda m: {"type": "trained", "trained": self.core.trained(wait=True)},
            }.get(kind)
            if isinstance(kind, str)
            else None
        )
        if handler is None:
            raise ProtocolError(
                "unknown_message",
                f"unknown message type {brief(kind)}; expected reset, infer, feedback, metadata, "
                "status or trained",
            )
        return handler(msg)

    def reset(self, msg: dict[str, Any]) -> dict[str, Any]:
        task, seed = parse_task(msg), parse_seed(msg.get("seed"))
        core = self.core
        core.start(task, seed)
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
        core.check_infer()
        options = core.reply_options(msg)
        # later frames arrive through feedback; an observation on a later infer is ignored
        observation = (
            self.inputs.observation(msg.get("observation"), first=True) if core.first_step else None
        )
        actions, summary = core.decide(observation, options)
        return {"type": "infer", "actions": actions, **summary, **_trained(core)}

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


def _trained(core: SessionCore) -> dict[str, Any]:
    """The ``trained`` field of a reply: training results finished since the last report."""
    done = core.trained(wait=False)
    return {"trained": done} if done else {}
