"""Malformed variants of valid messages, for fuzzing the policy server's decoder."""

from __future__ import annotations

import random

import numpy as np


def mutate(data: bytes, rng: random.Random, max_edits: int = 4) -> bytes:
    """A malformed variant of `data`: 1 to `max_edits` flipped, dropped, inserted or truncated bytes."""
    b = bytearray(data)
    for _ in range(rng.randint(1, max_edits)):
        op = rng.random()
        if op < 0.4 and b:
            b[rng.randrange(len(b))] = rng.randrange(256)
        elif op < 0.6 and b:
            del b[rng.randrange(len(b))]
        elif op < 0.8:
            b.insert(rng.randrange(len(b) + 1), rng.randrange(256))
        else:
            b = b[: rng.randrange(len(b) + 1)]
    return bytes(b)


# -- payload shapes of the server's past defects ----------------------------------------------


def _array(arr: np.ndarray) -> dict[bytes, object]:
    """An array map as openpi's ``msgpack_numpy`` writes it (byte-string keys)."""
    arr = np.ascontiguousarray(arr)
    return {
        b"__ndarray__": True,
        b"data": arr.tobytes(),
        b"dtype": arr.dtype.str,
        b"shape": list(arr.shape),
    }


_DEEP = "\x00deeply nested value\x00"
"""A placeholder replaced by raw msgpack bytes: deeper nesting than a packer writes."""


def _bad_values(rng: random.Random, shape: tuple[int, ...]) -> object:
    """Values finite or not as sent that no robot reports: NaN, inf, 1e300, int64-max, 3e38."""
    kind = rng.randrange(8)
    if kind == 0:
        return np.full(shape, np.nan, np.float32)
    if kind == 1:
        return np.full(shape, rng.choice([np.inf, -np.inf]), np.float32)
    if kind == 2:
        return np.full(shape, 1e300, np.float64)
    if kind == 3:
        return np.full(shape, np.iinfo(np.int64).max, np.int64)
    if kind == 4:
        return np.full(shape, 3e38, np.float32)
    if kind == 5:  # a plain list of huge numbers
        return np.full(shape, 1e300).tolist()
    if kind == 6:  # numbers as text
        return np.full(shape, "0.5").tolist()
    return np.full(shape, 2**63 - 1, np.int64).tolist()


DEFECT_KINDS = (
    "many_small_elements",
    "deep_nesting",
    "huge_name",
    "nonfinite_state",
    "nonfinite_actions",
    "extension_type",
    "array_marker",
    "numbers_as_strings",
    "camera_shape",
)
"""The kinds of `defect_payload`, one for each class of payload the server once mishandled."""


