"""`TrainConfig`: how a TinyWAM is trained; every field is a ``wcd train --train.*`` option.

The config is saved with the resumable state and with the final model, so a resumed run continues
with the settings it started with and a checkpoint says how it was made.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Protocol_ = Literal["limited-randomization", "all", "clean"]


@dataclass(frozen=True)
class TrainConfig:
    """How a TinyWAM is trained (saved with the checkpoint)."""

    seed: int = 0
    """Seeds the initial weights, the validation split and every batch."""
    ae_steps: int = 3000
    """Optimizer steps of the autoencoder stage."""
    ae_batch: int = 32
    """Frames per autoencoder batch."""
    ae_lr: float = 2e-3
    """Peak learning rate of the autoencoder stage."""
    ae_detail: float = 32.0
    """Extra reconstruction weight on fine detail (`losses.detail_weights`); 0 is a plain MSE,
    which lets the autoencoder drop small objects."""
    wam_steps: int = 14000
    """Optimizer steps of the WAM stage (video and action flow together)."""
    wam_batch: int = 64
    """Windows per WAM batch."""
    wam_lr: float = 1e-3
    """Peak learning rate of the WAM stage."""
    warmup: int = 200
    """Linear warm-up steps of each stage; then cosine decay to a tenth of the peak."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    grad_clip: float = 1.0
    """Gradient-norm clip."""
    ema: float = 0.999
    """Decay of the exponential moving average of the weights; the EMA weights are saved."""
    protocol: Protocol_ = "limited-randomization"
    """Scene protocol: limited-randomization (clean first, then a clean/hard mixture), all, clean."""
    clean_fraction: float = 0.5
    """limited-randomization: share of each stage's steps trained on clean scenes only."""
    hard_fraction: float = 0.3
    """limited-randomization: share of hard scenes in the mixture after the clean phase."""
    action_target: Literal["expert", "executed"] = "executed"
    """What the action flow learns: the executed (noise-perturbed) action, i.e. true inverse
    dynamics of the future it is conditioned on, or the expert's clean action at each visited
    state (DART labels, where the dataset has them)."""
    action_cond_noise: float = 0.1
    """Std of the noise added to the future latents the action flow is conditioned on."""
    val_episodes: float = 0.05
    """Share of episodes held out for validation (at least one)."""
    val_every: int = 500
    """Validation losses every this many steps (and at the end of each stage)."""
    val_batches: int = 4
    """Fixed batches per validation."""
    checkpoint_every: int = 500
    """Write the resumable training state every this many steps, as a step folder of the run's
    `checkpoints/` (`wcd.wam.tiny.checkpoint`)."""
    keep_checkpoints: int = 2
    """Step folders kept, the newest (at least 1); each holds the weights, EMA weights and
    optimizer moments, about 4x the model. Two, so that one damaged on the disk after its save
    still leaves one to resume from."""
    snapshot_minutes: tuple[float, ...] = ()
    """Also export the model (EMA weights) to `snapshots/<m>min` in the run folder when its
    training time first passes each of these minutes (WAM stage only); for a quality-against-time
    comparison within one run. Wall-clock timed, so the step a snapshot lands on varies."""
    threads: int = 1
    """torch.set_num_threads for training. On a busy 2-core machine one thread measured 5-7x
    faster per step than two (the threads wait on each other when a core is taken)."""
