"""Shared fixtures: closed-form backbones whose answers are known exactly."""

from __future__ import annotations

import importlib.util
import os

import pytest

# Ray on Linux turns a loopback node address into the machine's outward one; this switch (read
# when ray is imported, inherited by its workers) keeps every node a test starts on 127.0.0.1
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

# Robot-side installs have no torch (scripts/check_pythons.sh runs the `torch_free` tests in such
# venvs); every pytest run loads this file, so it may import torch only where torch is installed.
if importlib.util.find_spec("torch") is not None:
    import torch

    from wcd.flow import FlowSchedule
    from wcd.testing import GaussianFlowWAM


def mixture_backbone(steps: int = 50, **kwargs) -> GaussianFlowWAM:
    """A two-component, anisotropic Gaussian mixture over D = 8 (K = 2 frames of C = 4).

    Its velocity is non-linear and its Jacobian non-diagonal, so the divergence varies between
    candidates and Hutchinson probes have a real variance.
    """
    d = 8
    mu = torch.stack([torch.linspace(-1, 1, d), -torch.linspace(-1, 1, d)]) * 1.5
    std = torch.stack([torch.linspace(0.2, 0.6, d), torch.linspace(0.6, 0.2, d)])
    return GaussianFlowWAM(mu=mu, std=std, frames=2, video_schedule=FlowSchedule(steps), **kwargs)


@pytest.fixture
def mixture() -> GaussianFlowWAM:
    return mixture_backbone()


def noise(n: int, shape: tuple[int, ...], seed: int) -> torch.Tensor:
    """[n, *shape] float64 standard normal noise."""
    return torch.randn(
        (n, *shape), generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )
