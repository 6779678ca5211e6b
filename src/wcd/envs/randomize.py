"""Hard scenes: per-episode, seeded visual randomization of a Meta-World scene.

In the spirit of RoboTwin 2.0's "Hard" setting, a hard scene draws, per episode: light colour and
intensity, table and floor colour and texture, a jitter of the camera pose and field of view,
distractor objects on the table and an image blur. Every factor can be switched off and its range
set (`HardSceneConfig`). `draw_scene` turns a seed into a JSON-ready record of what was drawn; a
`SceneApplier` writes a record into the model. The same seed gives the same record, and the same
record gives the same model, so a scene is fully reproducible from ``info['randomization']``.

All factors are visual: distractors neither collide nor move (contype = conaffinity = 0, no
joints, appended after the task's own bodies so qpos indices are unchanged), so the task's
physics is that of the easy scene, and the scripted experts are unaffected by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import mujoco
import numpy as np

DISTRACTOR_PREFIX = "wcd_distractor_"
# geom group that the default visualisation options hide: where unused distractors live
_HIDDEN_GROUP = 3
# the table top: its centre (the tablelink body) and the half extents distractors are drawn in
_TABLE_XY_LOW = (-0.45, 0.40)
_TABLE_XY_HIGH = (0.45, 0.90)


@dataclass(frozen=True)
class HardSceneConfig:
    """Which factors a hard scene randomizes and over what ranges."""

    lights: bool = True
    """Randomize the colour and intensity of the scene lights and the headlight."""
    light_intensity: tuple[float, ...] = (0.5, 1.5)
    """Range of the factor that scales every light's diffuse, specular and ambient colour."""
    light_tint: float = 0.3
    """Per-channel colour change of the lights: each channel is scaled by 1 + U(-tint, tint)."""
    table: bool = True
    """Randomize the table's colour and texture."""
    floor: bool = True
    """Randomize the floor's colour and texture."""
    texture_prob: float = 0.5
    """Probability that a randomized surface gets a new procedural texture (else only a tint)."""
    tint: float = 0.5
    """Per-channel colour change of a surface's material: scaled by 1 + U(-tint, tint)."""
    camera: bool = True
    """Jitter the camera pose and field of view."""
    camera_shift: float = 0.03
    """Largest camera displacement per axis, metres."""
    camera_rotation: float = 3.0
    """Largest camera rotation about a random axis, degrees."""
    camera_fovy: float = 4.0
    """Largest change of the vertical field of view, degrees."""
    distractors: bool = True
    """Place distractor objects (visual only) on the table."""
    distractor_count: tuple[int, ...] = (1, 3)
    """Inclusive range of the number of distractors; the upper end is how many the model has."""
    distractor_size: tuple[float, ...] = (0.015, 0.035)
    """Range of a distractor's half size, metres."""
    distractor_clearance: float = 0.10
    """Smallest horizontal distance from a distractor to the task's objects, goal and hand, m."""
    blur: bool = True
    """Blur the rendered image with a Gaussian kernel."""
    blur_sigma: tuple[float, ...] = (0.0, 0.8)
    """Range of the blur's standard deviation, pixels."""

    def __post_init__(self) -> None:
        for name in ("light_intensity", "distractor_count", "distractor_size", "blur_sigma"):
            lo_hi = getattr(self, name)
            if len(lo_hi) != 2 or lo_hi[0] > lo_hi[1]:
                raise ValueError(f"HardSceneConfig.{name} must be (low, high), got {lo_hi}")
        if not 0.0 <= self.texture_prob <= 1.0:
            raise ValueError(f"texture_prob must be in [0, 1], got {self.texture_prob}")
        if self.distractor_count[0] < 0:
            raise ValueError("distractor_count must be non-negative")

    @property
    def max_distractors(self) -> int:
        """How many distractor bodies the model needs."""
        return int(self.distractor_count[1]) if self.distractors else 0

    def at_strength(self, strength: float) -> HardSceneConfig:
        """These factors at scene strength `strength`: every range scaled about its neutral
        value (light factor 1, no tint, no camera jitter, no blur) by `strength`.

        Strength 1 is this config itself, 0 would change nothing (the easy scene), and above 1
        the ranges widen: brighter and darker lights, stronger tints, more textures, larger
        camera jitter, more distractors and stronger blur. `scene_strength` names the levels.
        """
        if not (math.isfinite(strength) and strength >= 0):
            raise ValueError(f"scene strength must be finite and >= 0, got {strength}")
        if strength == 1.0:
            return self
        lo, hi = self.light_intensity
        count_lo, count_hi = self.distractor_count
        return replace(
            self,
            light_intensity=(max(0.05, 1 - (1 - lo) * strength), 1 + (hi - 1) * strength),
            light_tint=min(0.95, self.light_tint * strength),
            tint=min(0.95, self.tint * strength),
            texture_prob=min(1.0, self.texture_prob * strength),
            camera_shift=self.camera_shift * strength,
            camera_rotation=self.camera_rotation * strength,
            camera_fovy=self.camera_fovy * strength,
            distractor_count=(round(count_lo * strength), round(count_hi * strength)),
            blur_sigma=(self.blur_sigma[0] * strength, self.blur_sigma[1] * strength),
        )


