"""openpi's messages (its `WebsocketClientPolicy`): flat observation maps, one per infer.

    {"observation/image": [H, W, 3], "observation/state": [S]?, "prompt": str?,
     "reset": bool?, "seed": int?}                            -> {"actions": [L, A], summary,
                                                                  "record"?}
    {"reset": True}                                           -> {}

openpi's clients send nothing but observations: no reset (their ``reset()`` sends nothing) and
no feedback. The dialect therefore reads the episode and the audit from the observations:

- **The prompt is the task.** An observation whose ``prompt`` differs from the running
  episode's task starts a new episode of it, with this observation as its first. Without a
  prompt the running episode goes on, or the session's default task
  (`SessionConfig.default_task`) starts one.
- **A new episode of the same prompt** needs a signal: ``"reset": True`` in the observation
  (this observation is the new episode's first), or the message ``{"reset": True}`` alone (the
  next observation is). openpi's runtime can send either through ``policy.infer``.
- **The next observation is the feedback of the chunk just returned.** openpi's loop executes
  the chunk and then asks again with the frame it sees, so that frame is the chunk's last key
  frame and the executed actions are the whole chunk. The key frames before it were never
  delivered and are masked in the audit (`Planner.observe(trailing=True)`), as the frames
  after an early end are: with one frame per infer the audit compares only the imagined last
  key frame with the real one. An observation of T frames ([T, H, W, 3]) holds the chunk's last
  T key frames. The reply then carries the audited step's ``record``.

Every map with a key that starts with ``observation`` is openpi's, and so is a map with one
of the image keys the metadata announces (``image``) and neither ``obs`` nor ``type``: the
image and state are read as `wcd.serve.inputs` reads them (its aliases included). Other fields
are ignored, as openpi's own server ignores them. A refused openpi message is answered the way
openpi's server answers a failure, with a text frame, which openpi's client raises as a
`RuntimeError` (`Session.text_errors`); the connection stays open.
"""

from __future__ import annotations

from typing import Any

from wcd.serve.core import SessionCore
from wcd.serve.errors import ProtocolError
from wcd.serve.frames import FramePadding
from wcd.serve.inputs import InputReader, parse_flag, parse_seed
from wcd.wam.protocol import Observation

# the fields of an openpi message that are not observation keys and not ignored
CONTROL_FIELDS = ("prompt", "reset", "seed")


def observation_keys(msg: dict[str, Any]) -> list[str]:
    """The flat observation keys of `msg`, in message order."""
    return [k for k in msg if k.startswith("observation")]


class OpenPiDialect:
    """Translates openpi's observations into calls of the session core.

    Args:
        core: the session's episode and planner.
        inputs: the reader of observations.
        padding: LingBot-VA's zero-frame state: an openpi reply carries no zero frame, so the
            feedback of its chunk must not strip one.
    """

    def __init__(self, core: SessionCore, inputs: InputReader, padding: FramePadding) -> None:
        self.core = core
        self.inputs = inputs
        self.padding = padding
        self.restart = False
        """A ``{"reset": True}`` came: the next observation starts a new episode."""
        self.restart_seed: int | None = None
        """The seed that reset carried: the next episode's, unless its first observation
        names one."""
        # the image keys a client may send flat: the configured ones or the backbone's cameras
        self.image_keys: tuple[str, ...] = inputs.cameras or tuple(inputs.image_shapes)

    def accepts(self, msg: dict[str, Any]) -> bool:
        """Whether `msg` is one of openpi's observations (not LingBot-VA's ``obs`` message)."""
        if "obs" in msg or parse_flag(msg, "compute_kv_cache"):
            return False
        return bool(observation_keys(msg)) or any(k in msg for k in self.image_keys)

    @staticmethod
    def accepts_reset(msg: dict[str, Any]) -> bool:
        """Whether `msg` is the bare ``{"reset": True}`` (no prompt: LingBot-VA's reset has one)."""
        return parse_flag(msg, "reset") and not any(
            k in msg for k in ("prompt", "task", "obs", "compute_kv_cache")
        )

    def reset(self, msg: dict[str, Any]) -> dict[str, Any]:
        """Mark the next observation as a new episode's first (nothing else changes yet); a
        seed it carries is that episode's."""
        self.restart_seed = parse_seed(msg.get("seed"))
        self.restart = True
        return {}

    def handle(self, msg: dict[str, Any]) -> dict[str, Any]:
        """Answer an observation: the chunk as ``actions`` [L, A], and the audit of the chunk
        before it where this observation was its feedback."""
        core = self.core
        prompt = msg.get("prompt")
        if prompt is not None and (not isinstance(prompt, str) or not prompt.strip()):
            raise ProtocolError("bad_request", "'prompt' must be a non-empty string")
        seed = parse_seed(msg.get("seed"))
        task = prompt if prompt is not None else core.task or core.config.default_task
        if task is None:
            raise ProtocolError(
                "out_of_order",
                "the first observation needs a 'prompt' (the task), or the server a default "
                "task (--server.session.default_task)",
            )
        options = core.reply_options(msg)
        source = {k: v for k, v in msg.items() if k not in CONTROL_FIELDS}
        new_episode = (
            self.restart or parse_flag(msg, "reset") or core.task is None or task != core.task
        )
        if new_episode:
            # the whole message is checked before the running episode is given up
            observation = self.inputs.observation(source, first=True)
            restart_seed = self.restart_seed if self.restart else None
            core.start(task, seed if seed is not None else restart_seed)
            self.restart, self.restart_seed = False, None
            return self._decide(observation, options)
        if seed is not None and seed != core.seed:
            raise ProtocolError(
                "bad_request",
                f"a seed takes effect when an episode starts; this episode runs seed {core.seed} "
                "(send reset: true, or the seed with the episode's first observation)",
            )
        if core.pending:  # this observation is the feedback of the chunk just returned
            seen = self.inputs.observation(source, first=False)
            record = core.observe(seen, None, trailing=True)
            return {**self._decide(None, options), "record": record}
        # the first infer after another dialect's reset reads the observation; a later one
        # without a pending chunk (its feedback came another way) has nothing to audit
        first = self.inputs.observation(source, first=True) if core.first_step else None
        return self._decide(first, options)

    def _decide(
        self, observation: Observation | None, options: tuple[bool, bool]
    ) -> dict[str, Any]:
        actions, summary = self.core.decide(observation, options)
        self.padding.pending = False
        return {"actions": actions, **summary}
