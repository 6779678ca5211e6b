"""Headless backends: EGL or the OSMesa fallback, and a clear error when neither works."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

_RENDER = """
import numpy as np, wcd.envs as E, os
img = E.MetaWorldEnv("reach").reset(seed=0)[0]["image"]
print(os.environ["MUJOCO_GL"], float(img.std()))
"""

_NO_BACKEND = """
import wcd.envs as E
E.MetaWorldEnv("reach", image=False).reset(seed=0)  # state-only use still works
try:
    E.MetaWorldEnv("reach")
except E.RenderBackendError as exc:
    print("ERROR", exc)
"""


def _run(code: str, **env: str) -> str:
    base = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    proc = subprocess.run(
        [sys.executable, "-c", code],
        env={**base, **env},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


@pytest.mark.integration
def test_osmesa_fallback_renders() -> None:
    backend, std = _run(_RENDER, MUJOCO_GL="osmesa").split()
    assert backend == "osmesa" and float(std) > 10


@pytest.mark.integration
def test_backend_is_chosen_when_unset() -> None:
    backend, std = _run(_RENDER).split()
    assert backend in ("egl", "osmesa") and float(std) > 10


@pytest.mark.integration
def test_no_backend_names_the_debian_packages() -> None:
    # glfw needs a display, which a headless machine does not have
    out = _run(_NO_BACKEND, WCD_GL_BACKENDS="glfw", DISPLAY="")
    assert out.startswith("ERROR no headless OpenGL backend")
    for package in ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libosmesa6"):
        assert package in out