def defect_payload(
    rng: random.Random,
    kind: str,
    frame_shape: tuple[int, int, int] = (64, 64, 3),
    action_shape: tuple[int, int] = (8, 4),
    state_dim: int = 4,
    frames: int = 2,
) -> bytes:
    """One seeded message of the class `kind` (one of `DEFECT_KINDS`), msgpack-encoded.

    The shapes are the backbone's (its metadata's frame shape, chunk [L, A], state size and
    key frames K), so that everything but the defect itself is valid.
    """
    import msgpack

    h, w, c = frame_shape
    length, dim = action_shape
    image = np.zeros(frame_shape, np.uint8)
    key_frames = np.zeros((frames, *frame_shape), np.uint8)
    variant = rng.randrange(4)
    if kind == "many_small_elements":
        n = rng.choice([5_000, 20_000, 100_000, 300_000])
        items: object = [
            [0] * n,
            [{}] * (n // 4),
            ["ab"] * n,
            [[0.5] * 4] * (n // 4),
        ][variant]
        msg: object = rng.choice(
            [
                {"type": "infer", "observation": {"image": image, "state": items}},
                {
                    "type": "feedback",
                    "observation": {"image": key_frames},
                    "executed_actions": items,
                },
                {"obs": items, "compute_kv_cache": True, "state": items},
                {"type": "status", "task": items},
            ]
        )
    elif kind == "deep_nesting":
        depth = rng.choice([15, 16, 17, 18, 64, 1000, 100_000])
        head = b"\x81\xa1k" if variant % 2 == 0 else b"\x91"  # {"k": ...} or [...]
        nested = head * depth + rng.choice([b"\x00", b"\xa1x", b"\xc0"])
        if variant == 3:  # the nesting alone
            return nested
        msg = rng.choice(
            [
                {"type": "infer", "observation": {"image": image, "state": _DEEP}},
                {"type": "reset", "task": _DEEP},
                {"obs": _DEEP, "compute_kv_cache": True},
            ]
        )
        packed = msgpack.packb(_encode_arrays(msg), use_bin_type=True)
        return packed.replace(msgpack.packb(_DEEP), nested, 1)
    elif kind == "huge_name":
        name = rng.choice(["x", "\u2603", "a/../", "\x00"]) * rng.choice([4097, 10_000, 200_000])
        msg = [
            {"type": "reset", "task": name},
            {"reset": True, "prompt": name},
            {"type": name},
            {"type": "infer", "observation": {name: image}},
        ][variant]
    elif kind == "nonfinite_state":
        bad = _bad_values(rng, (state_dim,) if variant < 2 else (frames, state_dim))
        msg = [
            {"type": "infer", "observation": {"image": image, "state": bad}},
            {"observation/image": image, "observation/state": bad},
            {"type": "feedback", "observation": {"image": key_frames, "state": bad}},
            {"obs": [{"image": image, "state": bad}] * 4, "compute_kv_cache": True},
        ][variant]
    elif kind == "nonfinite_actions":
        if variant < 2:
            msg = {
                "type": "feedback",
                "observation": {"image": key_frames},
                "executed_actions": _bad_values(rng, (length, dim)),
            }
        else:
            per = max(1, length // max(1, frames))
            msg = {
                "obs": [{"image": image}] * (frames * 4),
                "compute_kv_cache": True,
                "state": _bad_values(rng, (dim, frames, per)),
            }
    elif kind == "extension_type":
        ext: object = rng.choice(
            [msgpack.ExtType(rng.randrange(128), b"\x00" * 8), msgpack.Timestamp(0, 0)]
        )
        msg = [
            {"type": "infer", "observation": {"image": ext}},
            {"type": "reset", "task": ext},
            {"type": "status", "zz": [ext]},
            {"obs": {"image": ext}, "prompt": "x"},
        ][variant]
        return msgpack.packb(msg, use_bin_type=True, datetime=False)
    elif kind == "array_marker":
        marker = rng.choice([False, 0, 1, None, "true", b"\x01", [True]])
        arr = {**_array(image), b"__ndarray__": marker}
        if variant == 3:
            arr = {b"__npgeneric__": marker, b"data": 1.0, b"dtype": "<f4"}
        msg = {"type": "infer", "observation": {"image": arr}}
    elif kind == "numbers_as_strings":
        msg = [
            {
                "type": "reset",
                "task": "drawer-close",
                "seed": rng.choice(["3", "0x10", "1e3", 3.0, True]),
            },
            {"type": "infer", "observation": {"image": image, "state": ["0.5"] * state_dim}},
            {"type": "infer", "return_candidates": rng.choice(["true", 1, "yes"])},
            {"reset": rng.choice(["true", 1]), "prompt": "drawer-close", "seed": "7"},
        ][variant]
    elif kind == "camera_shape":
        shape = rng.choice(
            [
                (h // 2, w, c),
                (h, w, c + 1),
                (h, w),
                (3, h, w, c),
                (h, w // 2, c),
                (1, 1, 1),
                (0, w, c),
            ]
        )
        cam = np.zeros(shape, np.uint8)
        msg = [
            {"type": "infer", "observation": {"image": cam}},
            {"type": "feedback", "observation": {"image": np.stack([cam] * frames)}},
            {
                "obs": [{"image": image}, {"image": cam}, {"image": image}, {"image": image}],
                "compute_kv_cache": True,
            },
            {
                "type": "feedback",
                "observation": {
                    "image": key_frames,
                    "state": np.zeros((frames + 1, state_dim), np.float32),
                },
            },
        ][variant]
    else:
        raise ValueError(f"unknown defect kind {kind!r}")
    return msgpack.packb(_encode_arrays(msg), use_bin_type=True)


def _encode_arrays(value: object) -> object:
    """`value` with every numpy array replaced by its array map."""
    if isinstance(value, np.ndarray):
        return _array(value)
    if isinstance(value, dict):
        return {k: _encode_arrays(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_encode_arrays(v) for v in value]
    return value
