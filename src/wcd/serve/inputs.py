"""Incoming fields, arrays and observation maps, checked and converted before they reach the
planner.

Every check raises a `ProtocolError` (``bad_request`` for fields and action arrays,
``bad_observation`` for observations), so a message is refused whole before anything in the
session changes. Images must have the backbone's frame shape and dtype (`WAMSpec.frame_shape`,
`WAMSpec.frame_numpy_dtype`), split along the width when several image keys are configured; a
backbone that composes its frame from several cameras (`ObservationComposer`) gets those
cameras, at any size, and composes each frame itself.

States and actions are checked in the dtype the planner uses (float32), after the conversion:
a value that is finite in the sender's dtype (1e300 in float64, the largest int64) can overflow
there. They must be finite and at most `SessionConfig.max_abs_value` in magnitude.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from wcd.serve.config import SessionConfig
from wcd.serve.errors import ProtocolError, brief
from wcd.wam.protocol import Observation, ObservationComposer, WorldActionModel

# alternative names for the image and state keys used by openpi and LingBot-VA clients
IMAGE_ALIASES = ("observation/image", "observation.images.cam_high", "observation.image")
STATE_ALIASES = ("observation/state", "observation.state")

SEED_LIMIT = 2**63
"""Seeds are integers in [0, SEED_LIMIT): what the planner's int64 random streams take."""


# -- scalar fields -------------------------------------------------------------------------------
def parse_task(msg: dict[str, Any]) -> str:
    """The task of a reset: ``task``, or ``prompt`` as LingBot-VA's clients name it."""
    task = msg.get("task", msg.get("prompt"))
    if not isinstance(task, str) or not task.strip():
        raise ProtocolError("bad_request", "reset needs a non-empty string 'task' (or 'prompt')")
    return task


def parse_seed(value: Any) -> int | None:
    """A reset's seed: None, or an integer (not a bool, a float or a string) in [0, 2^63)."""
    if value is None:
        return None
    if (
        not isinstance(value, int | np.integer)
        or isinstance(value, bool | np.bool_)
        or not 0 <= value < SEED_LIMIT
    ):
        raise ProtocolError(
            "bad_request", f"seed must be an integer in [0, 2^63), got {brief(value)}"
        )
    return int(value)


def parse_flag(msg: dict[str, Any], name: str, default: bool = False) -> bool:
    """An optional boolean field (`default` when absent or None).

    The one rule for every flag of every dialect (``return_candidates``, LingBot-VA's ``reset``
    and ``compute_kv_cache``, openpi's ``reset``): true or false, as msgpack's booleans or numpy
    bools. An integer (``1``), text (``"true"``) or anything else is refused, never read as a
    truth value: a message means what it says or it is answered with what was wrong.
    """
    value = msg.get(name)
    if value is None:
        return default
    if not isinstance(value, bool | np.bool_):
        raise ProtocolError("bad_request", f"'{name}' must be true or false, got {brief(value)}")
    return bool(value)


# -- numeric arrays ------------------------------------------------------------------------------
NUMBER_KINDS = "iuf"
"""The numpy dtype kinds a numeric field may hold, as an array or as a list: signed and
unsigned integers and floats. Booleans are no numbers here: a state or an action of true and
false is a client's mistake, whether it arrives as a bool array or as a list."""


def _holds_bool(value: list[Any]) -> bool:
    """Whether a nested list holds a boolean anywhere (numpy would turn [1, True] into ints)."""
    stack = [value]
    while stack:
        for item in stack.pop():
            if isinstance(item, list):
                stack.append(item)
            elif isinstance(item, bool | np.bool_):
                return True
    return False


def as_array(value: Any, name: str) -> np.ndarray:
    """A numeric array from a decoded field: an array of integers or floats, or a nested list
    of numbers (`NUMBER_KINDS`, the same rule for both). Text (numbers sent as strings), None,
    booleans (a bool array, or any bool in a list) and ragged lists are refused."""
    if isinstance(value, list):
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError, OverflowError):
            raise ProtocolError("bad_request", f"'{name}' must be a numeric array") from None
        # 'U' for text, 'O' for None or mixed, 'b' for bools; a bool among numbers is cast
        if arr.dtype.kind not in NUMBER_KINDS or _holds_bool(value):
            kind = "b" if arr.dtype.kind in NUMBER_KINDS else arr.dtype.kind
            raise ProtocolError(
                "bad_request", f"'{name}' must hold numbers, got a list of {kind!r} kind"
            )
        return arr
    if not isinstance(value, np.ndarray):
        raise ProtocolError("bad_request", f"'{name}' must be an array, got {type(value).__name__}")
    if value.dtype.kind not in NUMBER_KINDS:
        raise ProtocolError(
            "bad_request",
            f"'{name}' must hold numbers (integers or floats), got dtype {value.dtype}",
        )
    return value


