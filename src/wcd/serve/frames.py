"""What the dialects share about the frames of a reply: LingBot-VA's zero latent frame."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class FramePadding:
    """The zero latent frame in front of an episode's first LingBot-VA ``action`` reply.

    One per session, shared by the dialects: the LingBot-VA dialect sets and strips it, the
    openpi dialect (whose replies never carry one) clears ``pending``, and the session core
    clears both at every episode start.
    """

    next: bool = False
    """The next ``action`` reply gets the zero frame (set by a LingBot-VA reset)."""
    pending: bool = False
    """The reply of the chunk that awaits feedback got it, so its executed actions carry it."""

    def clear(self) -> None:
        self.next = self.pending = False
