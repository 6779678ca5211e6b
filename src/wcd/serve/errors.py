"""The refusals of the session protocol: every failure a client can see has a stable code."""

from __future__ import annotations

ERROR_CODES = (
    "malformed_message",
    "payload_too_large",
    "unknown_message",
    "bad_request",
    "bad_observation",
    "out_of_order",
    "internal_error",
)
"""Every ``error.code`` a reply can carry."""


class ProtocolError(Exception):
    """A refused request: `code` is one of ERROR_CODES, the text names the problem."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
