"""Headless OpenGL backend selection for MuJoCo rendering.

MuJoCo picks its OpenGL backend once, when ``mujoco`` is first imported, from the ``MUJOCO_GL``
environment variable (and PyOpenGL fixes its platform on first import too), so a failed backend
cannot be swapped for another inside the same process. `select_backend` therefore probes each
candidate in a short child process, EGL first and OSMesa second, and sets ``MUJOCO_GL`` to the
first that renders. It must run before anything imports mujoco; ``import wcd.envs`` does it.

The probe result is stored in the environment, so worker processes inherit it without probing
again. If the user already set ``MUJOCO_GL``, it is respected and nothing is probed;
``WCD_GL_BACKENDS`` (default ``egl,osmesa``) sets which backends are tried, in order.
"""

from __future__ import annotations

import os
import subprocess
import sys

# backend -> the Debian packages it needs (named in the error message when none works)
BACKEND_PACKAGES: dict[str, str] = {
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri",
    "osmesa": "libosmesa6",
}

_PROBE = (
    "import mujoco, numpy as np\n"
    "ctx = mujoco.GLContext(8, 8)\n"
    "ctx.make_current()\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>')\n"
    "con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)\n"
    "ctx.free()\n"
)

# set when no backend works; raised by `require_backend` (rendering) rather than at import, so
# code that never renders (state-only rollouts, dataset reading) still works on such a machine
_FAILURE: str | None = None


class RenderBackendError(RuntimeError):
    """No headless OpenGL backend is usable; the message names the Debian packages to install."""


def _probe(backend: str, timeout: float = 60.0) -> str | None:
    """Try to create a GL context with `backend` in a child process; None on success, else why."""
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return f"{backend}: timed out creating a context"
    if proc.returncode == 0:
        return None
    lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
    return f"{backend}: {lines[-1] if lines else f'exit status {proc.returncode}'}"


def select_backend() -> str | None:
    """Set ``MUJOCO_GL`` to a working headless backend (EGL, then OSMesa) and return its name.

    Returns the user's own ``MUJOCO_GL`` untouched when set, and None when mujoco was already
    imported (too late to choose) or when no backend works (then `require_backend` raises).
    """
    global _FAILURE
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    if "mujoco" in sys.modules:
        _FAILURE = (
            "mujoco was imported before wcd.envs with MUJOCO_GL unset, so no headless backend "
            "could be chosen; import wcd.envs first or set MUJOCO_GL=egl (or osmesa)"
        )
        return None
    reasons = []
    candidates = os.environ.get("WCD_GL_BACKENDS", ",".join(BACKEND_PACKAGES))
    for backend in (b.strip().lower() for b in candidates.split(",") if b.strip()):
        why = _probe(backend)
        if why is None:
            os.environ["MUJOCO_GL"] = backend
            return backend
        reasons.append(why)
    packages = " ".join(BACKEND_PACKAGES.values())
    _FAILURE = (
        "no headless OpenGL backend works for MuJoCo rendering "
        f"({'; '.join(reasons)}). Install the Debian packages: apt-get install {packages} "
        "(EGL needs libegl1 libegl-mesa0 libgl1-mesa-dri; the OSMesa fallback needs libosmesa6)"
    )
    # keep mujoco importable for state-only use: rendering then fails with the message above
    os.environ["MUJOCO_GL"] = "disable"
    return None


def require_backend() -> None:
    """Raise `RenderBackendError` with an actionable message if rendering cannot work."""
    if _FAILURE is not None:
        raise RenderBackendError(_FAILURE)
    if os.environ.get("MUJOCO_GL", "").lower() in ("", "disable", "disabled", "off", "0"):
        raise RenderBackendError(
            "MUJOCO_GL is not set to a headless backend; set MUJOCO_GL=egl (Debian packages "
            f"{BACKEND_PACKAGES['egl']}) or MUJOCO_GL=osmesa ({BACKEND_PACKAGES['osmesa']})"
        )
