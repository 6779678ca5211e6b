"""`DataConfig`: which features of a LeRobot v3.0 dataset training reads (``--dataset.*``)."""

from __future__ import annotations

from dataclasses import dataclass

IMAGE_DEFAULT = "observation.image"
IMAGES_PREFIX = "observation.images."


@dataclass(frozen=True)
class DataConfig:
    """The feature keys `wcd.data.DemoDataset` reads; the defaults are LeRobot's names."""

    image_key: str = ""
    """The camera feature (``image`` or ``video`` dtype). Empty: a wcd dataset's own camera, else
    ``observation.image``, else the first ``observation.images.*`` feature."""
    state_key: str = "observation.state"
    """The proprioception feature (a float vector per frame)."""
    action_key: str = "action"
    """The action feature (a float vector per frame: the action taken after that frame)."""
