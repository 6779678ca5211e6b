"""A backbone whose answers are known in closed form, for exact tests of WCD's mathematics.

Video latents follow a Gaussian-mixture flow: data sum_j pi_j N(mu_j, diag(s_j^2)), base
N(0, I), and the exact (optimal) flow-matching velocity. With one component and isotropic s it is
the Gaussian flow N(mu, s^2 I). Along x_sigma = (1 - sigma) x_data + sigma eps the marginal of
component j is N((1 - sigma) mu_j, (1 - sigma)^2 s_j^2 + sigma^2), so

    E[eps | x, j] = sigma (x - m_j) / var_j,   E[x_data | x, j] = mu_j + (1 - sigma) s_j^2 (x - m_j) / var_j,
    v(x, sigma)   = sum_j w_j(x) (E[eps | x, j] - E[x_data | x, j]),

with w_j(x) the posterior responsibilities. This is the probability-flow velocity of the exact
marginals, so the continuous-time change of variables holds and -log p_data(x) of a sample is
known. The action flow is a Gaussian flow too: a | z_hat ~ N(W vec(z_hat) + b, s_a^2 I).

`LinearWorld` closes the loop for planner tests: the real latent frames after executing a chunk
are an exact linear function of the executed actions (plus optional noise), so imagination and
reality can be compared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from wcd.flow import FlowSchedule
from wcd.wam.protocol import WAMSpec

DEFAULT_VIDEO_SCHEDULE = FlowSchedule(steps=100)
DEFAULT_ACTION_SCHEDULE = FlowSchedule(steps=10)


def gaussian_velocity(
    x: Tensor, sigma: float, mu: Tensor, std: Tensor, log_weights: Tensor
) -> Tensor:
    """Exact flow-matching velocity of a diagonal Gaussian mixture.

    Args:
        x: [N, D] states at sigma.
        mu: [J, D] or [N, J, D] component means of the data distribution.
        std: [J, D] component standard deviations.
        log_weights: [J] log mixture weights (normalized).

    Returns:
        v: [N, D].
    """
    mean = (1.0 - sigma) * mu  # [(N,) J, D]
    var = (1.0 - sigma) ** 2 * std**2 + sigma**2  # [J, D]
    diff = x.unsqueeze(-2) - mean  # [N, J, D]
    log_comp = -0.5 * (diff**2 / var + torch.log(2 * math.pi * var)).sum(-1) + log_weights  # [N, J]
    w = torch.softmax(log_comp, dim=-1).unsqueeze(-1)  # [N, J, 1]
    eps_hat = sigma * diff / var
    data_hat = mu + (1.0 - sigma) * std**2 * diff / var
    return (w * (eps_hat - data_hat)).sum(-2)


def mixture_log_prob(x: Tensor, mu: Tensor, std: Tensor, log_weights: Tensor) -> Tensor:
    """log p_data(x) of the diagonal mixture: x [N, D] -> [N]."""
    diff = x.unsqueeze(-2) - mu
    log_comp = -0.5 * ((diff / std) ** 2 + 2 * torch.log(std) + math.log(2 * math.pi)).sum(-1)
    return torch.logsumexp(log_comp + log_weights, dim=-1)


@dataclass
class GaussianCache:
    """History of the closed-form backbone: committed latents and executed actions."""

    task: str
    latents: list[Tensor] = field(default_factory=list)
    """Committed real latent frames, each [C, 1, 1]."""
    actions: list[Tensor] = field(default_factory=list)
    """Executed action chunks, each [L', A]."""


@dataclass
class GaussianActionCondition:
    """The action flow's target mean for each candidate: [N, L * A]."""

    mean: Tensor


class GaussianFlowWAM:
    """A `WorldActionModel` with closed-form video and action flows.

    Args:
        mu: [J, D] video component means, D = K * C.
        std: [J, D] (or broadcastable) video component standard deviations.
        weights: [J] mixture weights (default uniform).
        frames: K, latent frames per chunk (D must be divisible by K).
        action_shape: (L, A).
        action_std: s_a, the action flow's data standard deviation.
        history_gain: the video mean moves by history_gain * (last committed latent frame), so the
            cache matters (0 keeps the video distribution fixed).
        video_schedule, action_schedule: Euler schedules.
        seed: seeds the action map W, b.
    """

    def __init__(
        self,
        mu: Tensor,
        std: Tensor | float,
        *,
        weights: Tensor | None = None,
        frames: int = 1,
        action_shape: tuple[int, int] = (4, 2),
        action_std: float = 0.1,
        history_gain: float = 0.0,
        video_schedule: FlowSchedule = DEFAULT_VIDEO_SCHEDULE,
        action_schedule: FlowSchedule = DEFAULT_ACTION_SCHEDULE,
        seed: int = 0,
    ) -> None:
        mu = torch.as_tensor(mu, dtype=torch.float64)
        if mu.ndim == 1:
            mu = mu.unsqueeze(0)
        j, d = mu.shape
        if d % frames:
            raise ValueError(f"latent size {d} is not divisible by frames={frames}")
        self.mu = mu
        self.std = torch.broadcast_to(torch.as_tensor(std, dtype=torch.float64), (j, d)).clone()
        w = (
            torch.full((j,), 1.0 / j, dtype=torch.float64)
            if weights is None
            else torch.as_tensor(weights, dtype=torch.float64)
        )
        self.log_weights = torch.log(w / w.sum())
        self.history_gain = history_gain
        self.action_std = action_std
        self._spec = WAMSpec(
            name="gaussian-flow",
            latent_shape=(frames, d // frames, 1, 1),
            action_shape=action_shape,
            frame_shape=(d // frames,),
            video_schedule=video_schedule,
            action_schedule=action_schedule,
        )
        g = torch.Generator().manual_seed(seed)
        la = action_shape[0] * action_shape[1]
        self.action_map = torch.randn(la, d, generator=g, dtype=torch.float64) / math.sqrt(d)
        self.action_bias = 0.1 * torch.randn(la, generator=g, dtype=torch.float64)
        # computed once: a solver per call can differ in the last bits between calls
        self._action_pinv = torch.linalg.pinv(self.action_map)

    @property
    def spec(self) -> WAMSpec:
        return self._spec

    @property
    def dim(self) -> int:
        return int(self.mu.shape[1])

    # -- closed forms -----------------------------------------------------------------------
    def video_mean(self, cache: GaussianCache) -> Tensor:
        """[J, D] component means given the history."""
        if self.history_gain == 0.0 or not cache.latents:
            return self.mu
        last = cache.latents[-1].flatten().to(torch.float64)
        frames = self.spec.latent_shape[0]
        return self.mu + self.history_gain * last.repeat(frames)

    def log_prob(self, cache: GaussianCache, z: Tensor) -> Tensor:
        """log p_data(z | C) of latent chunks z [N, K, C, 1, 1] -> [N] (the exact surprisal is -this)."""
        return mixture_log_prob(
            z.flatten(1).to(torch.float64), self.video_mean(cache), self.std, self.log_weights
        )

    # -- protocol -----------------------------------------------------------------------------
    def reset(self, task: str) -> GaussianCache:
        return GaussianCache(task=task)

    def encode(self, frames: np.ndarray | Tensor) -> Tensor:
        x = torch.as_tensor(np.asarray(frames), dtype=torch.float64)
        if x.ndim != 2 or x.shape[1] != self.spec.frame_shape[0]:
            raise ValueError(
                f"frames must be [T, {self.spec.frame_shape[0]}], got {tuple(x.shape)}"
            )
        return x[:, :, None, None]

    def commit(
        self,
        cache: GaussianCache,
        latents: Tensor,
        state: Tensor | None,
        executed_actions: Tensor | None,
    ) -> GaussianCache:
        new = GaussianCache(
            task=cache.task, latents=list(cache.latents), actions=list(cache.actions)
        )
        new.latents.extend(latents.detach().to(torch.float64))
        if executed_actions is not None:
            new.actions.append(executed_actions.detach().to(torch.float64))
        return new

    def video_velocity(self, cache: GaussianCache, x: Tensor, sigma: float) -> Tensor:
        v = gaussian_velocity(
            x.flatten(1), sigma, self.video_mean(cache), self.std, self.log_weights
        )
        return v.to(x.dtype).view_as(x)

    def prepare_actions(self, cache: GaussianCache, video: Tensor) -> GaussianActionCondition:
        mean = video.flatten(1).to(torch.float64) @ self.action_map.T + self.action_bias
        return GaussianActionCondition(mean=mean)

    def action_velocity(
        self, condition: GaussianActionCondition, x: Tensor, sigma: float
    ) -> Tensor:
        mean = condition.mean.unsqueeze(1)  # [N, J = 1, L * A]
        std = torch.full_like(condition.mean[:1], self.action_std)
        v = gaussian_velocity(x.flatten(1), sigma, mean, std, torch.zeros(1, dtype=torch.float64))
        return v.to(x.dtype).view_as(x)

    def actions_to_latents(self, actions: Tensor) -> Tensor:
        """The latent chunk whose mean action is `actions` (least squares): [N, L, A] -> [N, K, C, 1, 1]."""
        target = actions.flatten(1).to(torch.float64) - self.action_bias
        z = target @ self._action_pinv.T
        return z.view(-1, *self.spec.latent_shape)


class LinearWorld:
    """A simulator for the closed-form backbone: reality is the latent the actions imply.

    After executing chunk a, the K real frames are `model.actions_to_latents(a)` plus Gaussian
    noise of std `noise`; so the imagination is audited exactly, and candidates whose actions
    deviate from their own imagined video get a larger backward error.
    """

    def __init__(self, model: GaussianFlowWAM, noise: float = 0.0, seed: int = 0) -> None:
        self.model = model
        self.noise = noise
        self.rng = np.random.default_rng(seed)

    def initial_frames(self) -> np.ndarray:
        """[1, C] the first observation."""
        return self.rng.normal(size=(1, self.model.spec.frame_shape[0]))

    def execute(self, actions: Tensor) -> np.ndarray:
        """Real key frames [K, C] after executing actions [L, A]."""
        z = self.model.actions_to_latents(actions.unsqueeze(0))[0, :, :, 0, 0].numpy()
        return z + self.noise * self.rng.normal(size=z.shape)
