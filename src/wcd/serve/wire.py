"""The wire format, under its former name: the codec is `wcd_client.wire` (the `wcd-client`
distribution), which the server and the robot side share."""

from __future__ import annotations

from wcd_client.wire import (
    DEFAULT_LIMITS,
    MAX_DEPTH,
    MAX_DIMS,
    DecodeLimits,
    WireError,
    packb,
    unpackb,
)

__all__ = [
    "DEFAULT_LIMITS",
    "MAX_DEPTH",
    "MAX_DIMS",
    "DecodeLimits",
    "WireError",
    "packb",
    "unpackb",
]