def checked_float32(arr: np.ndarray, name: str, max_abs: float | None) -> np.ndarray:
    """`arr` as float32, refused where a value is NaN or inf after the conversion, or beyond
    `max_abs` in magnitude (None: no bound)."""
    # a writable copy (decoded arrays are read-only views of the frame); overflow to inf in
    # the cast is what the check below catches
    with np.errstate(over="ignore", invalid="ignore"):
        out = np.array(arr, dtype=np.float32)
    if not np.isfinite(out).all():
        raise ProtocolError("bad_request", f"'{name}' contains NaN or inf (as float32)")
    if max_abs is not None and out.size and float(np.abs(out).max()) > max_abs:
        raise ProtocolError(
            "bad_request", f"'{name}' holds values beyond +-{max_abs:g} (the server's bound)"
        )
    return out


class InputReader:
    """Reads the observations and executed actions of one session's backbone.

    Args:
        model: the backbone; its spec fixes frame shape, dtype and state size, and a declared
            `ObservationComposer` names the cameras to read instead of the image keys.
        config: the observation keys and the value bound.
        from_robot: robot action units -> the backbone's own (identity without a declared
            `RobotActionTransform`).

    Raises:
        ValueError: several image keys that cannot split the frame's width evenly.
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
        self.max_abs = config.max_abs_value
        self.frame_dtype: np.dtype = self.spec.frame_numpy_dtype
        """The dtype observation images must have (the backbone's `spec.frame_dtype`)."""
        self.frames_per_latent = int(self.spec.frames_per_latent)
        """Real frames per imagined latent frame that the backbone encodes together."""
        self.max_frames = self.spec.frames_per_chunk * self.frames_per_latent
        """Most frames one observation may hold, at the first infer and in a feedback."""
        self.composer: ObservationComposer | None = None
        self.cameras: tuple[str, ...] = ()
        if isinstance(model, ObservationComposer):
            self.composer = model
            self.cameras = tuple(model.observation_keys)
        self.image_shapes = self._image_shapes()
        """Each image key's shape [H, W / n, ...]: the frame split evenly along its width among
        the n keys (empty for a backbone with its own cameras)."""

    def _image_shapes(self) -> dict[str, tuple[int, ...]]:
        if self.cameras:
            return {}
        shape, keys = tuple(self.spec.frame_shape), self.config.image_keys
        if len(keys) == 1:
            return {keys[0]: shape}
        if len(shape) < 2 or shape[1] % len(keys):
            raise ValueError(
                f"{len(keys)} image keys {list(keys)} cannot split the width of the backbone's "
                f"frame {list(shape)} evenly; each camera's image is concatenated along it"
            )
        part = (shape[0], shape[1] // len(keys), *shape[2:])
        return dict.fromkeys(keys, part)

    # -- actions --------------------------------------------------------------------------------
    def actions(self, value: Any, name: str) -> np.ndarray:
        """Executed actions [L', A] in robot units -> float32 in the backbone's units."""
        arr = checked_float32(as_array(value, name), name, self.max_abs)
        length, a = self.spec.action_shape
        if arr.ndim != 2 or arr.shape[1] != a or not 1 <= arr.shape[0] <= length:
            raise ProtocolError(
                "bad_request",
                f"'{name}' must be [L', {a}] with 1 <= L' <= {length}, got {list(arr.shape)}",
            )
        with np.errstate(over="ignore", invalid="ignore"):
            out = np.asarray(self.from_robot(arr), dtype=np.float32)
        # the backbone's units are what the planner uses: check them too
        return checked_float32(out, name, None)

    # -- observations ---------------------------------------------------------------------------
    def observation(self, obs: Any, first: bool, single: bool = False) -> Observation:
        """Validate an observation map (frames [H, W, 3] or [T, H, W, 3], state [S] or [T, S]).

        Args:
            obs: the decoded map.
            first: the episode's first observation; otherwise a feedback's key frames. Both
                hold at most K * frames_per_latent frames (`max_frames`).
            single: one key frame of a list (exactly one frame).
        """
        if not isinstance(obs, dict):
            where = self.cameras[0] if self.cameras else self.config.image_keys[0]
            raise ProtocolError(
                "bad_observation",
                f"an observation must be a map with the image under {where!r}, "
                f"got {type(obs).__name__}",
            )
        kind = "single" if single else "first" if first else "feedback"
        frames = self._frames(obs, 1 if single else self.max_frames, kind)
        if frames.dtype.kind == "f" and not np.isfinite(frames).all():
            raise ProtocolError("bad_observation", "image contains NaN or inf")
        state = self._state(obs, frames.shape[0])
        # a writable copy: arrays decoded from the wire are read-only views of the frame
        return Observation(frames=np.array(frames, copy=True), state=state)

    def stack(self, frames: list[Any], limit: int) -> Observation:
        """A list of per-frame observation maps (at most `limit`) -> one Observation [T, ...]."""
        if len(frames) > limit:  # refused before any of them is read
            raise ProtocolError(
                "bad_observation", f"feedback takes at most {limit} key frames, got {len(frames)}"
            )
        parts = [self.observation(f, first=False, single=True) for f in frames]
        images = np.concatenate([np.asarray(p.frames) for p in parts])
        states = None
        if all(p.state is not None for p in parts):
            states = np.concatenate([np.asarray(p.state) for p in parts])
        return Observation(frames=images, state=states)

    @staticmethod
    def _count(t: int, limit: int, kind: str) -> None:
        """Refuse `t` frames above `limit`, checked before the frames are composed or copied."""
        if t <= limit:
            return
        text = {
            "first": f"the first observation takes at most {limit} frames, got {t}",
            "feedback": f"feedback takes at most {limit} key frames, got {t}",
            "single": f"each key-frame map holds one frame, got {t}",
        }[kind]
        raise ProtocolError("bad_observation", text)

    def composed(
        self, obs: dict[str, Any], limit: int | None = None, kind: str = "first"
    ) -> np.ndarray:
        """Frames [T, *frame_shape] from a backbone's own cameras (any size, uint8 [H, W, 3] or
        [T, H, W, 3] each, at most `limit` frames, default `max_frames`), composed by the
        backbone (e.g. LingBot-VA's RoboTwin layout); `kind` ("first", "feedback" or "single")
        names the observation in a refusal of too many frames."""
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
        count = t.pop()
        self._count(count, self.max_frames if limit is None else limit, kind)
        try:
            return np.stack(
                [
                    composer.compose_observation({k: v[i] for k, v in images.items()})
                    for i in range(count)
                ]
            )
        except ValueError as exc:
            raise ProtocolError("bad_observation", str(exc)) from None

    def _frames(self, obs: dict[str, Any], limit: int, kind: str) -> np.ndarray:
        """The map's frames [T, *frame_shape], T <= `limit`: the composed cameras, or each image
        key's array checked against its shape and concatenated along the width."""
        if self.cameras:
            frames = self.composed(obs, limit, kind)
            shape = tuple(self.spec.frame_shape)
            if tuple(frames.shape[1:]) != shape:
                raise ProtocolError(
                    "bad_observation",
                    f"the composed frame must be {list(shape)}, got {list(frames.shape[1:])}",
                )
            return frames
        images = []
        for i, (key, shape) in enumerate(self.image_shapes.items()):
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
            if img.ndim != len(shape) + 1 or tuple(img.shape[1:]) != shape or img.shape[0] < 1:
                dims = ", ".join(map(str, shape))
                raise ProtocolError(
                    "bad_observation",
                    f"image {key!r} must be [{dims}] or [T, {dims}], got {list(img.shape)}",
                )
            images.append(img)
        counts = [img.shape[0] for img in images]
        if len(set(counts)) != 1:
            raise ProtocolError(
                "bad_observation",
                f"the images {list(self.image_shapes)} hold different numbers of frames {counts}",
            )
        self._count(counts[0], limit, kind)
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
            st = checked_float32(as_array(raw, "state"), "state", self.max_abs)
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
