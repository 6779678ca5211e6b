"""WCD's planner behind LeRobot's policy calls, without LeRobot: what `modeling_wcd` wraps.

LeRobot's evaluation loop (``lerobot-eval``) owns the episode: it resets the policy, then asks
``select_action(batch)`` once per control step with the observation it just saw. `LeRobotPlanner`
answers from WCD's planner through `wcd_client.stepwise.StepwiseAgent`: the first observation of
an episode starts it, N candidates are sampled and ranked per chunk, the chosen chunk is served
one action at a time, and the observations that arrive while it runs are its real frames, which
audit the imagination (and train the online predictor) when the next chunk is chosen. This is
the audit LeRobot's loop makes possible without any change to it.

A batch is LeRobot's: ``observation.image`` float [B, 3, H, W] in [0, 1] (or uint8 [B, H, W, 3]),
``observation.state`` [B, S], ``task`` list[str] (the task's instruction or name). A backbone
that composes several cameras (LingBot-VA) reads its own camera keys instead and needs no state;
one whose actions live in its own units has them mapped to the robot's before they are served.
One planner runs one episode at a time, so B must be 1 (``--eval.batch_size=1``), as for
LeRobot's own LingBot-VA.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from wcd.planner import Planner, PlannerConfig
from wcd.rollout.agents import PlannerAgent
from wcd.wam.protocol import ObservationComposer, RobotActionTransform, WorldActionModel
from wcd_client.stepwise import StepwiseAgent

IMAGE_KEY = "observation.image"
STATE_KEY = "observation.state"


def task_resolver(
    known: tuple[str, ...], descriptions: Mapping[str, str] | None = None
) -> Callable[[str], str]:
    """A map from what LeRobot's batch says (a task name, ``name-v3``, wcd's instruction, or a
    description of `descriptions`: Meta-World name -> text) to a task the backbone knows. A text
    several tasks share (LeRobot 0.6 describes push and push-back alike) names the one of them
    the backbone knows; where it knows several, the text is refused as ambiguous."""
    from wcd.envs.tasks import INSTRUCTIONS

    by_text: dict[str, list[str]] = {}
    for name, text in (*INSTRUCTIONS.items(), *(descriptions or {}).items()):
        names = by_text.setdefault(text.strip().lower(), [])
        if name.removesuffix("-v3") not in names:
            names.append(name.removesuffix("-v3"))

    def resolve(said: str) -> str:
        text = said.strip()
        name = text.lower().removesuffix("-v3")
        if name in known:
            return name
        candidates = [n for n in by_text.get(text.lower(), []) if n in known]
        if len(candidates) > 1:
            raise ValueError(
                f"the batch's task {said!r} describes several of the backbone's tasks "
                f"({', '.join(candidates)}); send the task's name instead"
            )
        if not candidates:
            raise ValueError(
                f"the batch's task {said!r} is none of the backbone's tasks "
                f"({', '.join(known)}) nor one of their instructions"
            )
        return candidates[0]

    return resolve


def _image_tensor(image: Any) -> torch.Tensor:
    """Row 0 of a batch's image (float [1, 3, H, W] in [0, 1], or uint8 [1, H, W, 3]) as float
    [1, 3, H, W] in [0, 1]; a ValueError for any other layout or a non-finite value."""
    x = torch.as_tensor(image).detach().cpu()  # LeRobot moves batches to --policy.device
    if x.ndim != 4 or x.shape[0] != 1:
        raise ValueError(f"an image batch must be [1, ...], got {tuple(x.shape)}")
    if x.dtype == torch.uint8:
        if x.shape[-1] != 3:
            raise ValueError(f"a uint8 image must be [1, H, W, 3], got {tuple(x.shape)}")
        x = x.permute(0, 3, 1, 2).float() / 255.0
    elif x.shape[1] != 3:
        raise ValueError(f"a float image must be [1, 3, H, W], got {tuple(x.shape)}")
    x = x.float()
    if not torch.isfinite(x).all():
        raise ValueError("the image holds non-finite values")
    lo, hi = float(x.min()), float(x.max())
    if lo < -FLOAT_RANGE_SLACK or hi > 1 + FLOAT_RANGE_SLACK:  # clamped, it would be near white
        raise ValueError(
            f"a float image must lie in [0, 1], got values in [{lo:.3g}, {hi:.3g}] "
            "(pixels 0-255 not divided by 255?)"
        )
    return x


FLOAT_RANGE_SLACK = 0.01
"""How far a float image may stray outside [0, 1] (a resize's overshoot) before it is refused."""


def _to_uint8(x: torch.Tensor) -> np.ndarray:
    """float [1, 3, H, W] in [0, 1] -> uint8 [H, W, 3]."""
    return (x[0].clamp(0, 1) * 255.0).round().to(torch.uint8).permute(1, 2, 0).numpy()


def image_from_batch(image: Any) -> np.ndarray:
    """Row 0 of a batch's image as uint8 [H, W, 3], at its own size (for a backbone that
    composes its cameras itself, `ObservationComposer`)."""
    return _to_uint8(_image_tensor(image))


def frame_from_batch(image: Any, shape: tuple[int, ...], resize: bool) -> np.ndarray:
    """Row 0 of a batch's image (float [1, 3, H, W] in [0, 1], or uint8 [1, H, W, 3]) as the
    backbone's uint8 [h, w, 3] frame; resized (area) to it when `resize`, else a ValueError."""
    x = _image_tensor(image)
    h, w = shape[0], shape[1]
    if tuple(x.shape[-2:]) != (h, w):
        if not resize:
            raise ValueError(
                f"the backbone takes {h}x{w} frames, the batch has "
                f"{x.shape[-2]}x{x.shape[-1]}: render at the backbone's size or resize"
            )
        x = F.interpolate(x, size=(h, w), mode="area")
    return _to_uint8(x)


class LeRobotPlanner:
    """One WCD planner answering LeRobot's ``select_action`` / ``predict_action_chunk``.

    Args:
        model: the backbone. A backbone whose actions live in units of its own
            (`RobotActionTransform`, LingBot-VA's quantile-normalized ones) has every served
            action mapped to the robot's units; one that composes its cameras itself
            (`ObservationComposer`) gets the batch's images under its `observation_keys`, at
            their own size; one that takes no proprioception (state_dim 0) needs no state.
        config: the planner's settings (N, selector, predictor, seed).
        resolve_task: batch task text -> a task the backbone knows (`task_resolver`).
        resize: resize frames of another size to the backbone's (else refuse them).
        image_key, state_key: the batch's features.
    """

    def __init__(
        self,
        model: WorldActionModel,
        config: PlannerConfig,
        resolve_task: Callable[[str], str],
        resize: bool = True,
        image_key: str = IMAGE_KEY,
        state_key: str = STATE_KEY,
    ) -> None:
        self.model = model
        self.units = model if isinstance(model, RobotActionTransform) else None
        self.composer = model if isinstance(model, ObservationComposer) else None
        self.planner = Planner(model, config)
        self.agent = PlannerAgent(self.planner)
        self.driver = StepwiseAgent(self.agent)
        self.resolve_task = resolve_task
        self.resize, self.image_key, self.state_key = resize, image_key, state_key
        self.episode_seed = int(config.seed)
        self._episodes = 0
        self._warned_resize = False

    def reset(self) -> None:
        """Episode over (LeRobot calls this before every rollout); the next batch starts one."""
        if self.driver.started:
            self._episodes += 1
        self.driver.reset()

    def select_action(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """The action [1, A] to execute after the batch's observation."""
        task, image, state = self._read(batch)
        seed = self.episode_seed + self._episodes
        # LeRobot's loop runs the policy under inference mode; the flow surprisal takes
        # vector-Jacobian products of the video velocity, so gradients are back on here
        with torch.inference_mode(False), torch.enable_grad():
            action = self.driver.step(task, seed, image, state)
        return self._served(action)[None]

    def predict_action_chunk(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """The actions [1, k, A] to execute, one per step, before the next observation is
        due: the rest of the chunk this observation falls in (the whole chosen chunk at a
        decision step). The caller must then send the observation after the last of them."""
        first = self.select_action(batch)[0]
        rest = self.driver.take_rest()  # the chunk is the caller's to execute now
        return torch.stack([first, *(self._served(a) for a in rest)])[None]

    def _served(self, action: np.ndarray) -> torch.Tensor:
        """A planner action [A] as the environment executes it (float32, robot units). The
        planner keeps its own units: what it commits is the chunk it chose."""
        action = np.asarray(action, dtype=np.float32)
        if self.units is not None:
            action = np.asarray(self.units.to_robot_actions(action), dtype=np.float32)
        if not np.isfinite(action).all():
            raise ValueError(f"the backbone's action holds non-finite values: {action}")
        return torch.from_numpy(action)

    @property
    def decisions(self) -> list[Any]:
        """The running (or last) episode's decision logs (`wcd.rollout.agents.DecisionLog`)."""
        return self.agent.decisions

    def _read(self, batch: Mapping[str, Any]) -> tuple[str, np.ndarray, np.ndarray]:
        spec = self.model.spec
        cameras = self.composer.observation_keys if self.composer is not None else (self.image_key,)
        needed = [*cameras, *((self.state_key,) if spec.state_dim else ())]
        missing = [k for k in needed if k not in batch]
        if missing:
            raise KeyError(f"the batch lacks {missing}; it has {sorted(batch)}")
        tasks = batch.get("task")
        if isinstance(tasks, str):
            tasks = [tasks]
        if not tasks or len(tasks) != 1:
            raise ValueError(
                "one episode at a time: run lerobot-eval with --eval.batch_size=1 "
                f"(this batch holds {len(tasks) if tasks else 0} tasks)"
            )
        if self.composer is not None:
            images = {k: image_from_batch(batch[k]) for k in cameras}
            frame = np.asarray(self.composer.compose_observation(images))
        else:
            frame = frame_from_batch(batch[self.image_key], spec.frame_shape, self.resize)
            self._warn_resized(tuple(torch.as_tensor(batch[self.image_key]).shape))
        if not spec.state_dim:
            return self.resolve_task(str(tasks[0])), frame, np.zeros(0, np.float32)
        state = torch.as_tensor(batch[self.state_key]).detach().cpu().float()
        if state.ndim != 2 or state.shape[0] != 1:
            raise ValueError(f"the state batch must be [1, S], got {tuple(state.shape)}")
        if state.shape[1] != spec.state_dim:
            raise ValueError(f"the backbone takes states of {spec.state_dim}, got {state.shape[1]}")
        return self.resolve_task(str(tasks[0])), frame, state[0].numpy()

    def _warn_resized(self, raw: tuple[int, ...]) -> None:
        shape = self.model.spec.frame_shape[:2]
        if not self._warned_resize and shape not in (raw[1:3], raw[2:4]):
            warnings.warn(
                f"frames of {raw} are resized to the backbone's {shape}; a backbone sees "
                "best what it was trained on (its camera, at its size)",
                RuntimeWarning,
                stacklevel=4,
            )
            self._warned_resize = True
