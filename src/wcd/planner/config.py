"""What the planner is configured with: `PlannerConfig`, and the learned heads a configuration
reads (`progress_head_for`, `verifier_for`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from wcd.config import LATER
from wcd.online.predictor import PredictorConfig
from wcd.online.updater import UPDATE_MODES, UpdateMode
from wcd.scores.demo_progress import ProgressHead, check_progress_head, load_progress_head
from wcd.scores.proposal import PROPOSALS, Proposal
from wcd.scores.registry import reads_head
from wcd.scores.surprisal import SurprisalConfig
from wcd.scores.verifier import Verifier, load_verifier
from wcd.select import Score, Selector, SelectorName, make_selector
from wcd.wam.protocol import WorldActionModel


@dataclass(frozen=True)
class PlannerConfig:
    """Everything that decides how the planner chooses."""

    n_candidates: int = 8
    """N, candidates sampled per decision step."""
    selector: SelectorName = "wcd"
    """random, action, surprisal, predictor, wcd, magnitude, oracle, oracle-progress, or the
    reward-free demo-progress, wcd-progress, lookahead (all three need progress_head),
    coherence, motion, consensus-action, consensus-latent and lookahead-motion, or verifier
    (needs verifier; trained on simulator labels, not reward-free), or first (Base's own sample
    with every score computed)."""
    lambda_base: float = 0.5
    """lambda_base, the fusion weight of the video score at the start of each episode."""
    z_eps: float = 1e-6
    """eps_s in the per-step z-score normalization."""
    backward_eps: float = 1e-8
    """eps_b in the fusion-weight update."""
    effort_eps: float = 1e-8
    """eps in the path-effort denominator."""
    exploration: float = 0.0
    """Probability of executing a uniformly random candidate instead of the selector's choice
    (so the buffer is not fed only the predictor's favourites). Off by default."""
    score_all: bool = False
    """Compute every score at every step (for analysis), not only those the selector uses."""
    score_lookahead: bool = field(default=False, metadata=LATER)
    """Also compute the lookahead scores at every step (`lookahead_motion`, and
    `lookahead_progress` where a progress head is given), which imagine lookahead_chunks - 1
    more chunks per candidate: what a testbed needs to rate the lookahead selectors. Costly, so
    off, and left out of score_all."""
    train_predictor: bool = True
    """Train the online predictor on every audited step. Off: the predictor is neither trained
    nor read (plain best-of-N keeps only the audit); selectors that read it refuse this."""
    predictor_update: UpdateMode = "inline"
    """When the predictor trains on a step's label: inline (inside `observe`, the paper's
    order; sweeps use it) or deferred (after the next decision has scored its candidates, in a
    background thread, while that chunk executes: each decision uses a predictor one label
    behind inline's, and a robot waits for nothing; `wcd serve` uses it).
    `wcd.online.updater` has the schedule, docs/results/latency.md the measurements."""
    seed: int = 0
    """Seeds episodes whose seed is not given to `reset`, and the predictor's initial weights."""
    surprisal: SurprisalConfig = field(default_factory=SurprisalConfig)
    """Video flow surprisal."""
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    """Online predictor and replay buffer."""
    progress_head: str | None = field(default=None, metadata=LATER)
    """A demonstration-progress head (the .safetensors file `wcd progress-head` writes, its
    .json beside it), trained on the backbone's latents: the demo-progress and wcd-progress
    selectors read it, and score_all records its score when it is given."""
    progress_weight: float = field(default=1.0, metadata=LATER)
    """wcd-progress: the weight of the demonstration progress's z-score added to WCD's fused
    score (0: WCD itself)."""
    verifier: str | None = field(default=None, metadata=LATER)
    """A verifier (the .safetensors file `wcd testbed probe` writes, its .json beside it),
    trained on the backbone's per-step testbed: the verifier selector reads it, and score_all
    records its score when it is given."""
    proposal: Proposal = field(default="independent", metadata=LATER)
    """How the N candidates are drawn: independent (video and action noise per candidate, the
    paper's), shared-action (one action-flow noise for all: they differ only by what they
    imagine), mean-action (each candidate's actions the mean of proposal_samples action-flow
    samples conditioned on its imagined future; its path effort is its first sample's)."""
    proposal_samples: int = field(default=4, metadata=LATER)
    """mean-action: action-flow samples averaged per imagined future."""
    lookahead_chunks: int = field(default=2, metadata=LATER)
    """lookahead and lookahead-motion: H, the chunks each candidate's future is imagined over
    (its own and H - 1 more, `wcd.scores.lookahead`)."""
    coherence_actions: int = field(default=2, metadata=LATER)
    """coherence: how many of a candidate's first actions are compared with the last action
    executed of the previous chunk."""

    def __post_init__(self) -> None:
        if self.n_candidates < 1:
            raise ValueError(f"n_candidates must be >= 1, got {self.n_candidates}")
        if not 0.0 <= self.exploration <= 1.0:
            raise ValueError(f"exploration must be in [0, 1], got {self.exploration}")
        if not 0.0 <= self.lambda_base <= 1.0:
            raise ValueError(f"lambda_base must be in [0, 1], got {self.lambda_base}")
        for name in ("z_eps", "backward_eps", "effort_eps"):
            # a zero or negative eps divides by zero or flips a ranking where a spread is small
            eps = getattr(self, name)
            if not (math.isfinite(eps) and eps > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {eps}")
        if not (math.isfinite(self.progress_weight) and self.progress_weight >= 0):
            raise ValueError(
                f"progress_weight must be >= 0 (0: WCD itself), got {self.progress_weight}"
            )
        if self.predictor_update not in UPDATE_MODES:
            raise ValueError(
                f"predictor_update must be one of {', '.join(UPDATE_MODES)}, "
                f"got {self.predictor_update!r}"
            )
        if self.proposal not in PROPOSALS:
            raise ValueError(
                f"proposal must be one of {', '.join(PROPOSALS)}, got {self.proposal!r}"
            )
        if self.proposal_samples < 1:
            raise ValueError(f"proposal_samples must be >= 1, got {self.proposal_samples}")
        if self.lookahead_chunks < 1:
            raise ValueError(f"lookahead_chunks must be >= 1, got {self.lookahead_chunks}")
        if self.coherence_actions < 1:
            raise ValueError(f"coherence_actions must be >= 1, got {self.coherence_actions}")
        # validates the name and the weight
        selector = make_selector(self.selector, self.progress_weight)
        if not self.train_predictor and ("predictor" in selector.needs(True) or self.score_all):
            raise ValueError(
                f"selector {self.selector!r} (or score_all) reads the online predictor: "
                "it needs train_predictor"
            )


def progress_head_for(
    model: WorldActionModel, config: PlannerConfig, head: ProgressHead | None = None
) -> ProgressHead | None:
    """The demonstration-progress head a planner of `config` over `model` reads: `head`, else
    the one saved at `config.progress_head`, checked against the backbone; None where neither
    is given. A ValueError (FileNotFoundError for a missing file) where the head does not fit
    the backbone, or where the selector needs a head and none is given."""
    if head is not None:
        check_progress_head(head, model)
    elif config.progress_head is not None:
        head = load_progress_head(config.progress_head, model)
    if head is None and reads_head(
        selector_needs(make_selector(config.selector, config.progress_weight)), "progress"
    ):
        raise ValueError(
            f"selector {config.selector!r} needs a demonstration-progress head: set "
            "progress_head to a file written by `wcd progress-head`"
        )
    if head is None and config.predictor.target == "demo-progress":
        raise ValueError(
            "predictor.target demo-progress labels the predictor with a demonstration-progress "
            "head: set progress_head to a file written by `wcd progress-head`"
        )
    return head


def verifier_for(model: WorldActionModel, config: PlannerConfig) -> Verifier | None:
    """The verifier saved at `config.verifier`, checked against the backbone; None where none is
    given. A ValueError (FileNotFoundError for a missing file) where it does not fit the
    backbone, or where the selector needs one and none is given."""
    verifier = None if config.verifier is None else load_verifier(config.verifier, model)
    if verifier is None and "verifier" in selector_needs(
        make_selector(config.selector, config.progress_weight)
    ):
        raise ValueError(
            f"selector {config.selector!r} needs a verifier: set verifier to a file written by "
            "`wcd testbed probe`"
        )
    return verifier


def selector_needs(selector: Selector) -> set[Score]:
    """The scores `selector` reads at either phase."""
    return selector.needs(False) | selector.needs(True)
