"""The training data of a TinyWAM: demonstrations in memory, the validation split, batches.

    demos = load_demos(DemoDataset("data/mt10"))
    split = split_episodes(demos, cfg)
    pools = episode_pool(demos, split, cfg, progress)      # the scenes drawn at this point
    frames = frame_batch(demos, pools, n, g)               # autoencoder stage
    eps = draw_episodes(demos, pools, n, g, weight_by_length=True)
    w = window_batch(demos, latents, model_cfg, eps, g)    # WAM stage

Nothing here draws from a global generator: the split is seeded by the config's seed and a batch
by the `torch.Generator` it is given, so both are functions of their seeds.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from wcd.base.seeds import derive_seed
from wcd.wam.tiny.model import TinyWAMConfig
from wcd.wam.tiny.train_config import TrainConfig


class EpisodeLike(Protocol):
    frames: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    task: str
    scene: str


class DatasetLike(Protocol):
    def __len__(self) -> int: ...
    def episode(self, i: int) -> EpisodeLike: ...


@dataclass
class DemoArrays:
    """All demonstrations in memory, frames of all episodes concatenated.

    Frame t of episode e is row `offsets[e] + t`; it was observed before action t."""

    frames: np.ndarray
    """uint8 [F, H, W, 3]."""
    states: np.ndarray
    """float32 [F, S]."""
    actions: list[np.ndarray]
    """Per episode float32 [T_e, A], the executed actions (the history the model is fed)."""
    targets: list[np.ndarray]
    """Per episode float32 [T_e, A], the labels the action flow learns (see `load_demos`)."""
    offsets: np.ndarray
    """int64 [E] first frame row of each episode."""
    lengths: np.ndarray
    """int64 [E] actions per episode T_e (the episode has T_e + 1 frames)."""
    task_index: np.ndarray
    """int64 [E] index into `tasks`."""
    hard: np.ndarray
    """bool [E] hard (randomized) scene."""
    tasks: tuple[str, ...]
    """Task names in embedding order."""

    @property
    def n_episodes(self) -> int:
        return len(self.offsets)

    def digest(self) -> str:
        """sha256 of what training reads but the frames' pixels (their shape only; hashing
        them would take seconds): tasks, episode lengths, scenes and tasks per episode, states,
        actions and labels. A resumed run on other demonstrations differs here."""
        h = hashlib.sha256(json.dumps([list(self.tasks), list(self.frames.shape)]).encode())
        for array in (self.lengths, self.task_index, self.hard, self.states):
            h.update(np.ascontiguousarray(array).tobytes())
        for a, t in zip(self.actions, self.targets, strict=True):
            h.update(np.ascontiguousarray(a).tobytes() + np.ascontiguousarray(t).tobytes())
        return h.hexdigest()


def load_demos(
    dataset: DatasetLike,
    tasks: Sequence[str] | None = None,
    action_target: Literal["expert", "executed"] = "executed",
    progress: bool = False,
    image_size: int | None = None,
) -> DemoArrays:
    """Read every episode of `dataset` (or those of `tasks`) into memory.

    `action_target` picks the labels of `DemoArrays.targets`: ``expert`` uses an episode's
    `expert_actions` when it has them (else its executed actions), ``executed`` the executed ones.
    `image_size`: frames of another size are resized to image_size x image_size (another
    dataset's camera; the model's frames are square).
    """
    eps = [
        dataset.episode(i)
        for i in tqdm(range(len(dataset)), desc="load", disable=not progress, dynamic_ncols=True)
    ]
    names = tuple(tasks) if tasks is not None else tuple(sorted({e.task for e in eps}))
    eps = [e for e in eps if e.task in names]
    if not eps:
        raise ValueError("no episodes to train on")
    frames, states, actions, targets, offsets, lengths = [], [], [], [], [], []
    row = 0
    for e in eps:
        f = np.asarray(e.frames, dtype=np.uint8)
        if image_size is not None and f.shape[1:3] != (image_size, image_size):
            f = resize_frames(f, image_size)
        a = np.asarray(e.actions, dtype=np.float32)
        if len(f) != len(a) + 1:
            raise ValueError(
                f"an episode has {len(f)} frames for {len(a)} actions (expected T + 1)"
            )
        st = np.asarray(e.states, dtype=np.float32)
        expert = np.asarray(getattr(e, "expert_actions", np.zeros((0, 4))), dtype=np.float32)
        for name, values in (("states", st), ("actions", a), ("expert_actions", expert)):
            if not np.isfinite(values).all():  # it would make every weight NaN, silently
                raise ValueError(f"an episode of {e.task} has NaN or inf {name}")
        frames.append(f)
        states.append(st)
        actions.append(a)
        use_expert = action_target == "expert" and expert.shape == a.shape
        targets.append(expert if use_expert else a)
        offsets.append(row)
        lengths.append(len(a))
        row += len(f)
    return DemoArrays(
        frames=np.concatenate(frames),
        states=np.concatenate(states),
        actions=actions,
        targets=targets,
        offsets=np.asarray(offsets, dtype=np.int64),
        lengths=np.asarray(lengths, dtype=np.int64),
        task_index=np.asarray([names.index(e.task) for e in eps], dtype=np.int64),
        hard=np.asarray([e.scene == "hard" for e in eps], dtype=bool),
        tasks=names,
    )


def resize_frames(frames: np.ndarray, size: int, batch: int = 256) -> np.ndarray:
    """uint8 [N, H, W, 3] -> uint8 [N, size, size, 3], area-weighted (antialiased) bilinear."""
    out = np.empty((len(frames), size, size, frames.shape[-1]), np.uint8)
    for i in range(0, len(frames), batch):
        x = torch.from_numpy(frames[i : i + batch]).permute(0, 3, 1, 2).float()
        y = torch.nn.functional.interpolate(
            x, size=(size, size), mode="bilinear", antialias=True, align_corners=False
        )
        out[i : i + batch] = y.round().clamp(0, 255).byte().permute(0, 2, 3, 1).numpy()
    return out


@dataclass
class Split:
    """Episode indices of the training and validation sets, by scene."""

    train_clean: np.ndarray
    train_hard: np.ndarray
    val: np.ndarray


def split_episodes(demos: DemoArrays, cfg: TrainConfig) -> Split:
    """A seeded validation split, stratified by task and scene so both sets cover every task."""
    rng = np.random.default_rng(derive_seed(cfg.seed, "split"))
    val: list[int] = []
    for t in range(len(demos.tasks)):
        for hard in (False, True):
            idx = np.flatnonzero((demos.task_index == t) & (demos.hard == hard))
            k = round(len(idx) * cfg.val_episodes)
            if len(idx) > 1:
                val.extend(rng.permutation(idx)[: max(k, 1 if not hard else 0)])
    val_arr = np.sort(np.asarray(val, dtype=np.int64))
    if len(val_arr) == 0:  # a one-episode dataset validates on its training episode
        val_arr = np.arange(min(1, demos.n_episodes))
    train = np.setdiff1d(np.arange(demos.n_episodes), val_arr)
    if len(train) == 0:
        train = val_arr
    return Split(
        train_clean=train[~demos.hard[train]], train_hard=train[demos.hard[train]], val=val_arr
    )


def episode_pool(demos: DemoArrays, split: Split, cfg: TrainConfig, progress: float) -> tuple:
    """(clean episodes, hard episodes, probability of drawing hard) at `progress` in [0, 1]."""
    clean, hard = split.train_clean, split.train_hard
    if cfg.protocol == "clean" or len(hard) == 0:
        return clean, hard, 0.0
    if len(clean) == 0:
        return clean, hard, 1.0
    if cfg.protocol == "all":
        return clean, hard, len(hard) / (len(hard) + len(clean))
    return clean, hard, (0.0 if progress < cfg.clean_fraction else cfg.hard_fraction)


def draw_episodes(
    demos: DemoArrays, pools: tuple, n: int, g: torch.Generator, weight_by_length: bool
) -> np.ndarray:
    """n episode indices, hard with the pool's probability, each pool weighted by length."""
    clean, hard, p_hard = pools
    is_hard = (torch.rand(n, generator=g) < p_hard).numpy()
    out = np.empty(n, dtype=np.int64)
    for flag, pool in ((False, clean), (True, hard)):
        m = int((is_hard == flag).sum())
        if m == 0:
            continue
        w = demos.lengths[pool].astype(np.float64) if weight_by_length else np.ones(len(pool))
        pick = torch.multinomial(torch.as_tensor(w), m, replacement=True, generator=g).numpy()
        out[is_hard == flag] = pool[pick]
    return out


