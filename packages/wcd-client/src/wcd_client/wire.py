"""The wire format: msgpack maps with numpy arrays, as openpi and LingBot-VA speak it.

An ndarray travels as a map ``{b"__ndarray__": True, b"data": raw bytes, b"dtype": dtype.str,
b"shape": [..]}`` and a numpy scalar as ``{b"__npgeneric__": True, b"data": value, b"dtype": ..}``
(byte-string keys, so that openpi's and LingBot-VA's own clients decode our replies unchanged).
Decoding also accepts the same keys as text strings.

Nothing is ever unpickled. Object, void and complex dtypes are refused in both directions, an
array's byte count must equal its dtype size times the product of its shape, and extension types
(msgpack's timestamp among them) are refused.

**What a payload can make the decoder allocate.** A byte string or a text string costs what it
occupies on the wire. Everything else is a Python object per element: an empty map is 1 byte on
the wire and 64 bytes in memory, a short string 3 bytes and 50. `DecodeLimits` therefore bounds
the elements and the containers of a message by budgets that grow with its size
(`DecodeLimits.elements`, `DecodeLimits.containers`), and the decoder refuses a message as soon
as it exceeds one: msgpack refuses a container whose header is longer than the budget before it
builds it, and the hooks count what has been built and stop at the first container past a
budget. With the defaults, a payload of S bytes allocates at most about 4 S + 1 MiB while it is
decoded (measured for the worst cases in ``tests/serve/test_hardening.py``), and a refusal comes
after at most that much work. Valid messages are far inside the budgets: their bulk is array
bytes, and their maps and lists are few.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from wcd_client.errors import brief, clip

MAX_DIMS = 8
"""Most dimensions an array on the wire may have."""
MAX_DEPTH = 16
"""Deepest nesting of maps and lists in a message (the default of `DecodeLimits.max_depth`)."""


class WireError(ValueError):
    """A message that is not valid msgpack, holds an array we refuse, or exceeds a decoder
    limit; the text says why (cut to `wcd_client.errors.MAX_MESSAGE_CHARS`).

    Attributes:
        code: the error code of the reply: ``payload_too_large`` for a message over a size or
            element limit, ``malformed_message`` for everything else.
    """

    def __init__(self, message: str, code: str = "malformed_message") -> None:
        message = clip(message)
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class DecodeLimits:
    """Bounds on what one message may hold, beyond its byte count.

    The element and container budgets grow with the payload: a message of S bytes may hold
    ``base_elements + S // bytes_per_element`` elements (an array's items, and a map's keys and
    values) and ``base_containers + S // bytes_per_container`` maps and lists. The budgets for
    the largest message therefore follow from the server's byte limit, and a small message gets
    small budgets. The bases let small valid messages (a few maps, a short list of actions)
    through whatever their size.
    """

    max_depth: int = MAX_DEPTH
    """Deepest nesting of maps and lists (an array map counts as a leaf)."""
    max_str_bytes: int = 2**20
    """Longest text string, in bytes (task names, keys, dtypes); byte strings (array data) are
    bounded by the payload only."""
    base_elements: int = 4096
    """Elements any message may hold."""
    bytes_per_element: int = 16
    """Payload bytes per further element (a float64 in a list takes 9)."""
    base_containers: int = 1024
    """Maps and lists any message may hold."""
    bytes_per_container: int = 64
    """Payload bytes per further map or list (an array map and its shape list take about 50)."""

    def __post_init__(self) -> None:
        for name in ("max_depth", "max_str_bytes", "bytes_per_element", "bytes_per_container"):
            if getattr(self, name) < 1:
                raise ValueError(f"DecodeLimits.{name} must be >= 1, got {getattr(self, name)}")
        if self.base_elements < 0 or self.base_containers < 0:
            raise ValueError("DecodeLimits' base budgets must be >= 0")

    def elements(self, size: int) -> int:
        """The element budget of a message of `size` bytes."""
        return self.base_elements + size // self.bytes_per_element

    def containers(self, size: int) -> int:
        """The map-and-list budget of a message of `size` bytes."""
        return self.base_containers + size // self.bytes_per_container


DEFAULT_LIMITS = DecodeLimits()

_REFUSED_KINDS = ("O", "V", "c")
_ARRAY_KEYS = (b"__ndarray__", "__ndarray__")
_SCALAR_KEYS = (b"__npgeneric__", "__npgeneric__")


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
        raise WireError(f"unknown array dtype {brief(text)}") from exc
    # structured dtypes ('V' kind) could smuggle object fields; refuse them with the rest
    if dtype.kind in _REFUSED_KINDS or dtype.fields is not None or dtype.subdtype is not None:
        raise WireError(f"arrays of dtype {dtype} are refused (object, void, complex)")
    return dtype


def _marked(obj: dict, keys: tuple[bytes, str]) -> bool:
    """Whether `obj` is an array (or scalar) map: its marker key is present and true. A marker
    with any other value is refused rather than read either way."""
    for k in keys:
        if k in obj:
            if obj[k] is not True:
                raise WireError(f"an array map's {keys[1]!r} must be true, got {brief(obj[k])}")
            return True
    return False


def _convert(obj: dict) -> Any:
    """An array or scalar map -> the numpy object; any other map unchanged."""
    if _marked(obj, _ARRAY_KEYS):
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
    if _marked(obj, _SCALAR_KEYS):
        dtype = _dtype(_key(obj, "dtype"))
        value = _key(obj, "data")
        if not isinstance(value, int | float | bool):
            raise WireError("a numpy scalar's data must be a number")
        try:
            return dtype.type(value)
        except (TypeError, ValueError, OverflowError) as exc:
            raise WireError(f"bad numpy scalar of dtype {dtype}: {exc}") from exc
    return obj


class _Budget:
    """The hooks of one decode: they count the maps and lists msgpack has built, and their
    nesting, and refuse the message at the first container past a limit.

    msgpack builds a container after its items, so the hooks see the message bottom-up: a
    container's depth is one more than its deepest child container. Containers built and not
    yet taken up by a parent are kept by id with their depth (at most one entry per live
    container), and only a container built while such entries exist looks through its items.
    """

    __slots__ = ("containers", "depths", "elements", "limits", "size")

    def __init__(self, size: int, limits: DecodeLimits) -> None:
        self.size = size
        self.limits = limits
        self.elements = limits.elements(size)
        self.containers = limits.containers(size)
        self.depths: dict[int, int] = {}

    def _built(self, items: Any, count: int) -> int:
        """Count a container of `count` elements whose values are `items`; its depth."""
        self.containers -= 1
        self.elements -= count
        if self.containers < 0:
            raise WireError(
                f"a message of {self.size} bytes holding more than "
                f"{self.limits.containers(self.size)} maps and lists exceeds the limit",
                "payload_too_large",
            )
        if self.elements < 0:
            raise WireError(
                f"a message of {self.size} bytes holding more than "
                f"{self.limits.elements(self.size)} elements exceeds the limit",
                "payload_too_large",
            )
        depth = 1
        depths = self.depths
        if depths:
            for v in items:
                if type(v) is list or type(v) is dict:
                    child = depths.pop(id(v), 1) + 1
                    if child > depth:
                        depth = child
        if depth > self.limits.max_depth:
            raise WireError(f"message nests deeper than {self.limits.max_depth} levels")
        return depth

    def list_hook(self, obj: list) -> list:
        self.depths[id(obj)] = self._built(obj, len(obj))
        return obj

    def object_hook(self, obj: dict) -> Any:
        depth = self._built(obj.values(), 2 * len(obj))
        out = _convert(obj)
        if out is obj:  # an array map is a leaf of the decoded message
            self.depths[id(obj)] = depth
        return out


def packb(obj: Any) -> bytes:
    """Encode a message (maps, lists, str, numbers, numpy arrays and scalars, torch tensors)."""
    try:
        return msgpack.packb(obj, default=_pack_default, use_bin_type=True)
    except WireError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:
        raise WireError(f"cannot encode the message: {exc}") from exc


_LENGTH_ERROR = re.compile(r"(\d+) exceeds max_(str|bin|array|map|ext)_len\((\d+)\)")
_WHAT = {"str": "a string of {} bytes", "bin": "a byte string of {} bytes"}
_WHAT |= {"array": "a list of {} items", "map": "a map of {} entries"}


def _length_error(exc: Exception, size: int) -> WireError | None:
    """msgpack's refusal of one over-long item, in our words (None for any other error)."""
    match = _LENGTH_ERROR.search(str(exc))
    if match is None:
        return None
    n, kind, limit = match.groups()
    if kind == "ext":
        return WireError("msgpack extension types are refused (the timestamp type too)")
    return WireError(
        f"{_WHAT[kind].format(n)} exceeds the limit of {limit} for a message of {size} bytes",
        "payload_too_large",
    )


