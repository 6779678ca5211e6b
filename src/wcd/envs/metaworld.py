"""A Gymnasium environment for any of the 50 Meta-World v3 tasks, rendered from a fixed camera.

Observation (``gymnasium.spaces.Dict``):

- ``image``: uint8 [H, W, 3], the camera's view after the step (world up at the top),
- ``state``: float32 [4], proprioception: hand position xyz (metres) and gripper opening in [0, 1].

With ``observation_names="lerobot"`` the same two entries are named as in LeRobot's Meta-World
environment: ``pixels`` and ``agent_pos``.

Action: float32 [4] in [-1, 1]: hand displacement xyz (1 = 1 cm per step) and gripper effort.

``info`` carries ``is_success``, ``task``, ``instruction``, ``scene``, ``seed``, ``step`` and
``privileged_obs`` (Meta-World's 39-dimensional state, what the scripted experts read); the reset
info also carries ``randomization``, the record of the scene drawn for the episode.

Each ``reset(seed=s)`` gives a seeded random initial state (object and goal placement) and, for a
hard scene, a seeded randomized scene; ``reset()`` without a seed draws the episode seed from the
environment's own generator. ``reset(options={"scene": "hard"})`` overrides the configured scene
for one episode. An episode ends with ``terminated`` on success (if `terminate_on_success`) and
``truncated`` at the step budget.

Rendering follows Gymnasium: ``render()`` returns the camera image of the current state with
``render_mode="rgb_array"`` and None with ``render_mode=None`` (the default of
``gymnasium.make``; a directly built `MetaWorldEnv` renders, as wcd's episode loop expects).
The image in the observation does not depend on the render mode (`EnvConfig.image` decides).

Where the task's goal is only a site (`GOAL_MARKER_TASKS`), the goal is drawn as a sphere of
radius `goal_marker_size`. Snapshot/restore (`snapshot`, `restore`) and `step_chunk` make the
branching API; see `wcd.envs.branching` and `wcd.envs.chunk`.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from wcd.base.scenes import scene_strength
from wcd.envs import branching
from wcd.envs.cameras import CAMERAS, add_cameras
from wcd.envs.chunk import ChunkResult, execute_chunk
from wcd.envs.randomize import (
    EASY_SCENE,
    HardSceneConfig,
    SceneApplier,
    add_distractor_bodies,
    draw_scene,
    gaussian_blur,
)
from wcd.envs.renderer import Renderer
from wcd.envs.tasks import GOAL_MARKER_TASKS, canonical_task, instruction, metaworld_name

OBSERVATION_NAMES: dict[str, tuple[str, str]] = {
    "wcd": ("image", "state"),
    # as LeRobot's Meta-World environment names them (its obs_type "pixels_agent_pos")
    "lerobot": ("pixels", "agent_pos"),
}
"""The keys of the observation's camera image and proprioception, per naming convention."""


@dataclass(frozen=True)
class EnvConfig:
    """How a Meta-World environment is observed and scored."""

    camera: str = "corner3"
    """Fixed camera: corner, corner2, corner3, corner4, topview or workspace (corner3 frames the
    table; workspace, closer, the objects: `wcd.envs.cameras`)."""
    width: int = 64
    """Image width, pixels."""
    height: int = 64
    """Image height, pixels."""
    fast_render: bool = True
    """No multisampling, shadows or reflections: about 10 ms per 64x64 frame instead of 80."""
    image: bool = True
    """Render an image every step (off: state-only observations, for expert statistics)."""
    max_steps: int = 300
    """Step budget of an episode; the episode is truncated after this many steps."""
    terminate_on_success: bool = True
    """End the episode (terminated=True) at the first step that succeeds."""
    goal_marker: bool = True
    """Draw site-only goals (reach, push, pick-place, ...) as a visible sphere."""
    goal_marker_size: float = 0.04
    """Radius of the goal marker, metres (Meta-World's own goal site is 1-2 cm)."""
    goal_marker_rgba: tuple[float, ...] = (0.1, 0.9, 0.1, 1.0)
    """Colour of the goal marker, RGBA in [0, 1]."""
    scene: Literal["easy", "hard"] = "easy"
    """Scene of every episode unless reset(options={'scene': ...}) says otherwise."""
    hard: HardSceneConfig = field(default_factory=HardSceneConfig)
    """Factors and ranges of hard scenes."""
    strongest: float = 1.0
    """The strongest scene strength an episode may ask for (``hard@S`` with S up to this;
    `HardSceneConfig.at_strength`): the environment adds the distractor bodies it needs."""
    observation_names: Literal["wcd", "lerobot"] = "wcd"
    """Keys of the observation: wcd (image, state) or lerobot (pixels, agent_pos)."""

    def __post_init__(self) -> None:
        if self.camera not in CAMERAS:
            raise ValueError(f"unknown camera {self.camera!r}; choose one of {', '.join(CAMERAS)}")
        if self.scene not in ("easy", "hard"):
            raise ValueError(f"scene must be 'easy' or 'hard', got {self.scene!r}")
        if not (np.isfinite(self.strongest) and self.strongest >= 1.0):
            raise ValueError(f"strongest must be a strength >= 1, got {self.strongest}")
        if self.width < 1 or self.height < 1 or self.max_steps < 1:
            raise ValueError("width, height and max_steps must be positive")
        if self.observation_names not in OBSERVATION_NAMES:
            raise ValueError(
                f"observation_names must be one of {', '.join(OBSERVATION_NAMES)}, "
                f"got {self.observation_names!r}"
            )


