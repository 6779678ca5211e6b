"""A LingBot-VA deployment's chunking, schedules, guidance and camera layout."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

CameraLayout = Literal["width", "robotwin_tshape"]

ROBOTWIN_ACTION_CHANNELS = (*range(0, 7), 28, *range(7, 14), 29)
"""LingBot-VA's active channels of its 30-D action vector on RoboTwin (and Franka)."""


@dataclass(frozen=True)
class LingBotConfig:
    """The chunking, schedules and guidance of a LingBot-VA deployment (RoboTwin by default)."""

    height: int = 256
    """Frame height in pixels (the VAE compresses 16x)."""
    width: int = 320
    """Frame width in pixels."""
    frames: int = 2
    """F, latent frames per chunk (frame_chunk_size)."""
    action_per_frame: int = 16
    """Actions (control steps) per latent frame."""
    frames_per_latent: int = 4
    """Real frames per latent frame (the VAE's temporal compression)."""
    action_channels: tuple[int, ...] = ROBOTWIN_ACTION_CHANNELS
    """Active channels of the model's action vector, in the order the robot uses them."""
    video_steps: int = 25
    """Euler steps of the video flow."""
    video_shift: float = 5.0
    """Timestep shift of the video flow."""
    action_steps: int = 50
    """Euler steps of the action flow."""
    action_shift: float = 1.0
    """Timestep shift of the action flow."""
    guidance_scale: float = 5.0
    """Text classifier-free guidance of the video flow (empty negative prompt)."""
    action_guidance_scale: float = 1.0
    """Text guidance of the action flow."""
    attn_window: int = 72
    """LingBot-VA's attention window: the history keeps attn_window / 2 chunks of tokens."""
    state_dim: int = 0
    """Proprioception size (LingBot-VA takes none)."""
    action_q01: tuple[float, ...] | None = None
    """Per-channel 1st percentiles of the robot's actions over the model's full action vector
    (LingBot-VA's norm_stat q01); with action_q99, maps the model's [-1, 1] to robot units at the
    server boundary. None: actions are served in the model's normalized space."""
    action_q99: tuple[float, ...] | None = None
    """Per-channel 99th percentiles (LingBot-VA's norm_stat q99)."""
    action_span_eps: float = 1e-6
    """Added to q99 - q01 (LingBot-VA's own normalization adds 1e-6). LeRobot's port adds 0 and
    turns a zero span into 1e-8 (`lingbot_from_lerobot_checkpoint` sets it so)."""
    cameras: tuple[str, ...] = ("observation.images.cam_high",)
    """Observation keys of the cameras, in LingBot-VA's order (obs_cam_keys)."""
    layout: CameraLayout = "width"
    """How camera latents are tiled: width (side by side, every camera height x width) or
    robotwin_tshape (the first camera height x width below the others at half size, side by
    side; RoboTwin: cam_high below the two wrist cameras)."""
    hflip: bool = False
    """Flip every camera image left to right before composing it (LeRobot's ``image_hflip``,
    which undoes its LIBERO environment's own flip)."""

    def __post_init__(self) -> None:
        if self.height % 32 or self.width % 32:
            raise ValueError("height and width must be multiples of 32 (16x VAE, 2x2 patches)")
        if min(self.frames, self.action_per_frame, self.frames_per_latent) < 1:
            raise ValueError("frames, action_per_frame and frames_per_latent must be >= 1")
        if not self.cameras:
            raise ValueError("at least one camera")
        if self.layout == "robotwin_tshape" and (len(self.cameras) != 3 or self.height % 64):
            raise ValueError("robotwin_tshape takes 3 cameras and a height divisible by 64")

    def camera_sizes(self) -> list[tuple[int, int]]:
        """(height, width) in pixels each camera is resized to, in `cameras` order."""
        if self.layout == "robotwin_tshape":
            half = (self.height // 2, self.width // 2)
            return [(self.height, self.width), half, half]
        return [(self.height, self.width)] * len(self.cameras)

    def camera_origin(self, i: int) -> tuple[int, int]:
        """Top-left pixel of camera i in the canvas."""
        if self.layout == "robotwin_tshape":
            return (self.height // 2, 0) if i == 0 else (0, (i - 1) * (self.width // 2))
        return 0, i * self.width

    def camera_groups(self) -> list[list[int]]:
        """Cameras encoded together, as one batch with one streaming state, as LingBot-VA
        groups them: robotwin_tshape, the head camera and then the two (half-size) wrist cameras;
        width, all the cameras."""
        if self.layout == "robotwin_tshape":
            return [[0], [1, 2]]
        return [list(range(len(self.cameras)))]

    @property
    def frame_size(self) -> tuple[int, int]:
        """(height, width) of the canvas the cameras are tiled into (one frame)."""
        if self.layout == "robotwin_tshape":
            return self.height * 3 // 2, self.width
        return self.height, self.width * len(self.cameras)

    @property
    def latent_size(self) -> tuple[int, int]:
        """(h, w) of one latent frame: the canvas / 16."""
        h, w = self.frame_size
        return h // 16, w // 16
