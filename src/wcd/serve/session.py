"""One client's planner session: decoded messages in, reply maps out (no sockets here).

Three message formats share one session, told apart per message:

- **wcd** (`wcd.serve.dialect_wcd`): a map with a ``type`` field, one of ``reset``, ``infer``,
  ``feedback``, ``metadata``, ``status``. Replies carry the same ``type`` (``error`` on failure).
- **lingbot** (`wcd.serve.dialect_lingbot`; LingBot-VA's RoboTwin/LIBERO clients): no ``type``;
  a map with ``reset: True`` and a ``prompt`` resets; ``compute_kv_cache: True`` with ``obs``
  (the key-frame observation maps) and ``state`` (the executed action array) is the feedback; a
  map with ``obs`` is an infer whose reply is ``{"action": [A, F, N]}`` (action channels, latent
  frames, actions per latent frame).
- **openpi** (`wcd.serve.dialect_openpi`; openpi's `WebsocketClientPolicy`): a flat
  observation map (``observation/image``, ``observation/state``, or the announced ``image`` and
  ``state``) with an optional ``prompt`` (the task) gets openpi's reply, ``{"actions": [L, A]}``;
  the next observation is the feedback of that chunk, and ``{"reset": True}`` alone starts a new
  episode at the next one. Its refusals are text frames (`Session.text_errors`), which openpi's
  client raises.

Each dialect translates its messages into the calls of one `SessionCore` (reset, infer,
feedback over the planner); `InputReader` checks and converts the arrays they carry. Every
failure is a `ProtocolError` with a stable ``code``; the session validates a message fully
before it touches the planner, so a refused message changes nothing: not the episode, not the
task's predictor or buffer.
"""

from __future__ import annotations

from typing import Any

from wcd.online.store import TaskStateStore
from wcd.planner import PlannerConfig
from wcd.scores.demo_progress import ProgressHead
from wcd.serve.config import SessionConfig
from wcd.serve.core import SessionCore
from wcd.serve.dialect_lingbot import LingBotDialect
from wcd.serve.dialect_openpi import OpenPiDialect, observation_keys
from wcd.serve.dialect_wcd import WcdDialect
from wcd.serve.errors import ERROR_CODES, ProtocolError, brief
from wcd.serve.frames import FramePadding
from wcd.serve.inputs import InputReader
from wcd.wam.protocol import WorldActionModel

__all__ = ["ERROR_CODES", "PROTOCOL_VERSION", "ProtocolError", "Session", "SessionConfig"]

PROTOCOL_VERSION = 1