def add_distractor_bodies(spec: mujoco.MjSpec, count: int) -> None:
    """Append `count` hidden, non-colliding, joint-free distractor bodies to a model spec.

    Appended last so that the task's qpos/qvel indices and body ids stay where they were.
    """
    shapes = (
        mujoco.mjtGeom.mjGEOM_BOX,
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
    )
    for i in range(count):
        body = spec.worldbody.add_body(name=f"{DISTRACTOR_PREFIX}{i}", pos=[0.0, 0.6, -2.0])
        for j, shape in enumerate(shapes):
            # one geom per shape; a drawn distractor shows exactly one of them
            body.add_geom(
                name=f"{DISTRACTOR_PREFIX}{i}_{j}",
                type=shape,
                size=[0.02, 0.02, 0.02],
                rgba=[0.5, 0.5, 0.5, 1.0],
                contype=0,
                conaffinity=0,
                group=_HIDDEN_GROUP,
            )


def _uniform(rng: np.random.Generator, lo_hi: tuple[float, ...]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _quat_about(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def _surface(rng: np.random.Generator, cfg: HardSceneConfig) -> dict[str, Any]:
    tint = 1.0 + rng.uniform(-cfg.tint, cfg.tint, size=3)
    out: dict[str, Any] = {"tint": tint.round(6).tolist(), "texture": None}
    if rng.random() < cfg.texture_prob:
        out["texture"] = {
            "kind": str(rng.choice(["checker", "stripes", "noise"])),
            "colors": rng.uniform(0.1, 0.9, size=(2, 3)).round(6).tolist(),
            "cells": int(rng.integers(4, 17)),
            "seed": int(rng.integers(2**31)),
        }
    return out


def draw_scene(
    cfg: HardSceneConfig,
    seed: int,
    avoid_xy: np.ndarray | None = None,
) -> dict[str, Any]:
    """Draw one hard scene from `seed`: a JSON-ready record of every factor.

    Args:
        cfg: which factors and ranges.
        seed: the scene's seed; the same seed (and `avoid_xy`) gives the same record.
        avoid_xy: [P, 2] horizontal positions distractors keep `distractor_clearance` from
            (the task's objects, goal and hand).
    """
    rng = np.random.default_rng([int(seed), 0x5CE4E])
    rec: dict[str, Any] = {"scene": "hard", "seed": int(seed)}
    # each factor draws from its own child stream, so switching one off leaves the others as
    # they were for the same seed
    streams = dict(
        zip(
            ("lights", "table", "floor", "camera", "distractors", "blur"),
            rng.spawn(6),
            strict=True,
        )
    )
    if cfg.lights:
        r = streams["lights"]
        rec["lights"] = {
            "intensity": _uniform(r, cfg.light_intensity),
            "tint": (1.0 + r.uniform(-cfg.light_tint, cfg.light_tint, size=3)).round(6).tolist(),
        }
    if cfg.table:
        rec["table"] = _surface(streams["table"], cfg)
    if cfg.floor:
        rec["floor"] = _surface(streams["floor"], cfg)
    if cfg.camera:
        r = streams["camera"]
        axis = r.normal(size=3)
        rec["camera"] = {
            "shift": r.uniform(-cfg.camera_shift, cfg.camera_shift, size=3).round(6).tolist(),
            "axis": (axis / np.linalg.norm(axis)).round(6).tolist(),
            "angle_deg": float(r.uniform(-cfg.camera_rotation, cfg.camera_rotation)),
            "fovy_deg": float(r.uniform(-cfg.camera_fovy, cfg.camera_fovy)),
        }
    if cfg.distractors and cfg.max_distractors > 0:
        r = streams["distractors"]
        n = int(r.integers(cfg.distractor_count[0], cfg.distractor_count[1] + 1))
        avoid = np.zeros((0, 2)) if avoid_xy is None else np.asarray(avoid_xy).reshape(-1, 2)
        items: list[dict[str, Any]] = []
        for _ in range(n):
            shape = int(r.integers(3))
            half = _uniform(r, cfg.distractor_size)
            rgba = [*r.uniform(0.05, 0.95, size=3).round(6).tolist(), 1.0]
            for _try in range(50):  # rejection sampling for a free spot on the table
                xy = r.uniform(_TABLE_XY_LOW, _TABLE_XY_HIGH)
                taken = np.array([it["pos"][:2] for it in items]).reshape(-1, 2)
                others = np.concatenate([avoid, taken])
                if others.size == 0 or np.min(np.linalg.norm(others - xy, axis=1)) >= (
                    cfg.distractor_clearance
                ):
                    break
            else:
                continue  # no room: fewer distractors this episode
            yaw = float(r.uniform(0, np.pi))
            items.append(
                {
                    "shape": ["box", "sphere", "cylinder"][shape],
                    "half_size": half,
                    "pos": [float(xy[0]), float(xy[1]), half],
                    "yaw": yaw,
                    "rgba": rgba,
                }
            )
        rec["distractors"] = items
    if cfg.blur:
        rec["blur_sigma"] = _uniform(streams["blur"], cfg.blur_sigma)
    return rec


EASY_SCENE: dict[str, Any] = {"scene": "easy"}


def _procedural_texture(spec: dict[str, Any], height: int, width: int) -> np.ndarray:
    """A uint8 [height, width, 3] pattern (checker, stripes or value noise) from `spec`."""
    cells = int(spec["cells"])
    c0, c1 = (np.asarray(c) * 255 for c in spec["colors"])
    rows = (np.arange(height) * cells // max(height, 1))[:, None]
    cols = (np.arange(width) * cells // max(width, 1))[None, :]
    if spec["kind"] == "checker":
        mix = ((rows + cols) % 2).astype(np.float64)
    elif spec["kind"] == "stripes":
        mix = np.broadcast_to((cols % 2).astype(np.float64), (height, width))
    else:
        grid = np.random.default_rng(spec["seed"]).random((cells, cells))
        mix = grid[np.minimum(rows, cells - 1), np.minimum(cols, cells - 1)]
    img = c0 * (1.0 - mix[..., None]) + c1 * mix[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur of a uint8 [H, W, 3] image; sigma in pixels (<= 0.05: none)."""
    if sigma <= 0.05:
        return image
    radius = max(1, int(np.ceil(3 * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k /= k.sum()
    img = image.astype(np.float64)
    pad = np.pad(img, ((radius, radius), (radius, radius), (0, 0)), mode="edge")
    h, w = image.shape[:2]
    tmp = sum(k[i] * pad[:, i : i + w] for i in range(len(k)))
    out = sum(k[i] * tmp[i : i + h] for i in range(len(k)))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


@dataclass
class SceneApplier:
    """Writes scene records into a model, always starting from the model's original values.

    Starting from the originals makes `apply` idempotent and order-free: applying the same
    record to two models built the same way gives bitwise the same visual parameters.
    """

    model: mujoco.MjModel
    camera_id: int
    _orig: dict[str, np.ndarray] = field(default_factory=dict)
    _tex_orig: dict[int, np.ndarray] = field(default_factory=dict)
    _tex_dirty: set[int] = field(default_factory=set)
    current: dict[str, Any] = field(default_factory=lambda: dict(EASY_SCENE))

    def __post_init__(self) -> None:
        m = self.model
        self._orig = {
            "light_diffuse": m.light_diffuse.copy(),
            "light_specular": m.light_specular.copy(),
            "light_ambient": m.light_ambient.copy(),
            "headlight": np.stack(
                [m.vis.headlight.ambient, m.vis.headlight.diffuse, m.vis.headlight.specular]
            ).copy(),
            "mat_rgba": m.mat_rgba.copy(),
            "cam_pos": m.cam_pos.copy(),
            "cam_quat": m.cam_quat.copy(),
            "cam_fovy": m.cam_fovy.copy(),
            "body_pos": m.body_pos.copy(),
            "body_quat": m.body_quat.copy(),
            "geom_size": m.geom_size.copy(),
            "geom_rgba": m.geom_rgba.copy(),
            "geom_group": m.geom_group.copy(),
        }
        self._table_mat = self._id(mujoco.mjtObj.mjOBJ_MATERIAL, "table_wood")
        self._floor_mat = self._id(mujoco.mjtObj.mjOBJ_MATERIAL, "basic_floor")
        self._distractors = []
        i = 0
        while (b := self._id(mujoco.mjtObj.mjOBJ_BODY, f"{DISTRACTOR_PREFIX}{i}")) >= 0:
            geoms = [
                self._id(mujoco.mjtObj.mjOBJ_GEOM, f"{DISTRACTOR_PREFIX}{i}_{j}") for j in range(3)
            ]
            self._distractors.append((b, geoms))
            i += 1

    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        return mujoco.mj_name2id(self.model, kind, name)

    @property
    def dirty_textures(self) -> set[int]:
        """Texture ids whose ``tex_data`` changed since the last `take_dirty_textures`."""
        return self._tex_dirty

    def take_dirty_textures(self) -> list[int]:
        """Texture ids to re-upload to the renderer; clears the set."""
        out = sorted(self._tex_dirty)
        self._tex_dirty.clear()
        return out

    def _texture_of(self, mat_id: int) -> int:
        if mat_id < 0:
            return -1
        rgb = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)
        return int(self.model.mat_texid[mat_id, rgb])

    def _set_texture(self, tex_id: int, spec: dict[str, Any] | None) -> None:
        m = self.model
        if tex_id < 0:
            return
        adr, w, h, c = (
            m.tex_adr[tex_id],
            m.tex_width[tex_id],
            m.tex_height[tex_id],
            m.tex_nchannel[tex_id],
        )
        view = m.tex_data[adr : adr + w * h * c]
        if tex_id not in self._tex_orig:
            self._tex_orig[tex_id] = view.copy()
        if spec is None:
            new = self._tex_orig[tex_id]
        else:
            img = _procedural_texture(spec, int(h), int(w))
            if c == 4:
                img = np.concatenate([img, np.full((*img.shape[:2], 1), 255, np.uint8)], axis=2)
            new = img.reshape(-1)
        if not np.array_equal(view, new):
            view[:] = new
            self._tex_dirty.add(tex_id)

    def apply(self, record: dict[str, Any]) -> None:
        """Reset every randomized parameter to its original, then apply `record`."""
        m, o = self.model, self._orig
        for name in (
            "light_diffuse",
            "light_specular",
            "light_ambient",
            "mat_rgba",
            "cam_pos",
            "cam_quat",
            "cam_fovy",
        ):
            getattr(m, name)[:] = o[name]
        # only the distractors' rows: Meta-World's resets move the task's own bodies in the
        # model (drawers, doors, windows), and those positions must stay as the reset left them
        for body, geoms in self._distractors:
            m.body_pos[body] = o["body_pos"][body]
            m.body_quat[body] = o["body_quat"][body]
            for g in geoms:
                m.geom_size[g] = o["geom_size"][g]
                m.geom_rgba[g] = o["geom_rgba"][g]
                m.geom_group[g] = o["geom_group"][g]
        m.vis.headlight.ambient[:], m.vis.headlight.diffuse[:], m.vis.headlight.specular[:] = o[
            "headlight"
        ]
        if lights := record.get("lights"):
            scale = lights["intensity"] * np.asarray(lights["tint"])
            m.light_diffuse[:] = o["light_diffuse"] * scale
            m.light_specular[:] = o["light_specular"] * scale
            m.light_ambient[:] = o["light_ambient"] * scale
            m.vis.headlight.ambient[:] = o["headlight"][0] * scale
            m.vis.headlight.diffuse[:] = o["headlight"][1] * scale
        for key, mat in (("table", self._table_mat), ("floor", self._floor_mat)):
            surf = record.get(key)
            if mat >= 0:
                if surf:
                    rgb = o["mat_rgba"][mat, :3] * np.asarray(surf["tint"])
                    m.mat_rgba[mat, :3] = np.clip(rgb, 0.0, 1.0)
                self._set_texture(self._texture_of(mat), surf["texture"] if surf else None)
        if cam := record.get("camera"):
            c = self.camera_id
            m.cam_pos[c] = o["cam_pos"][c] + np.asarray(cam["shift"])
            dq = _quat_about(np.asarray(cam["axis"]), np.deg2rad(cam["angle_deg"]))
            q = np.empty(4)
            mujoco.mju_mulQuat(q, dq, o["cam_quat"][c])  # rotate about a world-aligned axis
            m.cam_quat[c] = q / np.linalg.norm(q)
            m.cam_fovy[c] = o["cam_fovy"][c] + cam["fovy_deg"]
        shape_index = {"box": 0, "sphere": 1, "cylinder": 2}
        for (body, geoms), item in zip(
            self._distractors, record.get("distractors", []), strict=False
        ):
            m.body_pos[body] = item["pos"]
            m.body_quat[body] = _quat_about(np.array([0.0, 0.0, 1.0]), item["yaw"])
            g = geoms[shape_index[item["shape"]]]
            half = item["half_size"]
            m.geom_size[g] = [half, half, half]  # box: half extents; sphere/cylinder: radius
            m.geom_rgba[g] = item["rgba"]
            m.geom_group[g] = 0
        self.current = record
