"""Training a TinyWAM from demonstrations: the autoencoder stage, then the WAM stage.

    from wcd.wam.tiny.batches import load_demos
    from wcd.wam.tiny.train import TrainConfig, train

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
import functools
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from wcd.base.atomic import atomic_create_folder, remove_stale_temporaries
from wcd.base.seeds import derive_seed
from wcd.config import to_dict
from wcd.wam.tiny.batches import (
    DemoArrays,
    Split,
    draw_episodes,
    episode_pool,
    frame_batch,
    split_episodes,
    window_batch,
)
from wcd.wam.tiny.checkpoint import (
    LOG_FILE,
    TrainState,
    append_log,
    clean_checkpoints,
    last_checkpoint,
    load_last_good_state,
    make_optimizer,
    save_model,
    save_state,
    stage_params,
)
from wcd.wam.tiny.losses import ae_loss, wam_losses
from wcd.wam.tiny.model import TinyWAMConfig, TinyWAMNet
from wcd.wam.tiny.train_config import TrainConfig

__all__ = ["TrainConfig", "snapshot_folder", "train"]

SNAPSHOTS = "snapshots"


def _lr(step: int, total: int, peak: float, warmup: int) -> float:
    """Learning rate of `step` of `total`: linear warm-up to `peak`, then cosine to a tenth."""
    if step < warmup:
        return peak * (step + 1) / warmup
    p = (step - warmup) / max(total - warmup, 1)
    return peak * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(p, 1.0))))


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
                eps = draw_episodes(demos, pools, cfg.wam_batch, g, weight_by_length=True)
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
        out: the run folder: the resumable state (`checkpoints/`, see `wcd.wam.tiny.checkpoint`),
            `log.jsonl`, the snapshots and the final model go there.
        model_cfg: the architecture (default: `TinyWAMConfig` over the demos' tasks).
        resume: continue from `out`'s last saved state if there is one (its configs win). A
            folder that holds a run's state must be resumed: a fresh run there raises a
            ValueError, since its step folders would mix with the old run's.
        progress: show tqdm progress bars.
        stop_after: stop (after saving the state) once this many steps of the whole run are
            done, counting AE steps then WAM steps: an interruption, for tests.
        meta: more JSON metadata for the saved model's config.json (e.g. the dataset's camera,
            so that evaluation renders what the model was trained on).

    Returns:
        The trained network (EMA weights), in eval mode.
    """
    # a task without an episode would still become one the model claims to know, untrained
    counts = np.bincount(demos.task_index, minlength=len(demos.tasks))
    empty = [t for t, c in zip(demos.tasks, counts, strict=True) if c == 0]
    if empty:
        raise ValueError(f"no episodes of the tasks {', '.join(empty)} to train on")
    out = Path(out)
    saved = last_checkpoint(out)
    if saved is not None and not resume:
        raise ValueError(f"{out} already holds a run (state in {saved}): resume it instead")
    out.mkdir(parents=True, exist_ok=True)
    # what writers that died left: temporary folders, a step folder the pointer never named
    clean_checkpoints(out)
    remove_stale_temporaries(out / SNAPSHOTS)
    (out / LOG_FILE).touch()
    state: TrainState | None = None
    data = demos.digest()
    if saved is not None:
        state, model_cfg, saved_cfg, _ = load_last_good_state(out, saved)
        if state.data is not None and state.data != data:  # one run, one set of demonstrations
            raise ValueError(
                f"{out} trains on other demonstrations (digest {state.data[:12]}..., these "
                f"{data[:12]}...): resume it on the same data, or start a new run"
            )
        state.data = data  # a state saved before digests: its later resumes are checked
        if saved_cfg != cfg:
            changed = [k for k, v in to_dict(cfg).items() if to_dict(saved_cfg)[k] != v]
            print(f"resuming with the saved training config (ignoring changes to {changed})")
        cfg = saved_cfg
    # the saved run's threads: another count sums in another order and changes the weights
    torch.set_num_threads(cfg.threads)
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
            ema={n: p.detach().clone() for n, p in stage_params(net, "ae")},
            optimizer=make_optimizer(net, "ae", cfg),
            data=data,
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
            state.ema = {n: p.detach().clone() for n, p in stage_params(state.net, "wam")}
            state.optimizer = make_optimizer(state.net, "wam", cfg)
            done_before = cfg.ae_steps
            save_state(state, out, model_cfg, cfg)
        latents = encode_all(state.net, demos.frames) if stage == "wam" else None
        net = state.net.train()
        params = stage_params(net, stage)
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
            pools = episode_pool(demos, split, cfg, i / total)
            for group in state.optimizer.param_groups:
                group["lr"] = _lr(i, total, peak, cfg.warmup)
            if stage == "ae":
                loss = ae_loss(net, frame_batch(demos, pools, cfg.ae_batch, g), cfg.ae_detail)
                parts = {"recon": loss.item()}
            else:
                assert latents is not None  # encoded for the wam stage
                eps = draw_episodes(demos, pools, cfg.wam_batch, g, weight_by_length=True)
                w = window_batch(demos, latents, model_cfg, eps, g)
                lv, la = wam_losses(net, w, g, cfg.action_cond_noise)
                loss = lv + la
                parts = {"video": lv.item(), "action": la.item()}
            if not torch.isfinite(loss):  # NaN weights would follow, and be saved
                raise FloatingPointError(
                    f"the {stage} loss is {loss.item()} at step {state.step + 1}: the run stops "
                    f"before the step; its last good state is in {out}"
                )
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
                append_log(out, rec)
                bar.write(
                    " ".join(
                        f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in rec.items()
                    )
                )
            if state.step % cfg.checkpoint_every == 0 or last:
                state.wall = wall0 + time.perf_counter() - t_resume
                save_state(state, out, model_cfg, cfg)
            if stage == "wam" and cfg.snapshot_minutes:
                state.wall = wall0 + time.perf_counter() - t_resume
                _write_due_snapshots(state, out, cfg, split, meta)
        bar.close()
    net = _ema_model(state)
    save_model(net, out, extra=_model_meta(state, cfg, split, meta))  # each file atomically
    return net.eval()