def unpackb(data: object, max_bytes: int | None = None, limits: DecodeLimits | None = None) -> Any:
    """Decode one message; raises WireError (never anything else) on a malformed one.

    Args:
        data: the frame's bytes (a text frame or any other object raises WireError).
        max_bytes: refuse payloads larger than this (None: no limit here).
        limits: the element, container, string and depth limits (default `DEFAULT_LIMITS`).
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"expected a binary frame, got {type(data).__name__}")
    size = data.nbytes if isinstance(data, memoryview) else len(data)
    if max_bytes is not None and size > max_bytes:
        raise WireError(
            f"message of {size} bytes exceeds the limit of {max_bytes}", "payload_too_large"
        )
    limits = limits or DEFAULT_LIMITS
    budget = _Budget(size, limits)
    elements = limits.elements(size)
    try:
        return msgpack.unpackb(
            data,
            object_hook=budget.object_hook,
            list_hook=budget.list_hook,
            raw=False,
            strict_map_key=False,  # openpi's array maps use byte-string keys
            use_list=True,
            # one container longer than the whole budget is refused at its header, unbuilt
            max_array_len=elements,
            max_map_len=elements // 2,
            max_str_len=min(size, limits.max_str_bytes),
            max_bin_len=size,
            # every extension with data (msgpack's timestamp is one, decoded without ext_hook)
            max_ext_len=0,
            ext_hook=_refuse_ext,  # the empty ones
        )
    except WireError:
        raise
    except (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise WireError(f"malformed msgpack: {exc}") from exc
    except ValueError as exc:
        if "recursion limit" in str(exc):  # msgpack's own stack, deeper than any max_depth
            raise WireError(f"message nests deeper than {limits.max_depth} levels") from exc
        raise _length_error(exc, size) or WireError(f"malformed msgpack: {exc}") from exc
    except (TypeError, UnicodeDecodeError, OverflowError, RecursionError) as exc:
        raise WireError(f"malformed msgpack: {type(exc).__name__}: {exc}") from exc


def _refuse_ext(code: int, data: bytes) -> Any:
    raise WireError(f"msgpack extension types are refused (got type {code})")
