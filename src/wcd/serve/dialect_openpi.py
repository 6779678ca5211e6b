"""openpi's flat observation keys: an infer without ``type`` or ``obs``, answered as openpi does.

    {"observation/image": [H, W, 3], "observation/state": [S]?, ...}
        -> {"actions": [L, A], summary}

openpi's clients never reset, so the episode is the session's default task
(`SessionConfig.default_task`); every key that starts with ``observation`` belongs to the
observation map (the image and state aliases of `wcd.serve.inputs` name them). Other fields, openpi's
``prompt`` among them, are ignored.
"""

from __future__ import annotations

from typing import Any

from wcd.serve.core import SessionCore
from wcd.serve.dialect_lingbot import FramePadding
from wcd.serve.inputs import InputReader


def observation_keys(msg: dict[str, Any]) -> list[str]:
    """The flat observation keys of `msg`, in message order."""
    return [k for k in msg if k.startswith("observation")]


class OpenPiDialect:
    """Translates openpi-style infers into calls of the session core.

    Args:
        core: the session's episode and planner.
        inputs: the reader of observations.
        padding: LingBot-VA's zero-frame state: an openpi reply carries no zero frame, so the
            feedback of its chunk must not strip one.
    """

    def __init__(self, core: SessionCore, inputs: InputReader, padding: FramePadding) -> None:
        self.core = core
        self.inputs = inputs
        self.padding = padding

    @staticmethod
    def accepts(msg: dict[str, Any]) -> bool:
        """Whether `msg` holds openpi's flat observation keys."""
        return bool(observation_keys(msg))

    def handle(self, msg: dict[str, Any]) -> dict[str, Any]:
        """Answer an infer with flat observation keys: the chunk as actions [L, A]."""
        core = self.core
        core.check_infer()
        options = core.reply_options(msg)
        observation = None
        if core.first_step:
            source = {k: msg[k] for k in observation_keys(msg)}
            observation = self.inputs.observation(source, first=True)
        actions, summary = core.decide(observation, options)
        self.padding.pending = False
        return {"actions": actions, **summary}
