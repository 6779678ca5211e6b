"""Meta-World's scripted expert policies, addressed by WCD task name."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from wcd.envs.tasks import metaworld_name

if TYPE_CHECKING:
    from metaworld.policies.policy import Policy

Expert = Callable[[np.ndarray], np.ndarray]


def make_expert(task: str) -> Expert:
    """The scripted expert of `task`: privileged observation [39] -> action float32 [4].

    The experts are state-feedback controllers: they read object and goal positions from the
    observation every step, so they keep correcting after a perturbation.
    """
    from metaworld.policies import ENV_POLICY_MAP

    # the map's values are concrete subclasses of the abstract `Policy`
    make_policy: Callable[[], Policy] = ENV_POLICY_MAP[metaworld_name(task)]
    policy = make_policy()

    def act(obs: np.ndarray) -> np.ndarray:
        with warnings.catch_warnings():
            # the experts' gains saturate by design; Meta-World warns on every clipped action
            warnings.simplefilter("ignore", UserWarning)
            action = policy.get_action(obs)
        return np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)

    return act
