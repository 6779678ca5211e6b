"""The error vocabulary both ends of the socket share: the codes of a refusal, and how long its
text may be.

Every failure a client can see has one of `ERROR_CODES` (a `wcd_client.client.ServerError`
carries it as ``code``), and its text is cut to `MAX_MESSAGE_CHARS`, so that a reply to a
refused message never grows with what the message held. The server quotes a client's values
with `brief`.
"""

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

MAX_MESSAGE_CHARS = 1000
"""Longest error text a reply carries; longer texts are cut, so that a reply to a refused
message never grows with what the message held (a 16 MB task name, a huge dtype string)."""

BRIEF_CHARS = 80
"""How much of a client's value (a task name, a message type) an error text quotes."""


def brief(value: object, limit: int = BRIEF_CHARS) -> str:
    """A short printable form of a client's value for an error text.

    Strings and byte strings are cut before they are quoted, and containers are named by type
    and size, so that quoting costs no more than `limit` characters whatever the value holds.
    """
    if isinstance(value, str | bytes):
        text = repr(value[:limit])
        return text if len(value) <= limit else f"{text}... ({len(value)} long)"
    if isinstance(value, list | tuple | dict | set):
        return f"a {type(value).__name__} of {len(value)} items"
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def clip(message: str) -> str:
    """`message` cut to MAX_MESSAGE_CHARS."""
    if len(message) <= MAX_MESSAGE_CHARS:
        return message
    return message[: MAX_MESSAGE_CHARS - 40] + f"... ({len(message)} chars)"
