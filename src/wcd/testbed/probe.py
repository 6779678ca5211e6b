"""The foreseeability probe: a verifier trained on a per-step testbed's tune states, scored on
its test states.

    data = probe_data(load_states("runs/testbed-step-tune"), wam_tasks)
    verifier, history = train_verifier(data, wam_tasks, VerifierConfig())
    evaluate(verifier, probe_data(load_states("runs/testbed-step-test"), wam_tasks))

The label is privileged (each candidate's chunk progress in the simulator); the features are
the model's own (`wcd.scores.verifier`). Only differences within a decision state matter to a
selector, so the verifier learns them: its outputs, centred over a state's candidates, regress
the state's progress standardized within the state (states whose candidates all made the same
progress teach nothing and are left out of the loss). Its within-state Spearman correlation with
the progress and the progress its pick gains over a random pick, on test states, bound what any
rule over these features reaches; trained on fewer feature groups (`ablation`), they say which
features carry what it finds. Epochs are chosen on held-out tune episodes, never on test ones.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from torch import Tensor

from wcd.base.seeds import derive_seed
from wcd.base.stats import cluster_bootstrap, spearman
from wcd.scores.verifier import GROUPS, Shapes, Verifier, VerifierConfig
from wcd.testbed.store import State


@dataclass(frozen=True)
class ProbeData:
    """The stacked states of a testbed: S states of N candidates."""

    video: Tensor
    """[S, N, K, C, H, W] imagined latents."""
    actions: Tensor
    """[S, N, L, A]."""
    last_real: Tensor
    """[S, C, H, W]."""
    state: Tensor
    """[S, P] proprioception at the decision."""
    task: Tensor
    """[S] long, rows of the verifier's task embedding."""
    progress: np.ndarray
    """[S, N] float64 each candidate's chunk progress (the privileged label)."""
    episodes: tuple[str, ...]
    """[S] the episode of each state (task|scene|seed): intervals resample them."""
    scenes: tuple[str, ...]
    """[S]."""

    def __len__(self) -> int:
        return int(self.progress.shape[0])

    def subset(self, index: np.ndarray) -> ProbeData:
        idx = torch.as_tensor(index, dtype=torch.long)
        return ProbeData(
            self.video[idx],
            self.actions[idx],
            self.last_real[idx],
            self.state[idx],
            self.task[idx],
            self.progress[index],
            tuple(self.episodes[i] for i in index),
            tuple(self.scenes[i] for i in index),
        )

    @property
    def shapes(self) -> Shapes:
        _, _, k, c, h, w = self.video.shape
        _, _, length, dim = self.actions.shape
        return Shapes((c, h, w), k, (length, dim), int(self.state.shape[1]))


def probe_data(states: Sequence[State], tasks: Sequence[str]) -> ProbeData:
    """Stack the states of a testbed built since states record the proprioception."""
    if not states:
        raise ValueError("no decision states to probe")
    if not states[0].has("state"):
        raise ValueError("the testbed predates recorded proprioception; build it again")
    index = {t: i for i, t in enumerate(tasks)}
    unknown = sorted({s.line["task"] for s in states} - set(index))
    if unknown:
        raise ValueError(f"the testbed holds tasks the verifier does not know: {unknown}")

    def stack(name: str) -> Tensor:
        return torch.as_tensor(np.stack([s.array(name) for s in states]), dtype=torch.float32)

    return ProbeData(
        video=stack("video"),
        actions=stack("actions"),
        last_real=stack("last_real"),
        state=stack("state"),
        task=torch.tensor([index[s.line["task"]] for s in states], dtype=torch.long),
        progress=np.stack([s.progress for s in states]),
        episodes=tuple(s.episode for s in states),
        scenes=tuple(s.line["scene"] for s in states),
    )


def _standardized(progress: np.ndarray) -> tuple[Tensor, Tensor]:
    """[S, N] progress z-scored within each state, and [S] whether the state teaches anything
    (its candidates' progress differs)."""
    spread = progress.std(axis=1, keepdims=True)
    keep = spread[:, 0] > 1e-9
    z = (progress - progress.mean(axis=1, keepdims=True)) / np.where(spread > 1e-9, spread, 1.0)
    return torch.as_tensor(z, dtype=torch.float32), torch.as_tensor(keep)


