"""The wire format: openpi-compatible numpy maps, refusals, and a bounded fuzz of the decoder."""

from __future__ import annotations

import contextlib
import importlib.util
import random
from pathlib import Path

import msgpack
import numpy as np
import pytest

from wcd_client.wire import WireError, packb, unpackb

# the wire format is the robot side's: these tests also run where torch is not installed
pytestmark = pytest.mark.torch_free


def _load_fuzz():
    """`wcd.testing.fuzz` (numpy only) from this checkout, without `wcd.testing`'s __init__,
    which imports torch (and without wcd installed: the robot side's venvs have wcd-client only)."""
    path = Path(__file__).resolve().parents[2] / "src" / "wcd" / "testing" / "fuzz.py"
    spec = importlib.util.spec_from_file_location("_wcd_testing_fuzz", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


mutate = _load_fuzz().mutate


def test_arrays_round_trip_with_dtype_and_shape() -> None:
    msg = {
        "image": np.arange(2 * 4 * 4 * 3, dtype=np.uint8).reshape(2, 4, 4, 3),
        "state": np.linspace(0, 1, 4, dtype=np.float32),
        "big": np.zeros((0, 3), dtype=">f8"),
        "scalar": np.float32(1.5),
        "nested": [{"a": np.int64(3)}, "text", 2.0, None, True],
    }
    out = unpackb(packb(msg))
    assert out["image"].dtype == np.uint8 and np.array_equal(out["image"], msg["image"])
    assert out["state"].dtype == np.float32 and np.array_equal(out["state"], msg["state"])
    assert out["big"].shape == (0, 3) and out["big"].dtype == np.dtype(">f8")
    assert out["scalar"] == np.float32(1.5) and isinstance(out["scalar"], np.float32)
    assert out["nested"][0]["a"] == 3 and out["nested"][1:] == ["text", 2.0, None, True]
    assert not out["image"].flags.writeable  # a view on the received bytes


def test_openpi_byte_keys_are_what_we_send_and_text_keys_are_accepted() -> None:
    raw = msgpack.unpackb(packb({"a": np.ones(2, np.float32)}), raw=False, strict_map_key=False)
    assert raw["a"][b"__ndarray__"] is True and raw["a"][b"dtype"] == "<f4"
    text_keys = msgpack.packb(
        {
            "a": {
                "__ndarray__": True,
                "data": np.ones(2, "<f4").tobytes(),
                "dtype": "<f4",
                "shape": [2],
            }
        }
    )
    assert np.array_equal(unpackb(text_keys)["a"], np.ones(2, np.float32))


@pytest.mark.parametrize("dtype", ["|O", "|V8", "<c16", [("a", "<f4")], "(2,)<f4"])
def test_object_void_complex_and_structured_dtypes_are_refused(dtype) -> None:
    descr = np.dtype(dtype).str if not isinstance(dtype, list) else "|V4"
    data = {b"__ndarray__": True, b"data": b"\0" * 16, b"dtype": descr, b"shape": [1]}
    with pytest.raises(WireError, match=r"refused|unknown|bytes"):
        unpackb(msgpack.packb({"x": data}))
    arr = np.zeros(1, dtype=dtype)  # a sub-array dtype becomes a plain float array here
    if arr.dtype.kind in "OVc":
        with pytest.raises(WireError):
            packb({"x": arr})


def test_wrong_byte_count_bad_shape_ext_types_and_garbage_are_refused() -> None:
    bad = {b"__ndarray__": True, b"data": b"\0" * 3, b"dtype": "<f4", b"shape": [1]}
    with pytest.raises(WireError, match="needs 4 bytes"):
        unpackb(msgpack.packb(bad))
    bad = {b"__ndarray__": True, b"data": b"", b"dtype": "<f4", b"shape": [-1]}
    with pytest.raises(WireError, match="non-negative"):
        unpackb(msgpack.packb(bad))
    with pytest.raises(WireError, match="extension"):
        unpackb(msgpack.packb(msgpack.ExtType(3, b"xx")))
    for junk in (b"", b"\xc1", b"\x92\x01", b"\x81\x01\x02\x03"):
        with pytest.raises(WireError):
            unpackb(junk)
    with pytest.raises(WireError, match="exceeds the limit"):
        unpackb(packb({"x": b"\0" * 5000}), max_bytes=4096)
    deep: object = 1
    for _ in range(40):
        deep = [deep]
    with pytest.raises(WireError, match="deeper"):
        unpackb(msgpack.packb(deep))


def test_fuzzed_messages_decode_or_raise_wire_error_only() -> None:
    rng = random.Random(0)
    seeds = [
        packb({"type": "infer", "observation": {"image": np.zeros((4, 4, 3), np.uint8)}}),
        packb({"reset": True, "prompt": "close the drawer"}),
        packb(
            {
                "obs": [{"image": np.ones((2, 2, 3), np.uint8)}],
                "compute_kv_cache": True,
                "state": np.zeros((4, 2, 4), np.float32),
            }
        ),
    ]
    for i in range(3000):
        data = mutate(seeds[i % len(seeds)], rng)
        with contextlib.suppress(WireError):
            unpackb(data, max_bytes=1 << 20)
