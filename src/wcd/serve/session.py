"""One client's planner session: decoded messages in, reply maps out (no sockets here).

Two dialects share one session, told apart per message:

- **wcd**: a map with a ``type`` field, one of ``reset``, ``infer``, ``feedback``, ``metadata``,
  ``status``. Replies carry the same ``type`` (``error`` on failure).
- **lingbot** (LingBot-VA's RoboTwin/LIBERO clients, openpi-style): no ``type``; a map with
  ``reset: True`` and a ``prompt`` resets; ``compute_kv_cache: True`` with ``obs`` (the key-frame
  observation maps) and ``state`` (the executed action array) is the feedback; anything else is
  an infer whose reply is ``{"action": [A, F, N]}`` (action channels, latent frames, actions per
  latent frame). An infer with openpi's flat keys (``observation/image``,
  ``observation/state``) gets openpi's reply, ``{"actions": [L, A]}``.

Every failure is a `ProtocolError` with a stable ``code``; the session validates a message fully
before it touches the planner, so a refused message changes nothing: not the episode, not the
task's predictor or buffer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from wcd.base.jsonable import jsonable
from wcd.planner import Planner, PlannerConfig
from wcd.wam.protocol import (
    Observation,
    ObservationComposer,
    RobotActionTransform,
    WorldActionModel,
)

PROTOCOL_VERSION = 1

ERROR_CODES = (
    "malformed_message",
    "payload_too_large",
    "unknown_message",
    "bad_request",
    "bad_observation",
    "out_of_order",
    "internal_error",
)
"""Every ``error.code`` a reply can carry."""


class ProtocolError(Exception):
    """A refused request: `code` is one of ERROR_CODES, the text names the problem."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


@dataclass(frozen=True)
class SessionConfig:
    """How a session reads observations and what its replies carry."""

    image_keys: tuple[str, ...] = ("image",)
    """Observation keys of the camera images; several are concatenated along the width (after
    the aliases below are tried for the first one)."""
    state_key: str = "state"
    """Observation key of the proprioception."""
    default_task: str | None = None
    """Task of an episode started implicitly by an infer before any reset (openpi clients never
    send one); None: a reset is required."""
    lingbot_first_frame_pad: bool = True
    """LingBot-VA's clients skip the first latent frame of the first chunk (it stands for the
    initial observation there): prepend a zero frame to the first `action` reply so that the
    whole chosen chunk is executed. Never for a backbone whose first chunk already holds the
    observation (`WAMSpec.first_chunk_holds_observation`)."""
    return_candidates: bool = False
    """Attach every candidate's actions and scores to each infer reply by default."""
    return_latents: bool = False
    """Attach every candidate's imagined latents to each infer reply by default."""


# alternative names for the image and state keys used by openpi and LingBot-VA clients
IMAGE_ALIASES = ("observation/image", "observation.images.cam_high", "observation.image")
STATE_ALIASES = ("observation/state", "observation.state")


def _identity(actions: np.ndarray) -> np.ndarray:
    return actions


def _is_true(value: Any) -> bool:
    return value is True or (
        isinstance(value, int | np.integer) and not isinstance(value, bool) and value == 1
    )


