"""The dialect-free core of a session: reset, infer and feedback over one `Planner`.

The message formats (`dialect_wcd`, `dialect_openpi`, `dialect_lingbot`) translate their
messages into these calls and the results into their replies. The core owns the episode (task,
seed, step) and the order of calls: an infer must be answered by a feedback before the next
infer. Every refusal is a `ProtocolError`, raised before the planner is touched, with one
exception: a chunk that comes out of the planner non-finite is refused after it, and the
planner is put back where it was (`decide`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from wcd.base.jsonable import jsonable
from wcd.online.store import TaskStateStore
from wcd.planner import Decision, Planner, PlannerConfig
from wcd.scores.demo_progress import ProgressHead
from wcd.serve.config import SessionConfig
from wcd.serve.errors import ProtocolError, brief
from wcd.serve.inputs import parse_flag
from wcd.wam.protocol import Observation, RobotActionTransform, WorldActionModel


def _identity(actions: np.ndarray) -> np.ndarray:
    return actions


def _refuse_non_finite(what: str) -> ProtocolError:
    return ProtocolError(
        "bad_request",
        f"the planner's {what} for this episode are not finite (NaN or inf); nothing was sent "
        "and the episode is unchanged (check the observation, or reset)",
    )


def _finite(values: np.ndarray, what: str) -> np.ndarray:
    """`values` as a float32 array, refused where any is NaN or inf: a robot must never
    receive such an action."""
    with np.errstate(over="ignore", invalid="ignore"):
        arr = np.ascontiguousarray(values, dtype=np.float32)
    if not np.isfinite(arr).all():
        raise _refuse_non_finite(what)
    return arr


class SessionCore:
    """One connection's episode over a shared backbone and task-state store.

    Args:
        model: the backbone (shared by all sessions; only read).
        planner_config: how the planner chooses.
        store: the shared per-task state store.
        config: the default task and reply options.
        progress_head: the demonstration-progress head (default: `planner_config`'s file).
    """

    def __init__(
        self,
        model: WorldActionModel,
        planner_config: PlannerConfig,
        store: TaskStateStore,
        config: SessionConfig,
        progress_head: ProgressHead | None = None,
    ) -> None:
        self.model = model
        self.config = config
        self.planner = Planner(model, planner_config, store=store, progress_head=progress_head)
        self.spec = model.spec
        # the backbone's own action units at the boundary (e.g. LingBot-VA's quantile scaling);
        # without the declared transform actions cross unchanged
        self.to_robot: Callable[[np.ndarray], np.ndarray] = _identity
        self.from_robot: Callable[[np.ndarray], np.ndarray] = _identity
        if isinstance(model, RobotActionTransform):
            self.to_robot, self.from_robot = model.to_robot_actions, model.from_robot_actions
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
        for callback in self._on_start:
            callback()

    # the episode is the planner's: the session only reads it
    @property
    def task(self) -> str | None:
        """The running episode's task (None before the first episode)."""
        return self.planner.task

    @property
    def seed(self) -> int | None:
        """The running episode's seed (None before the first episode)."""
        return None if self.planner.task is None else self.planner.episode_seed

    @property
    def step(self) -> int:
        """Chunks of the episode fed back so far."""
        return self.planner.step

    @property
    def pending(self) -> bool:
        """An infer was answered and waits for its feedback."""
        return self.planner.pending

    @property
    def episodes(self) -> int:
        """Episodes this session has started."""
        return self.planner.episodes

    def check_infer(self) -> None:
        """Refuse an infer out of order: before any episode (without a default task), or while
        a chunk awaits feedback. Starts nothing, so that the rest of the message can be checked
        before the episode changes."""
        if self.task is None and self.config.default_task is None:
            raise ProtocolError("out_of_order", "reset (with a task) before the first infer")
        if self.pending:
            raise ProtocolError(
                "out_of_order",
                "send the feedback of the previous chunk (its key frames) before the next infer",
            )

    @property
    def first_step(self) -> bool:
        """The next infer is an episode's first (it reads the observation): no episode yet, or
        none of its chunks observed."""
        return self.task is None or self.step == 0

    def reply_options(self, msg: dict[str, Any]) -> tuple[bool, bool]:
        """Whether an infer's reply carries the candidates and the latents (the message's
        ``return_candidates`` and ``return_latents``, else the config's)."""
        return (
            parse_flag(msg, "return_candidates", self.config.return_candidates),
            parse_flag(msg, "return_latents", self.config.return_latents),
        )

    # -- infer and feedback ---------------------------------------------------------------------
    def decide(
        self, observation: Observation | None, options: tuple[bool, bool] = (False, False)
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Choose the next chunk: its actions [L, A] in robot units (float32) and the reply
        fields every dialect's infer shares (`summary`).

        `observation` is required at the first step and ignored by the dialects later (later
        frames arrive through feedback); `options` are `reply_options`. Starts the default
        task's episode where no reset came first (openpi clients). Nothing non-finite is ever
        returned: a chunk whose actions, candidates or imagined video are NaN or inf is refused,
        and the planner is put back as it was before, with no chunk pending.
        """
        self.check_infer()
        if self.task is None:
            assert self.config.default_task is not None  # check_infer refused it otherwise
            self.start(self.config.default_task, None)
        if self.step == 0 and observation is None:
            raise ProtocolError(
                "bad_observation", "the first infer of an episode needs an observation"
            )
        before = self.planner.position()
        try:
            decision = self.planner.act(observation)
        except (ValueError, RuntimeError) as exc:
            self.planner.withdraw(before)
            raise ProtocolError("bad_request", str(exc)) from None
        try:
            actions = _finite(self.to_robot(decision.actions), "actions")
            limit = self.config.action_limit
            if limit is not None:  # the robot's range: the chunk sent, as it will execute
                actions = np.clip(actions, -limit, limit)
            summary = self.summary(decision, options)
            # an audit against a non-finite video could never complete: every feedback of the
            # chunk would be refused, and every infer after it
            if not bool(torch.isfinite(decision.candidates.video).all()):
                raise _refuse_non_finite("imagined video")
        except ProtocolError:
            self.planner.withdraw(before)  # no chunk pending, the first observation not committed
            raise
        return actions, summary

    def observe(
        self, observation: Observation, executed: np.ndarray | None, trailing: bool = False
    ) -> dict[str, Any]:
        """Audit the pending chunk against its real key frames; the step's record as a map.

        `trailing`: the frames are the chunk's last key frames (openpi's next observation), and
        the ones before them are masked (`Planner.observe`)."""
        try:
            record = self.planner.observe(observation, executed_actions=executed, trailing=trailing)
        except (ValueError, RuntimeError) as exc:
            raise ProtocolError("bad_request", str(exc)) from None
        out = jsonable(record.to_dict())
        if self.planner.config.train_predictor and record.train_loss is None:
            # a deferred update: the predictor trains later; its loss follows in a later reply
            out["training"] = "background"
        return out

    def trained(self, wait: bool) -> list[dict[str, Any]]:
        """The training results of audited steps not reported yet, for the steps whose
        background training has finished (all of them with `wait`): step, train_loss and
        predictor_train seconds. Each is reported once; an episode's start drops the rest."""
        return [
            jsonable(
                {
                    "step": r.step,
                    "train_loss": r.train_loss,
                    "predictor_train": r.timings.get("predictor_train"),
                }
            )
            for r in self.planner.trained(wait)  # wait: the episode's end, as the client sees it
        ]

    def summary(self, decision: Decision, options: tuple[bool, bool]) -> dict[str, Any]:
        """How the chunk was chosen, and the candidates' actions and scores or their latents
        where `options` ask for them (the candidates checked finite, in robot units)."""
        rec = decision.record
        out: dict[str, Any] = {
            "chosen": rec.chosen,
            "step": rec.step,
            "phase": rec.phase,
            "lam": rec.lam,
        }
        want_candidates, want_latents = options
        if want_candidates:
            out["scores"] = jsonable(rec.scores)
            out["candidates"] = _finite(
                self.to_robot(decision.candidates.actions.detach().to(torch.float32).numpy()),
                "candidate actions",
            )
        if want_latents:
            out["latents"] = decision.candidates.video.detach().to(torch.float32).numpy()
        return out

    # -- state ----------------------------------------------------------------------------------
    def status(self, task: str) -> dict[str, Any]:
        """The stored online state of `task` and this session's position in its episode."""
        store = self.planner.store
        known = task in store.tasks() or (store.directory is not None and store.path(task).exists())
        if not known:  # never create state for a task nobody has run
            raise ProtocolError("bad_request", f"no state for task {brief(task)} yet")
        state = store.get(task)
        with state.lock:  # not halfway through a training in the background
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
