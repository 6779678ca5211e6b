"""The wire format: msgpack maps with numpy arrays, as openpi and LingBot-VA speak it.

An ndarray travels as a map ``{b"__ndarray__": True, b"data": raw bytes, b"dtype": dtype.str,
b"shape": [..]}`` and a numpy scalar as ``{b"__npgeneric__": True, b"data": value, b"dtype": ..}``
(byte-string keys, so that openpi's and LingBot-VA's own clients decode our replies unchanged).
Decoding also accepts the same keys as text strings.

Nothing is ever unpickled. Object, void and complex dtypes are refused in both directions, an
array's byte count must equal its dtype size times the product of its shape, and the nesting
depth, map and array lengths are bounded by msgpack's own limits plus ours, so a hostile payload
cannot make the decoder allocate much more than the payload itself.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

MAX_DIMS = 8
"""Most dimensions an array on the wire may have."""
MAX_DEPTH = 16
"""Deepest nesting of maps and lists in a message."""


class WireError(ValueError):
    """A message that is not valid msgpack or holds an array we refuse; the text says why."""


_REFUSED_KINDS = ("O", "V", "c")


def _key(obj: dict, name: str) -> Any:
    """obj[name] under a bytes or a text key (None if neither)."""
    if name.encode() in obj:
        return obj[name.encode()]
    return obj.get(name)


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in _REFUSED_KINDS:
        raise WireError(f"arrays of dtype {obj.dtype} are not sent (object, void, complex)")
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        return {
            b"__ndarray__": True,
            b"data": arr.tobytes(),
            b"dtype": arr.dtype.str,
            b"shape": list(arr.shape),
        }
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    if hasattr(obj, "detach") and hasattr(obj, "numpy"):  # a torch tensor
        return _pack_default(obj.detach().cpu().numpy())
    raise WireError(f"cannot send an object of type {type(obj).__name__}")


def _dtype(text: Any) -> np.dtype:
    if isinstance(text, bytes):
        text = text.decode("ascii", "replace")
    if not isinstance(text, str):
        raise WireError("an array's dtype must be a string such as '<f4'")
    try:
        dtype = np.dtype(text)
    except (TypeError, ValueError) as exc:
        raise WireError(f"unknown array dtype {text!r}") from exc
    # structured dtypes ('V' kind) could smuggle object fields; refuse them with the rest
    if dtype.kind in _REFUSED_KINDS or dtype.fields is not None or dtype.subdtype is not None:
        raise WireError(f"arrays of dtype {dtype} are refused (object, void, complex)")
    return dtype


def _object_hook(obj: dict) -> Any:
    if _key(obj, "__ndarray__") is not None:
        dtype = _dtype(_key(obj, "dtype"))
        shape = _key(obj, "shape")
        data = _key(obj, "data")
        if not isinstance(shape, list | tuple) or len(shape) > MAX_DIMS:
            raise WireError(f"an array's shape must be a list of at most {MAX_DIMS} integers")
        if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape):
            raise WireError(f"an array's shape must hold non-negative integers, got {shape!r}")
        if not isinstance(data, bytes | bytearray):
            raise WireError("an array's data must be a byte string")
        expected = dtype.itemsize * math.prod(shape)
        if expected != len(data):
            raise WireError(
                f"array of dtype {dtype} and shape {list(shape)} needs {expected} bytes, got {len(data)}"
            )
        # a read-only view on the received bytes: no copy, and nobody can write through it
        return np.frombuffer(data, dtype=dtype).reshape(shape)
    if _key(obj, "__npgeneric__") is not None:
        dtype = _dtype(_key(obj, "dtype"))
        value = _key(obj, "data")
        if not isinstance(value, int | float | bool):
            raise WireError("a numpy scalar's data must be a number")
        try:
            return dtype.type(value)
        except (TypeError, ValueError, OverflowError) as exc:
            raise WireError(f"bad numpy scalar of dtype {dtype}: {exc}") from exc
    return obj


def packb(obj: Any) -> bytes:
    """Encode a message (maps, lists, str, numbers, numpy arrays and scalars, torch tensors)."""
    try:
        return msgpack.packb(obj, default=_pack_default, use_bin_type=True)
    except WireError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:
        raise WireError(f"cannot encode the message: {exc}") from exc


def unpackb(data: object, max_bytes: int | None = None) -> Any:
    """Decode one message; raises WireError (never anything else) on a malformed one.

    Args:
        data: the frame's bytes (a text frame or any other object raises WireError).
        max_bytes: refuse payloads larger than this (None: no limit here).
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"expected a binary frame, got {type(data).__name__}")
    if max_bytes is not None and len(data) > max_bytes:
        raise WireError(f"message of {len(data)} bytes exceeds the limit of {max_bytes}")
    try:
        out = msgpack.unpackb(
            data,
            object_hook=_object_hook,
            raw=False,
            strict_map_key=False,  # openpi's array maps use byte-string keys
            use_list=True,
            # msgpack bounds every container by the buffer size already; ext types are refused
            ext_hook=_refuse_ext,
        )
    except WireError:
        raise
    except (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise WireError(f"malformed msgpack: {exc}") from exc
    except (ValueError, TypeError, UnicodeDecodeError, OverflowError, RecursionError) as exc:
        raise WireError(f"malformed msgpack: {type(exc).__name__}: {exc}") from exc
    _check_depth(out, 0)
    return out


def _refuse_ext(code: int, data: bytes) -> Any:
    raise WireError(f"msgpack extension types are refused (got type {code})")


def _check_depth(obj: Any, depth: int) -> None:
    if depth > MAX_DEPTH:
        raise WireError(f"message nests deeper than {MAX_DEPTH} levels")
    if isinstance(obj, dict):
        for v in obj.values():
            _check_depth(v, depth + 1)
    elif isinstance(obj, list):
        for v in obj:
            _check_depth(v, depth + 1)
