"""Incoming arrays and observation maps, checked and converted before they reach the planner.

Every check raises a `ProtocolError` (``bad_request`` for action arrays, ``bad_observation`` for
observations), so a message is refused whole before anything in the session changes. Images must
have the backbone's frame shape and dtype (`WAMSpec.frame_shape`, `WAMSpec.frame_numpy_dtype`);
a backbone that composes its frame from several cameras (`ObservationComposer`) gets those
cameras, at any size, and composes each frame itself.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from wcd.serve.config import SessionConfig
from wcd.serve.errors import ProtocolError
from wcd.wam.protocol import Observation, ObservationComposer, WorldActionModel

# alternative names for the image and state keys used by openpi and LingBot-VA clients
IMAGE_ALIASES = ("observation/image", "observation.images.cam_high", "observation.image")
STATE_ALIASES = ("observation/state", "observation.state")


def as_array(value: Any, name: str, float_only: bool = False) -> np.ndarray:
    """A numeric array from a decoded field (an array or a nested list), free of NaN and inf
    where it holds floats (always checked with `float_only`)."""
    if isinstance(value, list):
        try:
            value = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ProtocolError("bad_request", f"'{name}' must be a numeric array") from None
    if not isinstance(value, np.ndarray):
        raise ProtocolError("bad_request", f"'{name}' must be an array, got {type(value).__name__}")
    if value.dtype.kind not in "biuf":
        raise ProtocolError("bad_request", f"'{name}' must be numeric, got dtype {value.dtype}")
    if (float_only or value.dtype.kind == "f") and not np.isfinite(value.astype(np.float64)).all():
        raise ProtocolError("bad_request", f"'{name}' contains NaN or inf")
    return value


class InputReader:
    """Reads the observations and executed actions of one session's backbone.

    Args:
        model: the backbone; its spec fixes frame shape, dtype and state size, and a declared
            `ObservationComposer` names the cameras to read instead of the image keys.
        config: the observation keys.
        from_robot: robot action units -> the backbone's own (identity without a declared
            `RobotActionTransform`).
    """

    def __init__(
        self,
        model: WorldActionModel,
        config: SessionConfig,
        from_robot: Callable[[np.ndarray], np.ndarray],
    ) -> None:
        self.spec = model.spec
        self.config = config
        self.from_robot = from_robot
        self.frame_dtype: np.dtype = self.spec.frame_numpy_dtype
        """The dtype observation images must have (the backbone's `spec.frame_dtype`)."""
        self.frames_per_latent = int(self.spec.frames_per_latent)
        """Real frames per imagined latent frame that the backbone encodes together."""
        self.composer: ObservationComposer | None = None
        self.cameras: tuple[str, ...] = ()
        if isinstance(model, ObservationComposer):
            self.composer = model
            self.cameras = tuple(model.observation_keys)

    # -- actions --------------------------------------------------------------------------------
    def actions(self, value: Any, name: str) -> np.ndarray:
        """Executed actions [L', A] in robot units -> float32 in the backbone's units."""
        arr = as_array(value, name, float_only=True).astype(np.float32)
        length, a = self.spec.action_shape
        if arr.ndim != 2 or arr.shape[1] != a or not 1 <= arr.shape[0] <= length:
            raise ProtocolError(
                "bad_request",
                f"'{name}' must be [L', {a}] with 1 <= L' <= {length}, got {list(arr.shape)}",
            )
        return np.asarray(self.from_robot(arr), dtype=np.float32)

    # -- observations ---------------------------------------------------------------------------
    def observation(self, obs: Any, first: bool, single: bool = False) -> Observation:
        """Validate an observation map (frames [H, W, 3] or [T, H, W, 3], state [S] or [T, S]).

        Args:
            obs: the decoded map.
            first: the episode's first observation (any number of frames); otherwise a
                feedback's key frames, at most K * frames_per_latent.
            single: one key frame of a list (exactly one frame).
        """
        if not isinstance(obs, dict):
            raise ProtocolError(
                "bad_observation",
                "an observation must be a map with the image under "
                f"{self.config.image_keys[0]!r}, got {type(obs).__name__}",
            )
        frames = self._frames(obs)
        shape = tuple(self.spec.frame_shape)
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
        state = self._state(obs, frames.shape[0])
        # a writable copy: arrays decoded from the wire are read-only views of the frame
        return Observation(frames=np.array(frames, copy=True), state=state)

    def stack(self, frames: list[Any]) -> Observation:
        """A list of per-frame observation maps -> one Observation [T, ...]."""
        parts = [self.observation(f, first=False, single=True) for f in frames]
        images = np.concatenate([np.asarray(p.frames) for p in parts])
        states = None
        if all(p.state is not None for p in parts):
            states = np.concatenate([np.asarray(p.state) for p in parts])
        return Observation(frames=images, state=states)

    def composed(self, obs: dict[str, Any]) -> np.ndarray:
        """Frames [T, *frame_shape] from a backbone's own cameras (any size, uint8 [H, W, 3] or
        [T, H, W, 3] each), composed by the backbone (e.g. LingBot-VA's RoboTwin layout)."""
        composer = self.composer
        assert composer is not None  # only called when the backbone declares its cameras
        images = {}
        for key in self.cameras:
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

    def _frames(self, obs: dict[str, Any]) -> np.ndarray:
        """The map's frames, not yet checked against the frame shape: the composed cameras, or
        the image keys' arrays concatenated along the width."""
        if self.cameras:
            return self.composed(obs)
        shape = tuple(self.spec.frame_shape)
        images = []
        for i, key in enumerate(self.config.image_keys):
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
        return images[0] if len(images) == 1 else np.concatenate(images, axis=2)

    def _image(self, obs: dict[str, Any], key: str, aliases: tuple[str, ...]) -> Any:
        for name in (key, *aliases):
            if name in obs:
                return obs[name]
        raise ProtocolError("bad_observation", f"the observation has no image under {key!r}")

    def _state(self, obs: dict[str, Any], t: int) -> np.ndarray | None:
        """The proprioception [t, S] of the map, None where the backbone has none or the map
        holds none."""
        raw = next((obs[n] for n in (self.config.state_key, *STATE_ALIASES) if n in obs), None)
        s = self.spec.state_dim
        if not s or raw is None:
            return None
        try:
            st = as_array(raw, "state", float_only=True).astype(np.float32)
        except ProtocolError as exc:
            raise ProtocolError("bad_observation", exc.message) from None
        if st.ndim == 1:
            st = st[None]
        if st.shape != (t, s):
            raise ProtocolError(
                "bad_observation",
                f"state must be [{s}] or [T, {s}] for {t} frame(s), got {list(st.shape)}",
            )
        return st
