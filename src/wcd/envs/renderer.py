"""Offscreen RGB rendering of one fixed camera, with fast settings and the right orientation.

MuJoCo's default visual settings cost 60-110 ms per frame at any size on a CPU (Mesa), almost all
of it in the 4096-pixel shadow map and multisampling. With ``fast=True`` the renderer disables
multisampling (``model.vis.quality.offsamples = 0``, which must be set before the GL context is
created) and clears the shadow and reflection flags of the scene: a 64x64 frame then takes about
10 ms.

Orientation: ``mjr_readPixels`` returns rows bottom-up (OpenGL), so every image is flipped
vertically. Meta-World's fixed cameras are also rolled 180 degrees about their optical axis (their
image "up" points down in the world), so for a camera whose up axis has a negative world z
component the image is rotated 180 degrees as well. The result has the world's up at the top of
the image; `project` gives the pixel of a world point under the same convention.
"""

from __future__ import annotations

import atexit
import contextlib
import weakref

import mujoco
import numpy as np

from wcd.envs.gl import RenderBackendError, require_backend

# live renderers, freed at exit before the EGL display is terminated (freeing them later, during
# interpreter teardown, raises from inside the EGL bindings)
_LIVE: weakref.WeakSet[Renderer] = weakref.WeakSet()
_EXIT_HOOK = False


def _close_all() -> None:
    for renderer in list(_LIVE):
        renderer.close()


def _register_exit_hook() -> None:
    # MuJoCo registers eglTerminate at exit when the first context is made; atexit runs
    # handlers last-in first-out, so registering after that context frees ours first
    global _EXIT_HOOK
    if not _EXIT_HOOK:
        atexit.register(_close_all)
        _EXIT_HOOK = True


class Renderer:
    """Renders ``model``/``data`` from the camera `camera` into uint8 [H, W, 3] images.

    One GL context per renderer; textures changed in ``model.tex_data`` after creation are
    re-uploaded with `upload_texture`. Call `close` (or rely on garbage collection) to free it.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str,
        width: int = 64,
        height: int = 64,
        fast: bool = True,
    ) -> None:
        require_backend()
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            names = [model.camera(i).name for i in range(model.ncam)]
            raise ValueError(f"unknown camera {camera!r}; known: {', '.join(names)}")
        self.model = model
        self.camera = camera
        self.cam_id = cam_id
        self.width, self.height, self.fast = int(width), int(height), fast
        # the offscreen buffer must hold the image; these are read when the context is made
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        if fast:
            model.vis.quality.offsamples = 0
        try:
            self._gl = mujoco.GLContext(self.width, self.height)
            self._gl.make_current()
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        except Exception as exc:  # the backend's own errors are cryptic; name the fix
            raise RenderBackendError(
                f"could not create a MuJoCo OpenGL context ({type(exc).__name__}: {exc}); "
                "install libegl1 libegl-mesa0 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa) "
                "and leave MUJOCO_GL unset or set it to egl/osmesa"
            ) from exc
        _register_exit_hook()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        if fast:
            self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = cam_id
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._buf = np.empty((self.height, self.width, 3), dtype=np.uint8)
        _LIVE.add(self)

    def upside_down(self, data: mujoco.MjData) -> bool:
        """Whether the camera's image-up axis points down in the world (needs a 180 rotation)."""
        up = data.cam_xmat[self.cam_id].reshape(3, 3)[:, 1]
        return bool(up[2] < 0)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """The current view as a new uint8 array [H, W, 3], world up at the top."""
        self._gl.make_current()
        mujoco.mjv_updateScene(
            self.model,
            data,
            self._opt,
            self._pert,
            self._cam,
            mujoco.mjtCatBit.mjCAT_ALL,
            self._scene,
        )
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._buf, None, self._rect, self._con)
        if self.upside_down(data):
            return self._buf[:, ::-1].copy()  # flipud (GL rows) then rot180 == fliplr
        return self._buf[::-1].copy()

    def upload_texture(self, tex_id: int) -> None:
        """Send ``model.tex_data`` of texture `tex_id` to the GPU after it was changed."""
        self._gl.make_current()
        mujoco.mjr_uploadTexture(self.model, self._con, tex_id)

    def project(self, data: mujoco.MjData, point: np.ndarray) -> tuple[float, float]:
        """Pixel (column, row) of the world point `point` [3] in images from `render`.

        Pinhole model of MuJoCo's camera (looks along its -z axis, y up), in the same
        orientation as `render` returns; (0, 0) is the top-left pixel's corner.
        """
        pos = data.cam_xpos[self.cam_id]
        rot = data.cam_xmat[self.cam_id].reshape(3, 3)
        local = rot.T @ (np.asarray(point, dtype=np.float64) - pos)
        fovy = np.deg2rad(self.model.cam_fovy[self.cam_id])
        focal = 0.5 * self.height / np.tan(0.5 * fovy)
        x = 0.5 * self.width + focal * local[0] / -local[2]
        y = 0.5 * self.height - focal * local[1] / -local[2]  # row index grows downwards
        if self.upside_down(data):
            x, y = self.width - x, self.height - y
        return float(x), float(y)

    def close(self) -> None:
        """Free the GL resources (idempotent)."""
        if getattr(self, "_con", None) is not None:
            self._gl.make_current()
            self._con.free()
            self._con = None
        if getattr(self, "_gl", None) is not None:
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        # at interpreter shutdown the GL libraries may already be gone
        with contextlib.suppress(Exception):
            self.close()