class Session:
    """The planner session of one connection over a shared backbone and task-state store.

    Args:
        model: the backbone (shared by all sessions; only read).
        planner_config: how the planner chooses.
        store: the shared per-task state store.
        config: observation keys and reply options.
    """

    def __init__(
        self,
        model: WorldActionModel,
        planner_config: PlannerConfig,
        store: Any,
        config: SessionConfig | None = None,
    ) -> None:
        self.model = model
        self.config = config or SessionConfig()
        self.planner = Planner(model, planner_config, store=store)
        spec = model.spec
        self.spec = spec
        self.frame_dtype: np.dtype = spec.frame_numpy_dtype
        """The dtype observation images must have (the backbone's `spec.frame_dtype`)."""
        self.frames_per_latent = int(spec.frames_per_latent)
        """Real frames per imagined latent frame that the backbone encodes together."""
        # the backbone's own action units at the boundary (e.g. LingBot-VA's quantile scaling);
        # without the declared transform actions cross unchanged
        self._to_robot: Callable[[np.ndarray], np.ndarray] = _identity
        self._from_robot: Callable[[np.ndarray], np.ndarray] = _identity
        if isinstance(model, RobotActionTransform):
            self._to_robot, self._from_robot = model.to_robot_actions, model.from_robot_actions
        # a backbone that composes its frame from several cameras names them (LingBot-VA)
        self._composer: ObservationComposer | None = None
        self._cameras: tuple[str, ...] = ()
        if isinstance(model, ObservationComposer):
            self._composer = model
            self._cameras = tuple(model.observation_keys)
        self.task: str | None = None
        self.seed: int | None = None
        self.step = 0
        self.pending = False
        self._pad_next = False
        self._padded_pending = False
        self.episodes = 0

    # -- metadata -------------------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        spec, cfg = self.spec, self.planner.config
        obs: dict[str, Any] = {
            key: {"shape": list(spec.frame_shape), "dtype": self.frame_dtype.str}
            for key in self.config.image_keys
        }
        if self._cameras:  # any size: the backbone resizes each camera itself
            obs = {key: {"shape": [-1, -1, 3], "dtype": "|u1"} for key in self._cameras}
        if spec.state_dim:
            obs[self.config.state_key] = {"shape": [spec.state_dim], "dtype": "<f4"}
        return {
            "server": "wcd",
            "protocol": PROTOCOL_VERSION,
            "backbone": spec.name,
            "chunk_length": spec.chunk_length,
            "action_dim": spec.action_shape[1],
            "frames_per_chunk": spec.frames_per_chunk,
            "latent_shape": list(spec.latent_shape),
            "observation": obs,
            "n_candidates": cfg.n_candidates,
            "selector": cfg.selector,
            "messages": ["reset", "infer", "feedback", "metadata", "status"],
            "dialects": ["wcd", "lingbot"],
            "frames_per_latent": self.frames_per_latent,
        }

    # -- dispatch -------------------------------------------------------------------------------
    def handle(self, msg: Any) -> dict[str, Any]:
        """Answer one decoded message (raises ProtocolError on a refused one)."""
        if not isinstance(msg, dict):
            raise ProtocolError("bad_request", f"a message must be a map, got {type(msg).__name__}")
        if any(not isinstance(k, str) for k in msg):
            raise ProtocolError("bad_request", "message keys must be strings")
        if "type" in msg:
            kind = msg["type"]
            handler = (
                {
                    "reset": self._reset,
                    "infer": self._infer,
                    "feedback": self._feedback,
                    "metadata": lambda m: {"type": "metadata", **self.metadata()},
                    "status": self._status,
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
        return self._lingbot(msg)

    # -- wcd dialect ------------------------------------------------------------------------------
    def _reset(self, msg: dict[str, Any]) -> dict[str, Any]:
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
        self._start(task, None if seed is None else int(seed))
        state = self.planner.state
        assert state is not None
        return {
            "type": "reset",
            "task": task,
            "seed": self.seed,
            "episode": state.episodes,
            "buffer": len(state.buffer),
            "warm": state.warm,
        }

    def _start(self, task: str, seed: int | None) -> None:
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
        self._pad_next = self._padded_pending = False  # a LingBot-VA reset turns padding on
        self.seed = self.planner._episode_seed
        self.episodes += 1

    def _ensure_episode(self) -> None:
        if self.task is None:
            if self.config.default_task is None:
                raise ProtocolError("out_of_order", "reset (with a task) before the first infer")
            self._start(self.config.default_task, None)

    def _infer(self, msg: dict[str, Any]) -> dict[str, Any]:
        self._ensure_episode()
        if self.pending:
            raise ProtocolError(
                "out_of_order",
                "send the feedback of the previous chunk (its key frames) before the next infer",
            )
        # later frames arrive through feedback; an observation on a later infer is ignored
        observation = (
            self._observation(msg.get("observation"), first=True) if self.step == 0 else None
        )
        decision = self._act(observation, msg)
        actions = self._to_robot(decision.actions)
        reply = {"type": "infer", "actions": actions, **self._summary(decision, msg)}
        return reply

    def _feedback(self, msg: dict[str, Any]) -> dict[str, Any]:
        if not self.pending:
            raise ProtocolError("out_of_order", "feedback needs an infer first (nothing to audit)")
        observation = self._observation(msg.get("observation"), first=False)
        executed = msg.get("executed_actions")
        if executed is not None:
            executed = self._actions(executed, "executed_actions")
        record = self._observe(observation, executed)
        return {"type": "feedback", "record": record}

    def _status(self, msg: dict[str, Any]) -> dict[str, Any]:
        task = msg.get("task", self.task)
        if not isinstance(task, str):
            raise ProtocolError("bad_request", "status needs a 'task' (or a reset first)")
        store = self.planner.store
        known = task in store.tasks() or (store.directory is not None and store.path(task).exists())
        if not known:  # never create state for a task nobody has run
            raise ProtocolError("bad_request", f"no state for task {task!r} yet")
        state = store.get(task)
        weights = torch.cat([p.detach().flatten() for p in state.predictor.model.parameters()])
        return {
            "type": "status",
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

    # -- lingbot dialect --------------------------------------------------------------------------
    def _lingbot(self, msg: dict[str, Any]) -> dict[str, Any]:
        if _is_true(msg.get("reset")):
            task = msg.get("task", msg.get("prompt"))
            if not isinstance(task, str) or not task.strip():
                raise ProtocolError("bad_request", "reset needs a non-empty string 'prompt'")
            seed = msg.get("seed")
            if seed is not None and (
                not isinstance(seed, int) or isinstance(seed, bool) or seed < 0
            ):
                raise ProtocolError(
                    "bad_request", f"seed must be a non-negative integer, got {seed!r}"
                )
            self._start(task, seed)
            self._pad_next = (
                self.config.lingbot_first_frame_pad and not self.spec.first_chunk_holds_observation
            )
            return {}
        if _is_true(msg.get("compute_kv_cache")):
            if not self.pending:
                raise ProtocolError(
                    "out_of_order", "compute_kv_cache needs an infer first (nothing to audit)"
                )
            frames = msg.get("obs")
            if isinstance(frames, dict):
                frames = [frames]
            if not isinstance(frames, list) or not frames:
                raise ProtocolError(
                    "bad_observation",
                    "compute_kv_cache needs 'obs', a non-empty list of key frames",
                )
            key_frames = self._key_frames(self._stack(frames))
            executed = None
            if msg.get("state") is not None:
                executed = self._lingbot_actions(msg["state"])
            record = self._observe(key_frames, executed)
            return {"record": record}
        flat = [k for k in msg if k.startswith("observation")]
        if not (set(msg) & {"obs"}) and not flat:
            raise ProtocolError(
                "unknown_message",
                "unknown message: expected 'type' (wcd), 'reset', 'compute_kv_cache' or an "
                f"observation ('obs'); got keys {sorted(msg)[:8]}",
            )
        # other fields (guidance scales, save_visualization, ...) are ignored, as LingBot-VA's own
        # server ignores them, so that newer clients keep working
        self._ensure_episode()
        observation = None
        if self.step == 0:
            source = msg["obs"] if "obs" in msg else {k: msg[k] for k in flat}
            if isinstance(source, list):
                source = source[-1] if source else None
            observation = self._observation(source, first=True)
        decision = self._act(observation, msg)
        if "obs" not in msg:  # openpi's flat keys: openpi's reply, the chunk as actions [L, A]
            self._padded_pending = False
            actions = np.ascontiguousarray(self._to_robot(decision.actions), dtype=np.float32)
            return {"actions": actions, **self._summary(decision, msg)}
        spec = self.spec
        k = spec.frames_per_chunk
        per = spec.chunk_length // k
        # [L, A] -> [A, F, N]: LingBot-VA's action layout (channels, latent frames, per frame)
        action = self._to_robot(decision.actions).reshape(k, per, -1).transpose(2, 0, 1)
        self._padded_pending = self._pad_next
        if self._pad_next:
            action = np.concatenate([np.zeros_like(action[:, :1]), action], axis=1)
            self._pad_next = False
        return {
            "action": np.ascontiguousarray(action, dtype=np.float32),
            **self._summary(decision, msg),
        }

    def _lingbot_actions(self, state: Any) -> np.ndarray:
        """The executed action array [A, F, N] (as replied) -> [L', A]."""
        arr = self._array(state, "state", float_only=True)
        spec = self.spec
        a = spec.action_shape[1]
        if arr.ndim != 3 or arr.shape[0] != a:
            raise ProtocolError(
                "bad_request",
                f"'state' must be the action array [{a}, F, N], got {list(arr.shape)}",
            )
        if self._padded_pending and arr.shape[1] == spec.frames_per_chunk + 1:
            arr = arr[:, 1:]  # the zero frame we put in front of the first chunk
        flat = arr.transpose(1, 2, 0).reshape(-1, a)
        return self._actions(flat, "state")

    def _key_frames(self, observation: Observation) -> Observation:
        """LingBot-VA clients send several frames per latent frame (its VAE compresses 4 frames
        into one); keep the last frame of each latent frame's group."""
        frames = np.asarray(observation.frames)
        t, k = frames.shape[0], self.spec.frames_per_chunk
        if t <= k or self.frames_per_latent > 1:  # the backbone encodes the groups itself
            return observation
        group = t // k
        idx = [group * (i + 1) - 1 for i in range(k)]
        state = None if observation.state is None else np.asarray(observation.state)[idx]
        return Observation(frames=frames[idx], state=state)

    # -- shared pieces ----------------------------------------------------------------------------
    def _act(self, observation: Observation | None, msg: dict[str, Any]) -> Any:
        self._ensure_episode()
        if self.pending:
            raise ProtocolError(
                "out_of_order",
                "send the feedback of the previous chunk (its key frames) before the next infer",
            )
        if self.step == 0 and observation is None:
            raise ProtocolError(
                "bad_observation", "the first infer of an episode needs an observation"
            )
        try:
            decision = self.planner.act(observation)
        except (ValueError, RuntimeError) as exc:
            raise ProtocolError("bad_request", str(exc)) from None
        self.pending = True
        self._last = decision
        return decision

    def _observe(self, observation: Observation, executed: np.ndarray | None) -> dict[str, Any]:
        try:
            record = self.planner.observe(observation, executed_actions=executed)
        except (ValueError, RuntimeError) as exc:
            raise ProtocolError("bad_request", str(exc)) from None
        self.pending = False
        self.step += 1
        return jsonable(record.to_dict())

    def _summary(self, decision: Any, msg: dict[str, Any]) -> dict[str, Any]:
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
            out["candidates"] = self._to_robot(
                decision.candidates.actions.detach().to(torch.float32).numpy()
            )
        if want_l is True:
            out["latents"] = decision.candidates.video.detach().to(torch.float32).numpy()
        return out

    def _array(self, value: Any, name: str, float_only: bool = False) -> np.ndarray:
        if isinstance(value, list):
            try:
                value = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError):
                raise ProtocolError("bad_request", f"'{name}' must be a numeric array") from None
        if not isinstance(value, np.ndarray):
            raise ProtocolError(
                "bad_request", f"'{name}' must be an array, got {type(value).__name__}"
            )
        if value.dtype.kind not in "biuf":
            raise ProtocolError("bad_request", f"'{name}' must be numeric, got dtype {value.dtype}")
        if (float_only or value.dtype.kind == "f") and not np.isfinite(
            value.astype(np.float64)
        ).all():
            raise ProtocolError("bad_request", f"'{name}' contains NaN or inf")
        return value

    def _actions(self, value: Any, name: str) -> np.ndarray:
        arr = self._array(value, name, float_only=True).astype(np.float32)
        length, a = self.spec.action_shape
        if arr.ndim != 2 or arr.shape[1] != a or not 1 <= arr.shape[0] <= length:
            raise ProtocolError(
                "bad_request",
                f"'{name}' must be [L', {a}] with 1 <= L' <= {length}, got {list(arr.shape)}",
            )
        return np.asarray(self._from_robot(arr), dtype=np.float32)

    def _stack(self, frames: list[Any]) -> Observation:
        """A list of per-frame observation maps -> one Observation [T, ...]."""
        parts = [self._observation(f, first=False, single=True) for f in frames]
        images = np.concatenate([np.asarray(p.frames) for p in parts])
        states = None
        if all(p.state is not None for p in parts):
            states = np.concatenate([np.asarray(p.state) for p in parts])
        return Observation(frames=images, state=states)

    def _image(self, obs: dict[str, Any], key: str, aliases: tuple[str, ...]) -> Any:
        for name in (key, *aliases):
            if name in obs:
                return obs[name]
        raise ProtocolError("bad_observation", f"the observation has no image under {key!r}")

    def _composed(self, obs: dict[str, Any]) -> np.ndarray:
        """Frames [T, *frame_shape] from a backbone's own cameras (any size, uint8 [H, W, 3] or
        [T, H, W, 3] each), composed by the backbone (e.g. LingBot-VA's RoboTwin layout)."""
        composer = self._composer
        assert composer is not None  # only called when the backbone declares its cameras
        images = {}
        for key in self._cameras:
            img = obs.get(key)
            if not isinstance(img, np.ndarray) or img.dtype != np.uint8:
                got = type(img).__name__ if not isinstance(img, np.ndarray) else img.dtype
                raise ProtocolError(
                    "bad_observation", f"camera {key!r} must be a uint8 array, got {got}"
                )
            if img.ndim == 3:
                img = img[None]
            if img.ndim != 4 or img.shape[-1] != 3 or min(img.shape) < 1:
                raise ProtocolError(
                    "bad_observation", f"camera {key!r} must be [H, W, 3] or [T, H, W, 3]"
                )
            images[key] = img
        t = {img.shape[0] for img in images.values()}
        if len(t) != 1:
            raise ProtocolError("bad_observation", "the cameras hold different numbers of frames")
        try:
            return np.stack(
                [
                    composer.compose_observation({k: v[i] for k, v in images.items()})
                    for i in range(t.pop())
                ]
            )
        except ValueError as exc:
            raise ProtocolError("bad_observation", str(exc)) from None

    def _observation(self, obs: Any, first: bool, single: bool = False) -> Observation:
        """Validate an observation map (frames [H, W, 3] or [T, H, W, 3], state [S] or [T, S])."""
        if not isinstance(obs, dict):
            raise ProtocolError(
                "bad_observation",
                "an observation must be a map with the image under "
                f"{self.config.image_keys[0]!r}, got {type(obs).__name__}",
            )
        shape = tuple(self.spec.frame_shape)
        keys = self.config.image_keys
        if self._cameras:
            frames = self._composed(obs)
            keys = ()
        images = []
        for i, key in enumerate(keys):
            img = self._image(obs, key, IMAGE_ALIASES if i == 0 else ())
            if not isinstance(img, np.ndarray):
                raise ProtocolError(
                    "bad_observation", f"image {key!r} must be an array, got {type(img).__name__}"
                )
            if img.dtype != self.frame_dtype:
                raise ProtocolError(
                    "bad_observation",
                    f"image {key!r} must have dtype {self.frame_dtype}, got {img.dtype}",
                )
            if img.ndim == len(shape):
                img = img[None]
            images.append(img)
        if images:
            frames = images[0] if len(images) == 1 else np.concatenate(images, axis=2)
        if frames.ndim != len(shape) + 1 or tuple(frames.shape[1:]) != shape or frames.shape[0] < 1:
            raise ProtocolError(
                "bad_observation",
                f"image must be [{', '.join(map(str, shape))}] or [T, {', '.join(map(str, shape))}], "
                f"got {list(frames.shape)}",
            )
        if single and frames.shape[0] != 1:
            raise ProtocolError("bad_observation", "each key-frame map holds one frame")
        if frames.dtype.kind == "f" and not np.isfinite(frames).all():
            raise ProtocolError("bad_observation", "image contains NaN or inf")
        k = self.spec.frames_per_chunk * self.frames_per_latent
        if not first and not single and frames.shape[0] > k:
            raise ProtocolError(
                "bad_observation",
                f"feedback takes at most {k} key frames, got {frames.shape[0]}",
            )
        state = None
        raw = next((obs[n] for n in (self.config.state_key, *STATE_ALIASES) if n in obs), None)
        if self.spec.state_dim and raw is not None:
            try:
                st = self._array(raw, "state", float_only=True).astype(np.float32)
            except ProtocolError as exc:
                raise ProtocolError("bad_observation", exc.message) from None
            if st.ndim == 1:
                st = st[None]
            if st.shape != (frames.shape[0], self.spec.state_dim):
                raise ProtocolError(
                    "bad_observation",
                    f"state must be [{self.spec.state_dim}] or [T, {self.spec.state_dim}] for "
                    f"{frames.shape[0]} frame(s), got {list(st.shape)}",
                )
            state = st
        # a writable copy: arrays decoded from the wire are read-only views of the frame
        return Observation(frames=np.array(frames, copy=True), state=state)
