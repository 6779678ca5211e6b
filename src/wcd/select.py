"""Selectors: which of the N candidates to execute, given the step's scores.

The paper's ablation (Table 4) plus the privileged upper bound:

| selector    | video score                          | action score | online predictor |
|-------------|--------------------------------------|--------------|------------------|
| random      | -                                    | -            | -                |
| action      | -                                    | path effort  | -                |
| surprisal   | flow surprisal                       | -            | -                |
| predictor   | predictor (random before warm-up)    | -            | yes              |
| wcd         | surprisal -> predictor after warm-up | path effort  | yes              |
| oracle      | hindsight error from the simulator (privileged: branch and execute all) |
| magnitude   | -                                    | largest mean absolute action | - |
| oracle-progress | task progress from the simulator: success within the chunk, else the reward at its end (privileged) |

Reward-free selectors beyond the paper (what a robot has at decision time, and learned heads
trained on demonstrations alone):

| selector      | video score                                  | action score | online predictor |
|---------------|----------------------------------------------|--------------|------------------|
| demo-progress | demonstration progress of the last imagined frame (a learned head) | - | - |
| wcd-progress  | WCD's fused score + a weighted z-score of demonstration progress | path effort | yes |
| coherence     | -                                            | distance of the first actions from the last executed one (random at an episode's first step) | - |
| motion        | most imagined change of the scene (from the last real frame on) | - | - |
| consensus-action | - | the medoid of the action chunks | - |
| consensus-latent | the medoid of the imagined futures | - | - |
| lookahead     | demonstration progress at the end of the future imagined `lookahead_chunks` chunks ahead (a learned head) | - | - |
| lookahead-motion | most imagined change over the future imagined `lookahead_chunks` chunks ahead | - | - |

Not reward-free, and labelled so (`trained_on_rewards`): `verifier`, the most chunk progress a
verifier predicts from the candidates' imagined latents, actions and context; it is trained on a
per-step testbed's simulator labels (`wcd testbed probe`), the peer of V-GPS and RoboMonkey.

Each selector says which scores it needs at a step (`needs`), so the planner computes only those:
after warm-up, WCD no longer asks for surprisal and the divergence replay is skipped.

`SELECTORS` is the one registry of selectors: name -> class, each class carrying its table label
and whether it is privileged. The evaluation's variants (`wcd.eval.config.VARIANTS`) are derived
from it; those marked `in_default_sweep = False` run only when a sweep names them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar, Literal

import torch
from torch import Tensor

from wcd.scores.normalize import argmin_choice, fuse, zscore
from wcd.scores.registry import SCORES, Score, privileged_scores

SelectorName = Literal[
    "random",
    "action",
    "surprisal",
    "predictor",
    "wcd",
    "oracle",
    "oracle-progress",
    "first",
    "magnitude",
    "demo-progress",
    "wcd-progress",
    "coherence",
    "motion",
    "verifier",
    "consensus-action",
    "consensus-latent",
    "lookahead",
    "lookahead-motion",
]
PRIVILEGED_SCORES: frozenset[Score] = privileged_scores()
"""Scores only a simulator that executed every candidate can give (`wcd.planner.HindsightFn`)."""


class StepScores:
    """Raw scores of the N candidates of one step, [N] each, by their names in `SCORES`; a score
    that was not computed is absent. Lower is better for all but ``progress``.

    Args:
        n: the number of candidates.
        first: whether this is the episode's first decision (no chunk executed before it).
        values: {score name: [N] tensor or None (not computed)}.
    """

    def __init__(self, n: int, first: bool = False, **values: Tensor | None) -> None:
        unknown = sorted(set(values) - set(SCORES))
        if unknown:
            raise ValueError(f"unknown scores {unknown}; the registered ones are {list(SCORES)}")
        self.n = n
        self.first = first
        self.values: dict[str, Tensor] = {k: v for k, v in values.items() if v is not None}

    def get(self, name: Score) -> Tensor:
        value = self.values.get(name)
        if value is None:
            raise ValueError(f"the selector needs the {name} score, which was not computed")
        return value

    def find(self, name: Score) -> Tensor | None:
        """The score, or None where it was not computed."""
        return self.values.get(name)

    def set(self, name: Score, value: Tensor) -> None:
        if name not in SCORES:
            raise ValueError(f"unknown score {name!r}; the registered ones are {list(SCORES)}")
        self.values[name] = value


@dataclass
class Choice:
    """A selector's decision."""

    index: int
    """The chosen candidate."""
    fused: Tensor | None = None
    """[N] the fused score c_n the choice minimized, where one exists."""
    video_score: str | None = None
    """Which score stood for the video side (surprisal or predictor), if any."""


