"""Training a TinyWAM from demonstrations: the autoencoder stage, then the WAM stage.

    demos = load_demos(DemoDataset("data/mt10"))
    net = train(demos, TrainConfig(), "runs/tiny")     # resumable: train(..., resume=True)

Stage 1 (autoencoder): E and D on single frames, MSE in [-1, 1] pixel units. Its output is then
standardized per channel (statistics of the training frames) and every frame is encoded once.
Stage 2 (WAM): the video flow and the action flow on (history, future, actions) windows cut at
every control step of every episode (all phase offsets of the latent stride), flow matching in the
native sigma convention: x_sigma = (1 - sigma) x + sigma eps, target v = eps - x, sigma drawn
uniformly and passed through the inference schedule's shift. The action flow is conditioned on
the real future latents (plus a little noise, since at run time it sees imagined ones) and learns
the executed actions (inverse dynamics) or the experts' clean labels (`action_target`).

Scene protocols (`TrainConfig.protocol`), applied to both stages:
- ``limited-randomization``: the first `clean_fraction` of the steps draw clean (easy) scenes
  only, the rest a (1 - hard_fraction) clean / hard_fraction hard mixture (the paper's protocol).
- ``all``: windows drawn uniformly from all training episodes, whatever their scene.
- ``clean``: clean scenes only.

Determinism: every random draw of step i comes from a generator seeded by (seed, stage, i), so a
run is a function of its config and data, and a resumed run equals an uninterrupted one.
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import Tensor
from tqdm.auto import tqdm

from wcd.base.atomic import atomic_write_folder, remove_stale_temporaries
from wcd.base.seeds import derive_seed
from wcd.config import from_dict, to_dict
from wcd.flow import shift_sigma
from wcd.wam.tiny.model import TinyWAMConfig, TinyWAMNet, save_model

Protocol_ = Literal["limited-randomization", "all", "clean"]


@dataclass(frozen=True)
class TrainConfig:
    """How a TinyWAM is trained (saved with the checkpoint)."""

    seed: int = 0
    """Seeds the initial weights, the validation split and every batch."""
    ae_steps: int = 1500
    """Optimizer steps of the autoencoder stage."""
    ae_batch: int = 32
    """Frames per autoencoder batch."""
    ae_lr: float = 2e-3
    """Peak learning rate of the autoencoder stage."""
    wam_steps: int = 3500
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
    """Write the resumable training state every this many steps."""
    threads: int = 1
    """torch.set_num_threads for training. On a busy 2-core machine one thread measured 5-7x
    faster per step than two (the threads wait on each other when a core is taken)."""


# ------------------------------------------------------------------------------------- data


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


def load_demos(
    dataset: DatasetLike,
    tasks: Sequence[str] | None = None,
    action_target: Literal["expert", "executed"] = "executed",
    progress: bool = False,
) -> DemoArrays:
    """Read every episode of `dataset` (or those of `tasks`) into memory.

    `action_target` picks the labels of `DemoArrays.targets`: ``expert`` uses an episode's
    `expert_actions` when it has them (else its executed actions), ``executed`` the executed ones.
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
        a = np.asarray(e.actions, dtype=np.float32)
        if len(f) != len(a) + 1:
            raise ValueError(
                f"an episode has {len(f)} frames for {len(a)} actions (expected T + 1)"
            )
        frames.append(f)
        states.append(np.asarray(e.states, dtype=np.float32))
        actions.append(a)
        expert = np.asarray(getattr(e, "expert_actions", np.zeros((0, 4))), dtype=np.float32)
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


def _episode_pool(demos: DemoArrays, split: Split, cfg: TrainConfig, progress: float) -> tuple:
    """(clean episodes, hard episodes, probability of drawing hard) at `progress` in [0, 1]."""
    clean, hard = split.train_clean, split.train_hard
    if cfg.protocol == "clean" or len(hard) == 0:
        return clean, hard, 0.0
    if len(clean) == 0:
        return clean, hard, 1.0
    if cfg.protocol == "all":
        return clean, hard, len(hard) / (len(hard) + len(clean))
    return clean, hard, (0.0 if progress < cfg.clean_fraction else cfg.hard_fraction)