class Session:
    """The planner session of one connection over a shared backbone and task-state store.

    Args:
        model: the backbone (shared by all sessions; only read).
        planner_config: how the planner chooses.
        store: the shared per-task state store.
        config: observation keys and reply options.
        progress_head: the demonstration-progress head (default: `planner_config`'s file).
    """

    def __init__(
        self,
        model: WorldActionModel,
        planner_config: PlannerConfig,
        store: TaskStateStore,
        config: SessionConfig | None = None,
        progress_head: ProgressHead | None = None,
    ) -> None:
        self.model = model
        self.config = config or SessionConfig()
        self.core = SessionCore(model, planner_config, store, self.config, progress_head)
        self.planner = self.core.planner
        self.spec = model.spec
        self.inputs = InputReader(model, self.config, self.core.from_robot)
        padding = FramePadding()
        self.core.on_start(padding.clear)  # every episode starts unpadded; a LingBot-VA reset pads
        self.wcd = WcdDialect(self.core, self.inputs, self.metadata)
        self.lingbot = LingBotDialect(self.core, self.inputs, padding)
        self.openpi = OpenPiDialect(self.core, self.inputs, padding)
        self.first_dialect: str | None = None
        """"openpi" or "other": the dialect of the connection's first message (`text_errors`)."""
        # the backbone's declared capabilities as the session applies them (robot action units,
        # composed cameras), for checks against the backbone's own methods
        self._to_robot = self.core.to_robot
        self._from_robot = self.core.from_robot
        self._composed = self.inputs.composed

    @property
    def task(self) -> str | None:
        """The task of the running episode (None before the first one)."""
        return self.core.task

    def metadata(self) -> dict[str, Any]:
        """What the server announces on connect: the backbone, the observation it reads, the
        planner's settings and the messages it answers."""
        spec, cfg, inputs = self.spec, self.planner.config, self.inputs
        # each image key's own shape: with several keys, the frame's width split among them
        obs: dict[str, Any] = {
            key: {"shape": list(shape), "dtype": inputs.frame_dtype.str}
            for key, shape in inputs.image_shapes.items()
        }
        if inputs.cameras:  # any size: the backbone resizes each camera itself
            obs = {key: {"shape": [-1, -1, 3], "dtype": "|u1"} for key in inputs.cameras}
        if spec.state_dim:
            obs[self.config.state_key] = {"shape": [spec.state_dim], "dtype": "<f4"}
        return {
            "server": "wcd",
            "protocol": PROTOCOL_VERSION,
            "backbone": spec.name,
            "chunk_length": spec.chunk_length,
            "action_dim": spec.action_shape[1],
            # every action sent lies in [-action_limit, action_limit] (None: no clipping)
            "action_limit": self.config.action_limit,
            "frames_per_chunk": spec.frames_per_chunk,
            "latent_shape": list(spec.latent_shape),
            # the camera its frames came from (None: unknown), so a client can render that view
            "camera": spec.camera,
            # how its frames were rendered beside the camera (wcd.base.rendering; {}: defaults)
            "rendering": dict(spec.rendering),
            "observation": obs,
            "n_candidates": cfg.n_candidates,
            "selector": cfg.selector,
            "messages": ["reset", "infer", "feedback", "metadata", "status"],
            "dialects": ["wcd", "lingbot", "openpi"],
            "frames_per_latent": inputs.frames_per_latent,
            # what openpi's client sends: the observation's keys flat in the map, the task as
            # its prompt; the next observation is the chunk's feedback, so a loop must execute
            # the whole chunk (action_horizon = chunk_length) before it asks again
            "openpi": {
                "observation": sorted(obs),
                "prompt": "the task; a new prompt starts a new episode",
                "reset": "{'reset': True} alone, or in an observation: a new episode",
                "action_horizon": spec.chunk_length,
                "default_task": self.config.default_task,
            },
        }

    def handle(self, msg: Any) -> dict[str, Any]:
        """Answer one decoded message (raises ProtocolError on a refused one)."""
        if not isinstance(msg, dict):
            raise ProtocolError("bad_request", f"a message must be a map, got {type(msg).__name__}")
        if any(not isinstance(k, str) for k in msg):
            raise ProtocolError("bad_request", "message keys must be strings")
        if "type" in msg:
            return self.wcd.handle(msg)
        # openpi's before LingBot-VA's: an openpi observation may carry "reset", and a bare
        # reset (no prompt) is openpi's; LingBot-VA's messages hold "obs" or a prompt instead
        if self.openpi.accepts_reset(msg):
            return self.openpi.reset(msg)
        if self.openpi.accepts(msg):
            return self.openpi.handle(msg)
        if self.lingbot.accepts(msg):
            return self.lingbot.handle(msg)
        raise ProtocolError(
            "unknown_message",
            "unknown message: expected 'type' (wcd), 'reset', 'compute_kv_cache', an observation "
            f"('obs') or openpi's flat observation keys ({', '.join(self.openpi.image_keys)}, "
            "'observation/image'); got keys "
            f"[{', '.join(brief(k, 40) for k in sorted(msg)[:8])}]",
        )

    def _openpi_form(self, msg: dict[str, Any]) -> bool:
        """Whether `msg` has openpi's form; one with a flag of the wrong type (``reset: 1``,
        refused by `handle`) by its keys alone: flat observation keys and no ``obs``."""
        try:
            return self.openpi.accepts_reset(msg) or self.openpi.accepts(msg)
        except ProtocolError:
            return "obs" not in msg and bool(observation_keys(msg))

    def text_errors(self, msg: Any) -> bool:
        """Whether a refusal of `msg` is sent as a text frame, as openpi's server sends its
        failures: openpi's client raises on a text reply, where a map would reach its caller as
        a result without ``actions``.

        Text for openpi's messages on a connection whose first message was openpi's: a client
        that began in another dialect (wcd, LingBot-VA) reads maps only, whatever it sends.
        The server asks this of every decoded message, so the first one fixes the dialect."""
        openpi = (
            isinstance(msg, dict)
            and "type" not in msg
            and all(isinstance(k, str) for k in msg)
            and self._openpi_form(msg)
        )
        if self.first_dialect is None and isinstance(msg, dict):
            self.first_dialect = "openpi" if openpi else "other"
        return openpi and self.first_dialect == "openpi"