class Selector:
    """Base class: `needs` the scores for this step, then `choose`."""

    name: ClassVar[str]
    label: ClassVar[str]
    """How tables and figures name the selector."""
    privileged: ClassVar[bool] = False
    """Whether it needs the hindsight errors of every candidate, i.e. a simulator that can be
    branched to execute them all; no deployable robot has them."""
    variant: ClassVar[bool] = True
    """Whether the evaluation runs it as a variant of its own."""
    trained_on_rewards: ClassVar[bool] = False
    """Whether it reads a head trained on the simulator's task progress (a learned verifier):
    deployable, but not reward-free."""
    in_default_sweep: ClassVar[bool] = True
    """Whether a sweep that names no variants runs it. Selectors added after the paper's sweeps
    run only when named, so that a default sweep stays the one already run (its fingerprint
    too)."""

    def needs(self, warm: bool) -> set[Score]:
        raise NotImplementedError

    def uniform(self, warm: bool, first: bool = False) -> bool:
        """Whether the choice at this phase (`first`: the episode's first decision) is a uniform
        draw from the generator that ignores every score: a step's recorded scores do not
        determine it, only its expectation."""
        return False

    def choose(
        self,
        scores: StepScores,
        lam: float,
        warm: bool,
        generator: torch.Generator,
        z_eps: float = 1e-6,
    ) -> Choice:
        raise NotImplementedError


def _random(n: int, generator: torch.Generator) -> int:
    return int(torch.randint(0, n, (1,), generator=generator).item())


def _argmin_of(scores: StepScores, name: Score, z_eps: float) -> Choice:
    z = zscore(scores.get(name), z_eps, name)
    return Choice(
        index=argmin_choice(z),
        fused=z,
        video_score=name if name in ("surprisal", "predictor") else None,
    )


class RandomN(Selector):
    """Uniformly random among the N candidates (with N = 1: the base policy)."""

    name = "random"
    label = "Random-N"

    def needs(self, warm: bool) -> set[Score]:
        return set()

    def uniform(self, warm: bool, first: bool = False) -> bool:
        return True

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        return Choice(index=_random(scores.n, generator))


class _LowestScore(Selector):
    """Lowest value of one score (z-scored within the step), at every phase."""

    score: ClassVar[Score]

    def needs(self, warm):
        return {self.score}

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        return _argmin_of(scores, self.score, z_eps)


class ActionOnly(_LowestScore):
    """Lowest action path effort."""

    name = "action"
    label = "Action-only"
    score = "effort"


class SurprisalOnly(_LowestScore):
    """Lowest video flow surprisal, throughout (no warm-up switch)."""

    name = "surprisal"
    label = "Surprisal-only"
    score = "surprisal"


class Magnitude(_LowestScore):
    """Largest mean absolute action: the candidate that acts most decisively (reward-free)."""

    name = "magnitude"
    label = "Action-magnitude"
    score = "magnitude"


class ImaginedMotion(_LowestScore):
    """Most imagined change of the scene: the candidate whose imagined future moves most
    (reward-free; the opposite of what world-coherence prefers)."""

    name = "motion"
    label = "Imagined-motion"
    score = "motion"
    in_default_sweep = False


class PredictorOnly(Selector):
    """Lowest predicted backward error once warm; uniformly random before (no labels yet)."""

    name = "predictor"
    label = "Predictor-only"

    def needs(self, warm):
        return {"predictor"} if warm else set()

    def uniform(self, warm, first=False):
        return not warm

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        if not warm:
            return Choice(index=_random(scores.n, generator))
        return _argmin_of(scores, "predictor", z_eps)