def _draw_episodes(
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
    eps = _draw_episodes(demos, pools, n, g, weight_by_length=True)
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


# ----------------------------------------------------------------------------------- losses


def ae_loss(net: TinyWAMNet, frames: Tensor) -> Tensor:
    """Reconstruction MSE in [-1, 1] units of uint8 frames [B, H, W, 3]."""
    x = frames.permute(0, 3, 1, 2).float() / 127.5 - 1.0
    return F.mse_loss(net.decoder(net.encoder(x)), x)


def wam_losses(
    net: TinyWAMNet, w: Windows, g: torch.Generator, cond_noise: float
) -> tuple[Tensor, Tensor]:
    """(video flow loss, action flow loss): MSE of the predicted v against eps - x."""
    cfg = net.cfg
    b = w.task.shape[0]
    ctx = net.context(w.task, net.normalize_state(w.state), w.past_actions)

    sv = shift_sigma(torch.rand(b, generator=g, dtype=torch.float64), cfg.video_shift).float()
    eps_v = torch.randn(w.future.shape, generator=g)
    sig = sv.view(b, 1, 1, 1, 1)
    xv = (1 - sig) * w.future + sig * eps_v
    v = net.video(xv, sv, net.video.encode_history(w.history, ctx))
    video_loss = F.mse_loss(v, eps_v - w.future)

    sa = shift_sigma(torch.rand(b, generator=g, dtype=torch.float64), cfg.action_shift).float()
    eps_a = torch.randn(w.actions.shape, generator=g)
    sig = sa.view(b, 1, 1)
    xa = (1 - sig) * w.actions + sig * eps_a
    future = w.future + cond_noise * torch.randn(w.future.shape, generator=g)
    feature = net.action.encode(w.history, future, ctx)
    va = net.action(xa, sa, feature)
    action_loss = F.mse_loss(va, eps_a - w.actions)
    return video_loss, action_loss


# ----------------------------------------------------------------------------- the trainer


def _lr(step: int, total: int, peak: float, warmup: int) -> float:
    if step < warmup:
        return peak * (step + 1) / warmup
    p = (step - warmup) / max(total - warmup, 1)
    return peak * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(p, 1.0))))


STAGE_PARTS = {"ae": ("encoder", "decoder"), "wam": ("context", "video", "action")}
STATE_FILE = "train_state.safetensors"
STATE_META = "train_state.json"
LOG_FILE = "log.jsonl"


def _stage_params(net: TinyWAMNet, stage: str) -> list[tuple[str, torch.nn.Parameter]]:
    return [(n, p) for n, p in net.named_parameters() if n.split(".")[0] in STAGE_PARTS[stage]]


@dataclass
class TrainState:
    """Everything needed to continue a run: weights, EMA weights, optimizer, stage and step."""

    stage: str
    step: int
    net: TinyWAMNet
    ema: dict[str, Tensor]
    optimizer: torch.optim.Optimizer
    history: list[dict[str, Any]] = field(default_factory=list)
    """Validation records so far."""
    wall: float = 0.0
    """Seconds spent training so far (over all sessions of the run)."""


def _make_optimizer(net: TinyWAMNet, stage: str, cfg: TrainConfig) -> torch.optim.Optimizer:
    params = [p for _, p in _stage_params(net, stage)]
    lr = cfg.ae_lr if stage == "ae" else cfg.wam_lr
    return torch.optim.AdamW(params, lr=lr, weight_decay=cfg.weight_decay)