def _fit_statistics(verifier: Verifier, data: ProbeData) -> None:
    """Standardize the verifier's inputs with the training data's statistics."""
    change = data.video - data.last_real[:, None, None]
    flat = data.actions.flatten(0, 1)
    verifier.latent_std.copy_(change.std().clamp_min(1e-6))
    verifier.action_mean.copy_(flat.mean(0))
    verifier.action_std.copy_(flat.std(0).clamp_min(1e-6))
    verifier.state_mean.copy_(data.state.mean(0))
    verifier.state_std.copy_(data.state.std(0).clamp_min(1e-6))


@torch.no_grad()
def predict(verifier: Verifier, data: ProbeData, batch: int = 256) -> np.ndarray:
    """[S, N] the verifier's progress of every candidate (higher: more progress)."""
    verifier.eval()
    out = []
    for start in range(0, len(data), batch):
        sl = slice(start, start + batch)
        out.append(
            verifier(
                data.video[sl], data.actions[sl], data.last_real[sl], data.state[sl], data.task[sl]
            )
        )
    return torch.cat(out).to(torch.float64).numpy()


def _mean_spearman(predicted: np.ndarray, progress: np.ndarray) -> float:
    rhos = [spearman(p, y) for p, y in zip(predicted, progress, strict=True)]
    finite = [r for r in rhos if math.isfinite(r)]
    return float(np.mean(finite)) if finite else math.nan


def check_disjoint(trained_on: Sequence[str], scored: Sequence[str]) -> None:
    """Refuse scoring a verifier on episodes it was trained on: its numbers there would be
    training-set numbers, not what it foresees."""
    shared = sorted(set(trained_on) & set(scored))
    if shared:
        raise ValueError(
            f"{len(shared)} of the scored episodes are among the verifier's training episodes "
            f"(first: {shared[0]}); score it on a testbed built with --testbed.split test, or "
            "with another --testbed.seed"
        )