def frame_batch(demos: DemoArrays, pools: tuple, n: int, g: torch.Generator) -> Tensor:
    """n random frames (uint8 [n, H, W, 3]) from the episode pools."""
    eps = draw_episodes(demos, pools, n, g, weight_by_length=True)
    t = (torch.rand(n, generator=g).numpy() * (demos.lengths[eps] + 1)).astype(np.int64)
    return torch.from_numpy(demos.frames[demos.offsets[eps] + t])


@dataclass
class Windows:
    """A batch of training windows for the two flows."""

    task: Tensor
    """[B] long task indices."""
    history: Tensor
    """[B, H, C, s, s] real latents at t - (H - 1) stride .. t (clamped at 0)."""
    future: Tensor
    """[B, K, C, s, s] real latents at t + stride .. t + K stride."""
    state: Tensor
    """[B, S] proprioception at t (raw)."""
    past_actions: Tensor
    """[B, L, A] actions t - L .. t - 1, zero before the episode start."""
    actions: Tensor
    """[B, L, A] actions t .. t + L - 1, the chunk to predict."""


def window_batch(
    demos: DemoArrays, latents: Tensor, cfg: TinyWAMConfig, episodes: np.ndarray, g: torch.Generator
) -> Windows:
    """Windows starting at a uniformly drawn control step t in [0, T_e - L] of each episode
    (episodes shorter than one chunk start at 0 and are padded with their last frame, and zero
    actions past their end)."""
    k, stride, hist, chunk = cfg.frames, cfg.stride, cfg.history, cfg.chunk_length
    lengths = demos.lengths[episodes]
    span = np.maximum(lengths - chunk, 0) + 1
    t = (torch.rand(len(episodes), generator=g).numpy() * span).astype(np.int64)
    base = demos.offsets[episodes]
    h_idx = t[:, None] - stride * np.arange(hist - 1, -1, -1)[None]
    f_idx = t[:, None] + stride * np.arange(1, k + 1)[None]
    h_rows = base[:, None] + np.maximum(h_idx, 0)
    f_rows = base[:, None] + np.minimum(f_idx, lengths[:, None])
    a = demos.actions[0].shape[1]
    past = np.zeros((len(episodes), chunk, a), dtype=np.float32)
    act = np.zeros((len(episodes), chunk, a), dtype=np.float32)
    for i, (e, ti) in enumerate(zip(episodes, t, strict=True)):
        lo = max(ti - chunk, 0)
        past[i, chunk - (ti - lo) :] = demos.actions[e][lo:ti]
        seg = demos.targets[e][ti : ti + chunk]
        act[i, : len(seg)] = seg
    return Windows(
        task=torch.from_numpy(demos.task_index[episodes]),
        history=latents[torch.from_numpy(h_rows)],
        future=latents[torch.from_numpy(f_rows)],
        state=torch.from_numpy(demos.states[base + t]),
        past_actions=torch.from_numpy(past),
        actions=torch.from_numpy(act),
    )