def save_state(
    state: TrainState, directory: Path, model_cfg: TinyWAMConfig, cfg: TrainConfig
) -> None:
    """Write the resumable state (`STATE_FILE` tensors, `STATE_META` JSON) as one unit.

    The two files must agree (tensors of step k with the JSON of step k), so `directory` is
    replaced whole by a copy holding both (`atomic_write_folder`, its other files carried over
    as hard links): a crash at any point leaves the previous pair or the new one.
    """
    tensors = {
        f"net.{k}": v.detach().clone().contiguous() for k, v in state.net.state_dict().items()
    }
    tensors.update({f"ema.{k}": v.clone().contiguous() for k, v in state.ema.items()})
    opt = state.optimizer.state_dict()
    for idx, st in opt["state"].items():
        for key, val in st.items():
            tensors[f"opt.{idx}.{key}"] = torch.as_tensor(val).clone().contiguous()
    meta = {
        "stage": state.stage,
        "step": state.step,
        "wall": state.wall,
        "history": state.history,
        "param_groups": opt["param_groups"],
        "model": to_dict(model_cfg),
        "train": to_dict(cfg),
    }

    def write(folder: Path) -> None:
        save_file(tensors, str(folder / STATE_FILE))
        (folder / STATE_META).write_text(json.dumps(meta, indent=1))

    atomic_write_folder(directory, write, keep_other_entries=True)


def _append_log(directory: Path, record: dict[str, Any]) -> None:
    """Append one validation record to the run's log; opened per record because checkpoint
    writes replace the run folder, so a handle held across them could point at an old copy."""
    with (directory / LOG_FILE).open("a") as fh:
        fh.write(json.dumps(record) + "\n")