def _ema_model(state: TrainState) -> TinyWAMNet:
    """A copy of the run's network with its EMA weights (the weights that are saved)."""
    net = copy.deepcopy(state.net)
    _swap_in_ema(net, state.ema)
    return net


def _model_meta(
    state: TrainState, cfg: TrainConfig, split: Split, meta: dict[str, Any] | None
) -> dict[str, Any]:
    """The training facts a saved model's config.json carries."""
    final = [r for r in state.history if r["stage"] == "wam"][-1:] + [
        r for r in state.history if r["stage"] == "ae"
    ][-1:]
    return {
        "train": to_dict(cfg),
        "final_validation": final,
        "train_wall_seconds": round(state.wall, 1),
        "wam_step": state.step if state.stage == "wam" else 0,
        "episodes": {
            "train_clean": len(split.train_clean),
            "train_hard": len(split.train_hard),
            "val": len(split.val),
        },
        **(meta or {}),
    }


def _save_into(net: TinyWAMNet, extra: dict[str, Any], folder: Path) -> None:
    save_model(net, folder, extra=extra)


def snapshot_folder(out: str | Path, minutes: float) -> Path:
    """Where `TrainConfig.snapshot_minutes` puts the model exported at `minutes`."""
    return Path(out) / SNAPSHOTS / f"{minutes:g}min"


def _write_due_snapshots(
    state: TrainState, out: Path, cfg: TrainConfig, split: Split, meta: dict[str, Any] | None
) -> None:
    """Export the EMA model once the run's training time passes each snapshot minute."""
    for minutes in cfg.snapshot_minutes:
        folder = snapshot_folder(out, minutes)
        if state.wall >= 60 * minutes and not folder.exists():
            net = _ema_model(state)
            extra = _model_meta(state, cfg, split, meta)
            # the whole folder or none: a snapshot that exists is never written again
            atomic_create_folder(folder, functools.partial(_save_into, net, extra))
