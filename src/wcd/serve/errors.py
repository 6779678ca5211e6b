"""The refusals of the session protocol: every failure a client can see has a stable code.

The codes, the length limit of an error text and the quoting of a client's values are shared
with the robot side and live in `wcd_client.errors`; the server raises `ProtocolError`.
"""

from __future__ import annotations

from wcd_client.errors import BRIEF_CHARS, ERROR_CODES, MAX_MESSAGE_CHARS, brief, clip

__all__ = ["BRIEF_CHARS", "ERROR_CODES", "MAX_MESSAGE_CHARS", "ProtocolError", "brief", "clip"]


class ProtocolError(Exception):
    """A refused request: `code` is one of ERROR_CODES, the text names the problem (cut to
    MAX_MESSAGE_CHARS)."""

    def __init__(self, code: str, message: str) -> None:
        message = clip(message)
        super().__init__(message)
        self.code = code
        self.message = message