@functools.cache
def _raw_class(task: str, n_distractors: int) -> type:
    """Meta-World's environment class for `task`, built with `n_distractors` extra bodies."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    base = ALL_V3_ENVIRONMENTS[metaworld_name(task)]

    def _initialize_simulation(self: Any) -> tuple[mujoco.MjModel, mujoco.MjData]:
        spec = mujoco.MjSpec.from_file(self.fullpath)
        add_cameras(spec)
        add_distractor_bodies(spec, n_distractors)
        model = spec.compile()
        return model, mujoco.MjData(model)

    return type(f"WCD{base.__name__}", (base,), {"_initialize_simulation": _initialize_simulation})


def _make_raw(task: str, n_distractors: int) -> Any:
    """A bare Meta-World env with seeded random initial states and the goal in the observation."""
    raw = _raw_class(task, n_distractors)()
    raw._partially_observable = False  # the goal position is part of the expert's observation
    raw._freeze_rand_vec = False  # a new object/goal placement at every reset ...
    raw.seeded_rand_vec = True  # ... drawn from the env's seeded generator
    # the observation space depends on partial observability and is a cached property
    raw.__dict__.pop("sawyer_observation_space", None)
    raw._set_task_called = True
    return raw


class MetaWorldEnv(gym.Env):
    """One Meta-World v3 task as a Gymnasium environment (see the module docstring)."""

    # gym.Env declares `metadata` as an instance attribute, so it cannot be a ClassVar here
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 80}  # noqa: RUF012

    def __init__(
        self,
        task: str = "reach",
        config: EnvConfig | None = None,
        render_mode: str | None = "rgb_array",
        **overrides: Any,
    ) -> None:
        """Args:
        task: a Meta-World task name (``reach`` or ``reach-v3``).
        config: the environment's config; keyword `overrides` replace its fields.
        render_mode: ``rgb_array`` (``render()`` returns the camera image) or None
            (``render()`` returns None).
        """
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.task = canonical_task(task)
        base = config if config is not None else EnvConfig()
        if "hard" in overrides and isinstance(overrides["hard"], dict):
            overrides["hard"] = HardSceneConfig(**overrides["hard"])
        self.config = _replace(base, overrides)
        self.instruction = instruction(self.task)
        self.render_mode = render_mode
        cfg = self.config
        self.image_key, self.state_key = OBSERVATION_NAMES[cfg.observation_names]

        # the distractor count grows with the strength: bodies for the strongest scene asked
        bodies = max(cfg.hard.max_distractors, cfg.hard.at_strength(cfg.strongest).max_distractors)
        self._raw = _make_raw(self.task, bodies)
        # Meta-World refuses to step past its own horizon; ours is the budget
        self._raw.max_path_length = cfg.max_steps + 1
        model = self._raw.model
        self.model, self.data = model, self._raw.data
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cfg.camera)
        self._scene = SceneApplier(model, cam_id)
        self._marker_site = -1
        if cfg.goal_marker and self.task in GOAL_MARKER_TASKS:
            self._marker_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "goal")
            if self._marker_site >= 0:
                model.site_size[self._marker_site, 0] = cfg.goal_marker_size
                model.site_rgba[self._marker_site] = cfg.goal_marker_rgba
        self._renderer: Renderer | None = None
        if cfg.image:
            self._renderer = Renderer(model, cfg.camera, cfg.width, cfg.height, cfg.fast_render)

        # Meta-World clips its observation to these bounds; hand xyz and gripper come first
        mw_space = self._raw.sawyer_observation_space
        obs_spaces: dict[str, spaces.Space] = {
            self.state_key: spaces.Box(
                mw_space.low[:4].astype(np.float32),
                mw_space.high[:4].astype(np.float32),
                dtype=np.float32,
            )
        }
        if cfg.image:
            obs_spaces[self.image_key] = spaces.Box(
                0, 255, shape=(cfg.height, cfg.width, 3), dtype=np.uint8
            )
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)

        self.episode_seed: int | None = None
        self.scene_record: dict[str, Any] = dict(EASY_SCENE)
        self.steps = 0
        self.succeeded = False
        self._privileged = np.zeros(39)
        self._image: np.ndarray | None = None
        self._done = True

    # ----------------------------------------------------------------------------- episode API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode: seeded initial state and scene. ``options={"scene": "hard"}``, or
        ``"hard@S"`` for a hard scene at strength S (`HardSceneConfig.at_strength`; at most
        `EnvConfig.strongest`; ``hard@0`` is the easy scene)."""
        super().reset(seed=seed)
        options = options or {}
        scene = options.get("scene", self.config.scene)
        strength = scene_strength(scene)
        if strength > self.config.strongest:
            raise ValueError(
                f"scene {scene!r} is stronger than this environment's strongest "
                f"({self.config.strongest:g}); build it with strongest={strength:g}"
            )
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        self.episode_seed = int(seed)
        self._raw.seed(self.episode_seed)  # the object/goal placement stream of this episode
        self._scene.apply(EASY_SCENE)  # the placement must not see last episode's scene
        obs, _ = self._raw.reset()
        self._privileged = obs
        if strength > 0:
            hard = self.config.hard.at_strength(strength)
            record = draw_scene(hard, self.episode_seed, self._avoid_xy())
            if strength != 1.0:
                record["strength"] = strength
        else:
            record = dict(EASY_SCENE)
        self._apply_scene(record)
        self.steps = 0
        self.succeeded = False
        self._done = False
        self._image = self._render()
        info = self._info(False)
        info["randomization"] = self.scene_record
        return self._obs(), info

    def step(
        self, action: np.ndarray, *, render: bool = True
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply one action [4] in [-1, 1]; returns (obs, reward, terminated, truncated, info).

        With ``render=False`` the camera is skipped (obs has no image); `camera_image()` draws
        the frame of this state later if it is wanted after all.
        """
        if self._done:
            raise RuntimeError("the episode is over: call reset() first")
        given = np.asarray(action, dtype=np.float32)
        if given.shape not in ((4,), (1, 4)):
            raise ValueError(f"an action is [4] (or [1, 4]), got shape {given.shape}")
        if not np.isfinite(given).all():  # MuJoCo would reset its whole state with a warning
            raise ValueError(f"an action must be finite, got {given.reshape(4)}")
        action = np.clip(given.reshape(4), -1.0, 1.0)
        obs, reward, _, _, raw_info = self._raw.step(action)
        self._privileged = obs
        self.steps += 1
        success = bool(raw_info.get("success", 0.0))
        self.succeeded = self.succeeded or success
        self._image = self._render() if render else None
        terminated = success and self.config.terminate_on_success
        truncated = not terminated and self.steps >= self.config.max_steps
        self._done = terminated or truncated
        return self._obs(), float(reward), terminated, truncated, self._info(success)

    def render(self) -> np.ndarray | None:
        """Gymnasium's render: `camera_image()` with ``render_mode="rgb_array"``, else None."""
        if self.render_mode is None:
            return None
        return self.camera_image()

    def camera_image(self) -> np.ndarray | None:
        """The camera image of the current state, uint8 [H, W, 3] (None when images are off),
        whatever the render mode."""
        if self._image is None:
            self._image = self._render()
        return None if self._image is None else self._image.copy()

    def step_chunk(
        self, actions: np.ndarray, render_at: Collection[int] | None = None
    ) -> ChunkResult:
        """Execute an action chunk [K, 4]; the frames observed along it (see `execute_chunk`:
        `render_at` limits rendering to those steps and the last)."""
        return execute_chunk(self, actions, render_at)

    # the wrapper's attributes that change during an episode: what a snapshot carries of it
    _EPISODE_ATTRS = ("episode_seed", "steps", "succeeded", "_privileged", "_image", "_done")

    def snapshot(self) -> branching.Snapshot:
        """The full simulator and environment state, restorable in any instance of this task.

        Contract: after ``restore(snap)`` in this environment or in any other `MetaWorldEnv`
        built with the same task and config, the same actions give bitwise the same
        observations, rewards, successes and images as they gave after the snapshot was taken,
        and the episodes of later resets are the same too (the reset seed stream is restored).
        A snapshot is reusable: restoring does not consume it. Taking and restoring one each
        take well under a millisecond. See `wcd.envs.branching` for what it holds.
        """
        return branching.Snapshot(
            task=self.task,
            config_key=repr(self.config),
            physics=branching.physics_state(self.model, self.data),
            model=branching.model_fields(self.model),
            scene=copy.deepcopy(self.scene_record),
            raw_attrs=branching.plain_attributes(self._raw),
            wrapper_attrs={k: copy.deepcopy(getattr(self, k)) for k in self._EPISODE_ATTRS},
            np_random_state=branching.generator_state(self._np_random),
        )

    def restore(self, snap: branching.Snapshot) -> dict[str, np.ndarray]:
        """Return to `snap` (see `snapshot` for the contract); returns the observation there.

        Raises ValueError if `snap` comes from a different task or environment config.
        """
        if snap.task != self.task or snap.config_key != repr(self.config):
            raise ValueError(
                f"snapshot of {snap.task!r} with a different config cannot be restored into "
                f"{self.task!r}; branch only between environments built the same way"
            )
        if snap.scene != self.scene_record:
            self._apply_scene(copy.deepcopy(snap.scene))
        branching.set_model_fields(self.model, snap.model)
        branching.set_attributes(self._raw, snap.raw_attrs)
        branching.set_attributes(self, snap.wrapper_attrs)
        if snap.np_random_state is not None:
            self.np_random.bit_generator.state = copy.deepcopy(snap.np_random_state)
        branching.set_physics_state(self.model, self.data, snap.physics)
        return self._obs()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._raw.close()

    # -------------------------------------------------------------------------------- helpers

    @property
    def unwrapped_metaworld(self) -> Any:
        """The bare Meta-World environment underneath (for experts and tests)."""
        return self._raw

    @property
    def renderer(self) -> Renderer | None:
        """The camera renderer (None when images are off)."""
        return self._renderer

    @property
    def privileged_obs(self) -> np.ndarray:
        """Meta-World's 39-d state observation [39] (hand, gripper, objects, goal)."""
        return self._privileged.copy()

    def _avoid_xy(self) -> np.ndarray:
        """[P, 2] horizontal positions distractors must keep clear of."""
        raw = self._raw
        pts = [np.asarray(raw.tcp_center)[:2], np.asarray(raw._target_pos)[:2]]
        objs = np.asarray(raw._get_pos_objects()).reshape(-1, 3)
        pts.extend(objs[:, :2])
        return np.stack(pts)

    def _apply_scene(self, record: dict[str, Any]) -> None:
        self._scene.apply(record)
        if self._renderer is not None:
            for tex in self._scene.take_dirty_textures():
                self._renderer.upload_texture(tex)
        # cameras and static bodies are placed by kinematics: recompute them so the first
        # frame already shows the drawn scene
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        self.scene_record = record

    def _render(self) -> np.ndarray | None:
        if self._renderer is None:
            return None
        img = self._renderer.render(self.data)
        sigma = float(self.scene_record.get("blur_sigma", 0.0))
        return gaussian_blur(img, sigma) if sigma > 0 else img

    def _state(self) -> np.ndarray:
        # Meta-World's observation starts with hand xyz and the gripper opening
        return self._privileged[:4].astype(np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        out = {self.state_key: self._state()}
        if self._image is not None:
            out[self.image_key] = self._image.copy()
        return out

    def _info(self, success: bool) -> dict[str, Any]:
        return {
            "is_success": success,
            "task": self.task,
            "instruction": self.instruction,
            "scene": self.scene_record["scene"],
            "seed": self.episode_seed,
            "step": self.steps,
            "privileged_obs": self._privileged.copy(),
        }


def _replace(config: EnvConfig, overrides: dict[str, Any]) -> EnvConfig:
    import dataclasses

    unknown = set(overrides) - {f.name for f in dataclasses.fields(EnvConfig)}
    if unknown:
        raise TypeError(f"unknown MetaWorldEnv options: {sorted(unknown)}")
    return dataclasses.replace(config, **overrides)