def load_state(directory: Path) -> tuple[TrainState, TinyWAMConfig, TrainConfig]:
    """Inverse of `save_state`."""
    meta = json.loads((directory / STATE_META).read_text())
    tensors = load_file(str(directory / STATE_FILE))
    model_cfg = from_dict(TinyWAMConfig, meta["model"])
    cfg = from_dict(TrainConfig, meta["train"])
    net = TinyWAMNet(model_cfg)
    net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
    ema = {k[4:]: v for k, v in tensors.items() if k.startswith("ema.")}
    optimizer = _make_optimizer(net, meta["stage"], cfg)
    opt_state: dict[int, dict[str, Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, idx, key = k.split(".", 2)
            opt_state.setdefault(int(idx), {})[key] = v
    optimizer.load_state_dict({"state": opt_state, "param_groups": meta["param_groups"]})
    state = TrainState(
        stage=meta["stage"],
        step=meta["step"],
        net=net,
        ema=ema,
        optimizer=optimizer,
        history=meta["history"],
        wall=meta["wall"],
    )
    return state, model_cfg, cfg


@torch.no_grad()
def encode_all(net: TinyWAMNet, frames: np.ndarray, batch: int = 512) -> Tensor:
    """Standardized latents of every frame: [F, C, s, s]."""
    out = [
        net.encode(torch.from_numpy(frames[i : i + batch])) for i in range(0, len(frames), batch)
    ]
    return torch.cat(out)


@torch.no_grad()
def _set_latent_stats(net: TinyWAMNet, demos: DemoArrays, split: Split) -> None:
    """Per-channel mean and std of the raw encoder output over (a sample of) training frames."""
    rows = np.concatenate(
        [
            np.arange(demos.offsets[e], demos.offsets[e] + demos.lengths[e] + 1)
            for e in np.concatenate([split.train_clean, split.train_hard])
        ]
    )
    rows = rows[:: max(1, len(rows) // 8192)]
    x = torch.from_numpy(demos.frames[rows]).permute(0, 3, 1, 2).float() / 127.5 - 1.0
    z = torch.cat([net.encoder(x[i : i + 512]) for i in range(0, len(x), 512)])
    net.latent_mean.copy_(z.mean(dim=(0, 2, 3)))
    net.latent_std.copy_(z.std(dim=(0, 2, 3)).clamp_min(1e-3))


def _validate(
    net: TinyWAMNet,
    stage: str,
    demos: DemoArrays,
    split: Split,
    latents: Tensor | None,
    cfg: TrainConfig,
) -> dict[str, float]:
    """Mean losses on `val_batches` fixed validation batches (same every time)."""
    pools = (split.val, split.val[:0], 0.0)
    net.eval()
    out: dict[str, list[float]] = {}
    with torch.no_grad():
        for i in range(cfg.val_batches):
            g = torch.Generator().manual_seed(derive_seed(cfg.seed, "val", stage, i))
            if stage == "ae":
                loss = ae_loss(net, frame_batch(demos, pools, cfg.ae_batch, g))
                out.setdefault("val_recon", []).append(float(loss))
            else:
                assert latents is not None
                eps = _draw_episodes(demos, pools, cfg.wam_batch, g, weight_by_length=True)
                w = window_batch(demos, latents, net.cfg, eps, g)
                lv, la = wam_losses(net, w, g, 0.0)
                out.setdefault("val_video", []).append(float(lv))
                out.setdefault("val_action", []).append(float(la))
    net.train()
    return {k: float(np.mean(v)) for k, v in out.items()}


def _swap_in_ema(net: TinyWAMNet, ema: dict[str, Tensor]) -> dict[str, Tensor]:
    """Load the EMA weights into `net`; return the raw weights they replaced."""
    raw = {n: p.detach().clone() for n, p in net.named_parameters() if n in ema}
    with torch.no_grad():
        for n, p in net.named_parameters():
            if n in ema:
                p.copy_(ema[n])
    return raw


def _restore(net: TinyWAMNet, raw: dict[str, Tensor]) -> None:
    with torch.no_grad():
        for n, p in net.named_parameters():
            if n in raw:
                p.copy_(raw[n])


def train(
    demos: DemoArrays,
    cfg: TrainConfig,
    out: str | Path,
    model_cfg: TinyWAMConfig | None = None,
    *,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
    meta: dict[str, Any] | None = None,
) -> TinyWAMNet:
    """Train a TinyWAM on `demos` and save it to `out` (`model.safetensors`, `config.json`).

    Args:
        demos: the demonstrations (`load_demos`).
        cfg: the training config.
        out: the run directory: the resumable state, `log.jsonl` and the final model go there.
        model_cfg: the architecture (default: `TinyWAMConfig` over the demos' tasks).
        resume: continue from `out`'s last saved state if there is one (its configs win).
        progress: show tqdm progress bars.
        stop_after: stop (after saving the state) once this many steps of the whole run are
            done, counting AE steps then WAM steps: an interruption, for tests.
        meta: more JSON metadata for the saved model's config.json (e.g. the dataset's camera,
            so that evaluation renders what the model was trained on).

    Returns:
        The trained network (EMA weights), in eval mode.
    """
    out = Path(out)
    # a checkpoint write that died leaves its temporary folder beside `out` (or, between the
    # renames of a swap, `out` moved aside): clean up, or put it back, before looking at `out`
    remove_stale_temporaries(Path(os.path.realpath(out)).parent)
    out.mkdir(parents=True, exist_ok=True)
    (out / LOG_FILE).touch()
    torch.set_num_threads(cfg.threads)
    state: TrainState | None = None
    if resume and (out / STATE_META).exists():
        state, model_cfg, saved_cfg = load_state(out)
        if saved_cfg != cfg:
            changed = [k for k, v in to_dict(cfg).items() if to_dict(saved_cfg)[k] != v]
            print(f"resuming with the saved training config (ignoring changes to {changed})")
        cfg = saved_cfg
    if model_cfg is None:
        model_cfg = TinyWAMConfig(tasks=demos.tasks)
    if tuple(model_cfg.tasks) != tuple(demos.tasks):
        raise ValueError(
            f"the model's tasks {model_cfg.tasks} differ from the data's {demos.tasks}"
        )
    split = split_episodes(demos, cfg)
    if state is None:
        torch.manual_seed(derive_seed(cfg.seed, "init"))
        net = TinyWAMNet(model_cfg)
        train_rows = np.concatenate([split.train_clean, split.train_hard])
        rows = np.concatenate(
            [
                np.arange(demos.offsets[e], demos.offsets[e] + demos.lengths[e] + 1)
                for e in train_rows
            ]
        )
        states = torch.from_numpy(demos.states[rows])
        net.state_mean.copy_(states.mean(0))
        net.state_std.copy_(states.std(0).clamp_min(1e-3))
        state = TrainState(
            stage="ae",
            step=0,
            net=net,
            ema={n: p.detach().clone() for n, p in _stage_params(net, "ae")},
            optimizer=_make_optimizer(net, "ae", cfg),
        )
    done_before = 0 if state.stage == "ae" else cfg.ae_steps
    for stage in ("ae", "wam"):
        total = cfg.ae_steps if stage == "ae" else cfg.wam_steps
        if stage == "ae" and state.stage == "wam":
            continue
        if stage == "wam" and state.stage == "ae":
            # the autoencoder is final: its EMA weights, standardization, then the flows' stage
            _swap_in_ema(state.net, state.ema)
            _set_latent_stats(state.net, demos, split)
            state.stage, state.step = "wam", 0
            state.ema = {n: p.detach().clone() for n, p in _stage_params(state.net, "wam")}
            state.optimizer = _make_optimizer(state.net, "wam", cfg)
            done_before = cfg.ae_steps
            save_state(state, out, model_cfg, cfg)
        latents = encode_all(state.net, demos.frames) if stage == "wam" else None
        net = state.net.train()
        params = _stage_params(net, stage)
        peak = cfg.ae_lr if stage == "ae" else cfg.wam_lr
        bar = tqdm(
            total=total, initial=state.step, desc=stage, disable=not progress, dynamic_ncols=True
        )
        t_resume = time.perf_counter()
        wall0 = state.wall
        while state.step < total:
            if stop_after is not None and done_before + state.step >= stop_after:
                state.wall = wall0 + time.perf_counter() - t_resume
                save_state(state, out, model_cfg, cfg)
                bar.close()
                return net.eval()
            i = state.step
            g = torch.Generator().manual_seed(derive_seed(cfg.seed, stage, i))
            pools = _episode_pool(demos, split, cfg, i / total)
            for group in state.optimizer.param_groups:
                group["lr"] = _lr(i, total, peak, cfg.warmup)
            if stage == "ae":
                loss = ae_loss(net, frame_batch(demos, pools, cfg.ae_batch, g))
                parts = {"recon": loss.item()}
            else:
                assert latents is not None  # encoded for the wam stage
                eps = _draw_episodes(demos, pools, cfg.wam_batch, g, weight_by_length=True)
                w = window_batch(demos, latents, model_cfg, eps, g)
                lv, la = wam_losses(net, w, g, cfg.action_cond_noise)
                loss = lv + la
                parts = {"video": lv.item(), "action": la.item()}
            state.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_([p for _, p in params], cfg.grad_clip)
            state.optimizer.step()
            with torch.no_grad():
                d = min(cfg.ema, (1 + i) / (10 + i))  # a short EMA early on
                for n, p in params:
                    state.ema[n].lerp_(p.detach(), 1 - d)
            state.step += 1
            bar.update(1)
            bar.set_postfix({k: f"{v:.4f}" for k, v in parts.items()})
            last = state.step == total
            if state.step % cfg.val_every == 0 or last:
                raw = _swap_in_ema(net, state.ema)
                val = _validate(net, stage, demos, split, latents, cfg)
                _restore(net, raw)
                state.wall = wall0 + time.perf_counter() - t_resume
                rec = {
                    "stage": stage,
                    "step": state.step,
                    "wall": round(state.wall, 1),
                    **parts,
                    **val,
                }
                state.history.append(rec)
                _append_log(out, rec)
                bar.write(
                    " ".join(
                        f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in rec.items()
                    )
                )
            if state.step % cfg.checkpoint_every == 0 or last:
                state.wall = wall0 + time.perf_counter() - t_resume
                save_state(state, out, model_cfg, cfg)
        bar.close()
    net = copy.deepcopy(state.net)
    _swap_in_ema(net, state.ema)
    final = [r for r in state.history if r["stage"] == "wam"][-1:] + [
        r for r in state.history if r["stage"] == "ae"
    ][-1:]
    extra = {
        "train": to_dict(cfg),
        "final_validation": final,
        "train_wall_seconds": round(state.wall, 1),
        "episodes": {
            "train_clean": len(split.train_clean),
            "train_hard": len(split.train_hard),
            "val": len(split.val),
        },
        **(meta or {}),
    }
    # weights and config as one unit: a reader never loads weights with another run's config
    atomic_write_folder(
        out, lambda folder: save_model(net, folder, extra=extra), keep_other_entries=True
    )
    return net.eval()