def split_episodes(data: ProbeData, share: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """State indices of (train, held-out) with `share` of the episodes held out: at least one,
    and at least one left to train on."""
    if not 0.0 < share < 1.0:
        raise ValueError(f"the held-out share must be in (0, 1), got {share}")
    episodes = sorted(set(data.episodes))
    if len(episodes) < 2:
        raise ValueError(
            f"{len(episodes)} episode: holding episodes out needs at least 2; build more"
        )
    rng = np.random.default_rng(derive_seed(seed, "probe-split"))
    count = min(max(1, round(share * len(episodes))), len(episodes) - 1)
    held = set(rng.permutation(episodes)[:count].tolist())
    mask = np.array([e in held for e in data.episodes])
    return np.flatnonzero(~mask), np.flatnonzero(mask)


def train_verifier(
    data: ProbeData, tasks: Sequence[str], config: VerifierConfig, progress: bool = False
) -> tuple[Verifier, list[dict[str, float]]]:
    """A verifier trained on `data` (see the module docstring); returns it at the epoch with
    the best within-state Spearman on the held-out tune episodes, and every epoch's numbers."""
    torch.manual_seed(derive_seed(config.seed, "probe-init"))
    train_idx, val_idx = split_episodes(data, config.validation, config.seed)
    train, val = data.subset(train_idx), data.subset(val_idx)
    verifier = Verifier(data.shapes, tasks, config)
    _fit_statistics(verifier, train)
    target, keep = _standardized(train.progress)
    usable = torch.nonzero(keep).flatten()
    if len(usable) == 0:
        raise ValueError("no training state where the candidates' progress differs")
    optimizer = torch.optim.AdamW(
        verifier.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    generator = torch.Generator().manual_seed(derive_seed(config.seed, "probe-batches"))
    best: tuple[float, dict[str, Tensor]] = (-math.inf, {})
    history = []
    epochs: Iterable[int] = range(config.epochs)
    if progress:
        from tqdm import tqdm

        epochs = tqdm(epochs, desc="verifier", unit="epoch")
    for epoch in epochs:
        verifier.train()
        order = usable[torch.randperm(len(usable), generator=generator)]
        losses = []
        for start in range(0, len(order), config.batch):
            b = order[start : start + config.batch]
            out = verifier(
                train.video[b], train.actions[b], train.last_real[b], train.state[b], train.task[b]
            )
            centred = out - out.mean(dim=1, keepdim=True)
            loss = (centred - target[b]).pow(2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
        rho = _mean_spearman(predict(verifier, val), val.progress)
        history.append({"epoch": epoch, "loss": float(np.mean(losses)), "val_spearman": rho})
        if rho > best[0]:
            best = (rho, {k: v.detach().clone() for k, v in verifier.state_dict().items()})
    if best[1]:
        verifier.load_state_dict(best[1])
    # else no epoch ranked the held-out candidates at all (a verifier blind to what tells them
    # apart scores them alike): the last epoch's weights stand, unless they are not numbers
    if not all(torch.isfinite(p).all() for p in verifier.parameters()):
        raise ValueError("the verifier's training diverged: its weights are not finite")
    return verifier.eval(), history


def evaluate(verifier: Verifier, data: ProbeData) -> dict[str, Any]:
    """The verifier's pick against `data`'s progress: mean within-state Spearman, the progress
    its pick gains over a random pick and the progress oracle's gain, with intervals resampling
    episodes; overall and per scene."""
    predicted = predict(verifier, data)
    if not np.isfinite(predicted).all():
        raise ValueError("the verifier predicts non-finite progress for some candidates")
    return _pick_metrics(predicted, data)


def _pick_metrics(predicted: np.ndarray, data: ProbeData) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for scene in (None, *sorted(set(data.scenes))):
        acc: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
        for i, (p, y) in enumerate(zip(predicted, data.progress, strict=True)):
            if scene is not None and data.scenes[i] != scene:
                continue
            episode = data.episodes[i]
            rho = spearman(p, y)
            if math.isfinite(rho):
                acc["spearman"][episode].append(rho)
            acc["gain"][episode].append(float(y[int(np.argmax(p))] - y.mean()))
            acc["oracle_gain"][episode].append(float(y.max() - y.mean()))
        metrics: dict[str, Any] = {}
        for name in ("spearman", "gain", "oracle_gain"):
            # no finite correlation where the probe scores every candidate of a state alike
            per_episode = acc[name]
            if not per_episode:
                metrics[name] = {"mean": math.nan, "lo": math.nan, "hi": math.nan, "states": 0}
                continue
            mean, lo, hi, count = cluster_bootstrap(list(per_episode.values()))
            metrics[name] = {"mean": mean, "lo": lo, "hi": hi, "states": count}
        gain, oracle = metrics["gain"]["mean"], metrics["oracle_gain"]["mean"]
        metrics["capture"] = gain / oracle if oracle > 0 else math.nan
        out["all" if scene is None else scene] = metrics
    return out


def ablation(
    tune: ProbeData, test: ProbeData, tasks: Sequence[str], config: VerifierConfig
) -> dict[str, dict[str, Any]]:
    """The probe on test states trained with every feature group, each group alone and all but
    each group: which features carry what it finds."""
    variants: dict[str, tuple[str, ...]] = {"all": GROUPS}
    for group in GROUPS:
        variants[f"only {group}"] = (group,)
        variants[f"without {group}"] = tuple(g for g in GROUPS if g != group)
    out = {}
    for name, groups in variants.items():
        verifier, _ = train_verifier(tune, tasks, replace(config, groups=groups))
        out[name] = evaluate(verifier, test)["all"]
    return out


def probe_lines(result: dict[str, Any]) -> list[str]:
    """A plain-text table of the probe's test numbers (and its ablation, where run)."""

    def cell(m: dict[str, Any], digits: int) -> str:
        return f"{m['mean']:+.{digits}f} [{m['lo']:+.{digits}f}, {m['hi']:+.{digits}f}]"

    def row(name: str, metrics: dict[str, Any]) -> str:
        return (
            f"{name:<22} {cell(metrics['spearman'], 3):>26} {cell(metrics['gain'], 4):>28} "
            f"{cell(metrics['oracle_gain'], 4):>28} {100 * metrics['capture']:>7.0f} %"
        )

    lines = [
        f"probe: trained on {result['tune_states']} tune states, scored on "
        f"{result['test_states']} test states",
        f"{'':<22} {'rho progress':>26} {'progress gain':>28} {'oracle gain':>28} {'capture':>9}",
    ]
    lines += [row(f"test {scene}", m) for scene, m in result["test"].items()]
    for name, m in result.get("ablation", {}).items():
        lines.append(row(name, m))
    return lines