class WCD(Selector):
    """c_n = lambda z(video)_n + (1 - lambda) z(effort)_n; video = surprisal, predictor once warm."""

    name = "wcd"
    label = "WCD"

    def needs(self, warm):
        return {"effort", "predictor" if warm else "surprisal"}

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        fused, video_name = _wcd_fused(scores, lam, warm, z_eps)
        return Choice(index=argmin_choice(fused), fused=fused, video_score=video_name)


def _wcd_fused(scores: StepScores, lam: float, warm: bool, z_eps: float) -> tuple[Tensor, Score]:
    """WCD's c_n [N] and the score that stood for the video side."""
    video_name: Score = "predictor" if warm else "surprisal"
    video = zscore(scores.get(video_name), z_eps, video_name)
    action = zscore(scores.get("effort"), z_eps, "effort")
    return fuse(video, action, lam), video_name


class DemoProgress(_LowestScore):
    """Furthest along the demonstrations: the candidate whose last imagined frame a head trained
    on demonstrations rates furthest through its task (reward-free; needs the head)."""

    name = "demo-progress"
    label = "Demo-progress"
    score = "demo_progress"
    in_default_sweep = False


class WCDProgress(Selector):
    """c_n = WCD's fused score + w z(demo progress)_n: WCD, pulled towards the candidates that
    look further through the demonstrations (reward-free; needs the head)."""

    name = "wcd-progress"
    label = "WCD + demo-progress"
    in_default_sweep = False

    def __init__(self, progress_weight: float = 1.0) -> None:
        if not math.isfinite(progress_weight):
            raise ValueError(f"progress_weight must be finite, got {progress_weight}")
        self.progress_weight = progress_weight

    def needs(self, warm):
        return {"effort", "predictor" if warm else "surprisal", "demo_progress"}

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        fused, video_name = _wcd_fused(scores, lam, warm, z_eps)
        progress = zscore(scores.get("demo_progress"), z_eps, "demo_progress")
        fused = fused + self.progress_weight * progress
        return Choice(index=argmin_choice(fused), fused=fused, video_score=video_name)


class Coherence(Selector):
    """Closest to what was just executed (Bidirectional Decoding's backward coherence, Liu et al.
    2024): the candidate whose first actions continue the previous chunk's last action, so that
    the robot does not switch between modes from chunk to chunk. At an episode's first step
    there is no previous chunk: a uniform pick."""

    name = "coherence"
    label = "Coherence (BID)"
    in_default_sweep = False

    def needs(self, warm):
        return {"coherence"}

    def uniform(self, warm, first=False):
        return first

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        if scores.first:
            return Choice(index=_random(scores.n, generator))
        return _argmin_of(scores, "coherence", z_eps)


def finite_choice(choice: Choice, actions: Tensor) -> Choice:
    """`choice`, or, where its candidate's actions are not all finite, the finite candidate the
    selector ranks best (the lowest finite fused score, else the lowest index): a chunk with
    NaN or inf is never returned to be executed. ValueError where no candidate's is finite.

    actions: [N, L, A], as they will be returned (after any cast)."""
    ok = torch.isfinite(actions.reshape(actions.shape[0], -1)).all(dim=1)
    if bool(ok[choice.index]):
        return choice
    if not bool(ok.any()):
        raise ValueError(
            "every candidate's actions are not finite (NaN or inf): no chunk to execute"
        )
    index = int(torch.nonzero(ok)[0])
    if choice.fused is not None:
        fused = torch.as_tensor(choice.fused, dtype=torch.float64)
        usable = ok & torch.isfinite(fused)
        if bool(usable.any()):
            worst = torch.full_like(fused, float(torch.finfo(fused.dtype).max))
            index = argmin_choice(torch.where(usable, fused, worst))
    return replace(choice, index=index)


def _finite_argmin(x: Tensor) -> Choice:
    """The lowest finite value (non-finite ones rank last); `fused` is the ranking."""
    x = torch.as_tensor(x, dtype=torch.float64)
    worst = torch.full_like(x, float(torch.finfo(x.dtype).max))
    ranked = torch.where(torch.isfinite(x), x, worst)
    return Choice(index=argmin_choice(ranked), fused=ranked)


