"""LingBot-VA's messages (its RoboTwin and LIBERO clients): maps without a ``type`` field.

    {"reset": True, "prompt": str, "seed": int?}             -> {}
    {"obs": [{...}, ...] or {...}, ...}                      -> {"action": [A, F, N], summary}
    {"compute_kv_cache": True, "obs": [{...}, ...],
     "state": [A, F, N]?}                                    -> {"record": ...}

``action`` is the chunk in LingBot-VA's layout: action channels, latent frames, actions per
latent frame. Its clients skip the first latent frame of the first chunk (it stands for the
initial observation in LingBot-VA), so the first reply of an episode gets a zero frame in front
(`SessionConfig.lingbot_first_frame_pad`), and the executed actions sent back with it lose it
again. ``compute_kv_cache`` carries the key frames the chunk produced and the executed actions
(as ``state``). Other fields (guidance scales, save_visualization, ...) are ignored, as
LingBot-VA's own server ignores them, so that newer clients keep working.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from wcd.serve.core import SessionCore
from wcd.serve.errors import ProtocolError
from wcd.serve.frames import FramePadding
from wcd.serve.inputs import InputReader, as_array, parse_flag, parse_seed, parse_task
from wcd.wam.protocol import Observation
from wcd_client.keyframes import key_frame_indices, lingbot_capture_every

CAPTURES_PER_LATENT = 4
"""Key frames LingBot-VA's clients capture per latent frame (one every N_per / 4 actions, as its
VAE compresses 4 frames into each latent frame)."""


class LingBotDialect:
    """Translates LingBot-VA's messages into calls of the session core.

    Args:
        core: the session's episode and planner.
        inputs: the reader of observations and executed actions.
        padding: the zero-frame state, shared with the openpi dialect (whose replies never
            carry one) and cleared by the core at every episode start.
    """

    def __init__(self, core: SessionCore, inputs: InputReader, padding: FramePadding) -> None:
        self.core = core
        self.inputs = inputs
        self.padding = padding
        # a backbone whose first chunk already holds the observation has nothing to skip
        self.pad_first = (
            core.config.lingbot_first_frame_pad and not core.spec.first_chunk_holds_observation
        )
        # the clients capture CAPTURES_PER_LATENT frames per latent frame whatever the backbone
        # encodes; a list longer than a chunk's worth is refused before any frame is read
        self.max_key_frames = core.spec.frames_per_chunk * max(
            CAPTURES_PER_LATENT, inputs.frames_per_latent
        )

    @staticmethod
    def accepts(msg: dict[str, Any]) -> bool:
        """Whether `msg` is one of LingBot-VA's messages."""
        # a flag of the wrong type is refused here, not read as another message
        return parse_flag(msg, "reset") or parse_flag(msg, "compute_kv_cache") or "obs" in msg

    def handle(self, msg: dict[str, Any]) -> dict[str, Any]:
        """Answer a map that `accepts` took."""
        if parse_flag(msg, "reset"):
            return self.reset(msg)
        if parse_flag(msg, "compute_kv_cache"):
            return self.feedback(msg)
        return self.infer(msg)

    def reset(self, msg: dict[str, Any]) -> dict[str, Any]:
        task, seed = parse_task(msg), parse_seed(msg.get("seed"))
        self.core.start(task, seed)
        self.padding.next = self.pad_first
        return {}

    def infer(self, msg: dict[str, Any]) -> dict[str, Any]:
        core = self.core
        core.check_infer()
        options = core.reply_options(msg)
        observation = None
        if core.first_step:
            source = msg["obs"]
            if isinstance(source, list):
                source = source[-1] if source else None
            observation = self.inputs.observation(source, first=True)
        actions, summary = core.decide(observation, options)
        spec = core.spec
        k = spec.frames_per_chunk
        per = spec.chunk_length // k
        # [L, A] -> [A, F, N]: LingBot-VA's action layout (channels, latent frames, per frame)
        action = actions.reshape(k, per, -1).transpose(2, 0, 1)
        self.padding.pending = self.padding.next
        if self.padding.next:
            action = np.concatenate([np.zeros_like(action[:, :1]), action], axis=1)
            self.padding.next = False
        trained = self.core.trained(wait=False)
        return {
            "action": np.ascontiguousarray(action, dtype=np.float32),
            **summary,
            **({"trained": trained} if trained else {}),
        }

    def feedback(self, msg: dict[str, Any]) -> dict[str, Any]:
        if not self.core.pending:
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
        key_frames = self._key_frames(self.inputs.stack(frames, self.max_key_frames))
        executed = None
        if msg.get("state") is not None:
            executed = self._executed(msg["state"])
        return {"record": self.core.observe(key_frames, executed)}

    def _executed(self, state: Any) -> np.ndarray:
        """The executed action array [A, F, N] (as replied) -> [L', A]."""
        arr = as_array(state, "state")
        spec = self.core.spec
        a = spec.action_shape[1]
        if arr.ndim != 3 or arr.shape[0] != a:
            raise ProtocolError(
                "bad_request",
                f"'state' must be the action array [{a}, F, N], got {list(arr.shape)}",
            )
        if self.padding.pending and arr.shape[1] == spec.frames_per_chunk + 1:
            arr = arr[:, 1:]  # the zero frame we put in front of the first chunk
        flat = arr.transpose(1, 2, 0).reshape(-1, a)
        return self.inputs.actions(flat, "state")

    def _key_frames(self, observation: Observation) -> Observation:
        """LingBot-VA clients send several frames per latent frame (its VAE compresses 4 frames
        into one); keep the last frame of each latent frame's group.

        A group has the client's captures per latent frame (`lingbot_capture_every`), so a
        chunk cut short by the episode's end keeps the key frames it reached, as the episode
        loop does (`key_frame_indices`), and none of another latent frame's captures; more
        frames than that rate gives are a client's own even rate."""
        frames = np.asarray(observation.frames)
        spec = self.core.spec
        t, k = frames.shape[0], spec.frames_per_chunk
        if t <= k or self.inputs.frames_per_latent > 1:  # the backbone encodes the groups itself
            return observation
        per = spec.chunk_length // k
        captures = per // lingbot_capture_every(per)
        group = captures if t <= captures * k else t // k
        idx = key_frame_indices(t, group, k)
        state = None if observation.state is None else np.asarray(observation.state)[idx]
        return Observation(frames=frames[idx], state=state)
