"""The dialect-free core of a session: reset, infer and feedback over one `Planner`.

The message formats (`dialect_wcd`, `dialect_openpi`, `dialect_lingbot`) translate their
messages into these calls and the results into their replies. The core owns the episode (task,
seed, step) and the order of calls: an infer must be answered by a feedback before the next
infer. Every refusal is a `ProtocolError`, raised before the planner is touched.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from wcd.base.jsonable import jsonable
from wcd.planner import Decision, Planner, PlannerConfig
from wcd.serve.config import SessionConfig
from wcd.serve.errors import ProtocolError
from wcd.wam.protocol import Observation, RobotActionTransform, WorldActionModel


def _identity(actions: np.ndarray) -> np.ndarray:
    return actions


class SessionCore:
    """One connection's episode over a shared backbone and task-state store.

    Args:
        model: the backbone (shared by all sessions; only read).
        planner_config: how the planner chooses.
        store: the shared per-task state store.
        config: the default task and reply options.
    """

    def __init__(
        self,
        model: WorldActionModel,
        planner_config: PlannerConfig,
        store: Any,
        config: SessionConfig,
    ) -> None:
        self.model = model
        self.config = config
        self.planner = Planner(model, planner_config, store=store)
        self.spec = model.spec
        # the backbone's own action units at the boundary (e.g. LingBot-VA's quantile scaling);
        # without the declared transform actions cross unchanged
        self.to_robot: Callable[[np.ndarray], np.ndarray] = _identity
        self.from_robot: Callable[[np.ndarray], np.ndarray] = _identity
        if isinstance(model, RobotActionTransform):
            self.to_robot, self.from_robot = model.to_robot_actions, model.from_robot_actions
        self.task: str | None = None
        self.seed: int | None = None
        self.step = 0
        self.pending = False
        """An infer was answered and waits for its feedback."""
        self.episodes = 0
        self._on_start: list[Callable[[], None]] = []

    def on_start(self, callback: Callable[[], None]) -> None:
        """Call `callback` whenever an episode starts (a dialect's per-episode state)."""
        self._on_start.append(callback)

    # -- episode --------------------------------------------------------------------------------
    def start(self, task: str, seed: int | None) -> None:
        """Start an episode of `task` (a refused task leaves the running episode as it was)."""
        # ask the backbone first: a task it refuses must not reach the planner, which would
        # already have half-reset the running episode and created a state for the task
        try:
            self.model.reset(task)
        except ValueError as exc:  # e.g. a task the backbone does not know
            raise ProtocolError("bad_request", str(exc)) from None
        try:
            self.planner.reset(task, seed=seed)
        except ValueError as exc:  # e.g. an unreadable saved state of this task
            raise ProtocolError("bad_request", str(exc)) from None
        self.task, self.step, self.pending = task, 0, False
        self.seed = self.planner.episode_seed
        self.episodes += 1
        for callback in self._on_start:
            callback()

    def ensure_episode(self) -> None:
        """Start the default task's episode where no reset came first (openpi clients)."""
        if self.task is None:
            if self.config.default_task is None:
                raise ProtocolError("out_of_order", "reset (with a task) before the first infer")
            self.start(self.config.default_task, None)

    def ready_to_infer(self) -> None:
        """Refuse an infer out of order: before any episode, or while a chunk awaits feedback."""
        self.ensure_episode()
        if self.pending:
            raise ProtocolError(
                "out_of_order",
                "send the feedback of the previous chunk (its key frames) before the next infer",
            )

    # -- infer and feedback ---------------------------------------------------------------------
    def act(self, observation: Observation | None) -> Decision:
        """Choose the next chunk; `observation` is required at the first step and ignored by
        the dialects later (later frames arrive through feedback)."""
        self.ready_to_infer()
        if self.step == 0 and observation is None:
            raise ProtocolError(
                "bad_observation", "the first infer of an episode needs an observation"
            )
        try:
            decision = self.planner.act(observation)
        except (ValueError, RuntimeError) as exc:
            raise ProtocolError("bad_request", str(exc)) from None
        self.pending = True
        return decision

    def observe(self, observation: Observation, executed: np.ndarray | None) -> dict[str, Any]:
        """Audit the pending chunk against its real key frames; the step's record as a map."""
        try:
            record = self.planner.observe(observation, executed_actions=executed)
        except (ValueError, RuntimeError) as exc:
            raise ProtocolError("bad_request", str(exc)) from None
        self.pending = False
        self.step += 1
        return jsonable(record.to_dict())

    def summary(self, decision: Decision, msg: dict[str, Any]) -> dict[str, Any]:
        """The reply fields every dialect's infer shares: how the chunk was chosen, and the
        candidates or latents where the message (or the config) asks for them."""
        rec = decision.record
        out: dict[str, Any] = {
            "chosen": rec.chosen,
            "step": rec.step,
            "phase": rec.phase,
            "lam": rec.lam,
        }
        want_c = msg.get("return_candidates", self.config.return_candidates)
        want_l = msg.get("return_latents", self.config.return_latents)
        if want_c is True:
            out["scores"] = jsonable(rec.scores)
            out["candidates"] = self.to_robot(
                decision.candidates.actions.detach().to(torch.float32).numpy()
            )
        if want_l is True:
            out["latents"] = decision.candidates.video.detach().to(torch.float32).numpy()
        return out

    # -- state ----------------------------------------------------------------------------------
    def status(self, task: str) -> dict[str, Any]:
        """The stored online state of `task` and this session's position in its episode."""
        store = self.planner.store
        known = task in store.tasks() or (store.directory is not None and store.path(task).exists())
        if not known:  # never create state for a task nobody has run
            raise ProtocolError("bad_request", f"no state for task {task!r} yet")
        state = store.get(task)
        weights = torch.cat([p.detach().flatten() for p in state.predictor.model.parameters()])
        return {
            "task": task,
            "episodes": state.episodes,
            "buffer": len(state.buffer),
            "added": state.buffer.added,
            "updates": state.predictor.updates,
            "warm": state.warm,
            # a fingerprint of the predictor's weights, to check that state survives and is private
            "predictor_checksum": float(weights.double().sum()),
            "step": self.step,
            "pending": self.pending,
        }
