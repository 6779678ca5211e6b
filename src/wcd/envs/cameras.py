"""The fixed cameras a Meta-World scene is rendered from, and the two wcd adds to every model.

Meta-World's own models define ``corner``, ``corner2``, ``corner3`` and ``topview`` (3.1.1 also
``corner4``). wcd adds, where a model lacks them:

- ``corner4``: LeRobot's Meta-World view (``corner2`` moved to `LEROBOT_CAMERA_POS`), exactly as
  Meta-World 3.1.1 defines it, so that 3.0.0 (LeRobot 0.6's pin) renders it too;
- ``workspace``: a closer view of where the objects are. ``corner3`` frames the whole table and
  much floor, so at 64x64 a puck or a peg is a few pixels; ``workspace`` looks at the region the
  tasks' objects and goals occupy (x in [-0.35, 0.2], y in [0.4, 0.95] metres, the table top up
  to 0.35 m) from the front right, and shows each object about twice as wide (four times the
  pixels).
"""

from __future__ import annotations

import mujoco
import numpy as np

CAMERAS: tuple[str, ...] = ("corner", "corner2", "corner3", "corner4", "topview", "workspace")
"""Every camera an `EnvConfig` may name."""

LEROBOT_CAMERA_POS = (0.75, 0.075, 0.7)
"""Where LeRobot's Meta-World environment moves ``corner2`` to; Meta-World 3.1.1 ships that view
as ``corner4``, 3.0.0 (LeRobot 0.6's pin) does not."""

WORKSPACE_CAMERA_POS = (0.7, 0.2, 0.8)
"""Where the ``workspace`` camera stands, metres (world frame)."""
WORKSPACE_CAMERA_TARGET = (-0.05, 0.7, 0.1)
"""The point the ``workspace`` camera looks at, metres: the middle of the objects' region."""
WORKSPACE_CAMERA_FOVY = 42.0
"""The ``workspace`` camera's vertical field of view, degrees."""


def look_at(position: tuple[float, ...], target: tuple[float, ...]) -> np.ndarray:
    """MuJoCo's ``xyaxes`` of a camera at `position` looking at `target`, image up towards world
    +z: float64 [6], the camera's x axis (image right) then its y axis (image up)."""
    forward = np.asarray(target, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    norm = np.linalg.norm(forward)
    if norm == 0.0:
        raise ValueError("a camera cannot look at the point it stands on")
    forward /= norm
    right = np.cross(forward, (0.0, 0.0, 1.0))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("a camera looking straight up or down has no image 'up' towards +z")
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.concatenate([right, up])


def _missing_beside(spec: mujoco.MjSpec, name: str, anchor: str) -> mujoco.MjsCamera | None:
    """The camera `anchor` that a missing camera `name` is derived from; None if the model
    already has `name`."""
    if spec.camera(name) is not None:
        return None
    camera = spec.camera(anchor)
    if camera is None:
        raise ValueError(f"the Meta-World model has no {anchor} camera to derive {name} from")
    return camera


def ensure_corner4(spec: mujoco.MjSpec) -> None:
    """Add ``corner4`` to a Meta-World model spec that lacks it (Meta-World before 3.1.1): at
    `LEROBOT_CAMERA_POS`, oriented and framed as ``corner2``, exactly as 3.1.1 defines it."""
    corner2 = _missing_beside(spec, "corner4", "corner2")
    if corner2 is None:
        return
    camera = corner2.parent.add_camera(
        name="corner4", pos=list(LEROBOT_CAMERA_POS), fovy=corner2.fovy, mode=corner2.mode
    )
    camera.quat = corner2.quat.copy()
    camera.alt = corner2.alt


def ensure_workspace_camera(spec: mujoco.MjSpec) -> None:
    """Add the ``workspace`` camera (see the module docstring) beside ``corner3``, where the
    model lacks one."""
    corner3 = _missing_beside(spec, "workspace", "corner3")
    if corner3 is None:
        return
    camera = corner3.parent.add_camera(
        name="workspace", pos=list(WORKSPACE_CAMERA_POS), fovy=WORKSPACE_CAMERA_FOVY
    )
    camera.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    camera.alt.xyaxes = look_at(WORKSPACE_CAMERA_POS, WORKSPACE_CAMERA_TARGET)


def add_cameras(spec: mujoco.MjSpec) -> None:
    """Every camera of `CAMERAS` that the model lacks: ``corner4`` and ``workspace``."""
    ensure_corner4(spec)
    ensure_workspace_camera(spec)