class _SimulatorScore(Selector):
    """The best finite value of a score that only a simulator which executed every candidate
    can supply (privileged); `fused` is that score, signed so that lower is better."""

    privileged = True
    score: ClassVar[Score]
    higher_is_better: ClassVar[bool] = False

    def needs(self, warm):
        return {self.score}

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        x = torch.as_tensor(scores.get(self.score), dtype=torch.float64)
        lower_better = -x if self.higher_is_better else x
        return Choice(index=_finite_argmin(lower_better).index, fused=lower_better)


class OracleN(_SimulatorScore):
    """Lowest hindsight error: the candidate whose imagination comes truest."""

    name = "oracle"
    label = "Oracle-N"
    score = "hindsight"


class First(Selector):
    """Always candidate 0, the base policy's own sample, while every score is still computed:
    the base policy's episodes, scored (the testbed's decision states). Not an evaluation
    variant: its outcomes are Base's."""

    name = "first"
    label = "First (Base's sample)"
    variant = False

    def needs(self, warm):
        return set()

    def choose(self, scores, lam, warm, generator, z_eps=1e-6):
        return Choice(index=0)


class ConsensusAction(_LowestScore):
    """The medoid of the candidates' action chunks: the action most others agree with."""

    name = "consensus-action"
    label = "Consensus (actions)"
    score = "action_consensus"
    in_default_sweep = False


class ConsensusLatent(_LowestScore):
    """The medoid of the imagined futures: the future most others are compatible with."""

    name = "consensus-latent"
    label = "Consensus (futures)"
    score = "latent_consensus"
    in_default_sweep = False


class Lookahead(_LowestScore):
    """Furthest along the demonstrations at the end of the future imagined further
    (`wcd.scores.lookahead`; reward-free; needs the head and a backbone that imagines ahead)."""

    name = "lookahead"
    label = "Lookahead (demo-progress)"
    score = "lookahead_progress"
    in_default_sweep = False


class LookaheadMotion(_LowestScore):
    """Most imagined change over the future imagined further (reward-free)."""

    name = "lookahead-motion"
    label = "Lookahead (motion)"
    score = "lookahead_motion"
    in_default_sweep = False


class LearnedVerifier(_LowestScore):
    """The most chunk progress a learned verifier predicts (`wcd.scores.verifier`): trained on
    simulator labels, so not reward-free; needs the verifier file."""

    name = "verifier"
    label = "Verifier-N"
    score = "verifier"
    trained_on_rewards = True
    in_default_sweep = False


class ProgressOracle(_SimulatorScore):
    """Most task progress: a candidate whose chunk reaches success first, then the highest
    reward at the chunk's end. Greedy over one chunk, so a lower bound of what best-of-N could
    gain."""

    name = "oracle-progress"
    label = "Progress-Oracle-N"
    score = "progress"
    higher_is_better = True


SELECTORS: dict[str, type[Selector]] = {
    cls.name: cls
    for cls in (
        RandomN,
        ActionOnly,
        SurprisalOnly,
        PredictorOnly,
        WCD,
        OracleN,
        ProgressOracle,
        First,
        Magnitude,
        DemoProgress,
        WCDProgress,
        Coherence,
        ImaginedMotion,
        LearnedVerifier,
        ConsensusAction,
        ConsensusLatent,
        Lookahead,
        LookaheadMotion,
    )
}
"""Every selector by name, in the paper's order (the order of the evaluation's variants)."""


def make_selector(name: str, progress_weight: float = 1.0) -> Selector:
    """The selector registered under `name` (see SELECTORS); `progress_weight` is wcd-progress's
    weight of the demonstration progress (the other selectors take no setting)."""
    try:
        cls = SELECTORS[name]
    except KeyError:
        raise ValueError(f"unknown selector {name!r}; choose one of {sorted(SELECTORS)}") from None
    return WCDProgress(progress_weight) if cls is WCDProgress else cls()
