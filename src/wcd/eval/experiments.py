"""Named sweeps: the runs of docs/results/sweeps.md, docs/evaluation.md and docs/model-card.md.

``wcd eval --config NAME --out DIR`` runs one; further ``--sweep.*`` options override its
fields. Each is the `SweepConfig` of the command line it replaced, with the same fingerprint,
so the results folders of those command lines resume under the name
(tests/eval/test_experiments.py checks every one). The sweeps that ran on a backbone which is no
longer the reference name it (`V2`), so they run on it still; that changed their fingerprints
once, and `reward-free`'s, whose head moved to the new reference's. Their folders from before
hold ``checkpoint`` null and are refused as another sweep rather than continued.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from wcd.eval.config import SweepConfig
from wcd.online import PredictorConfig
from wcd.planner import PlannerConfig

WORKSPACE = "mt10-workspace"
"""The reference, MT10 seen from the `workspace` camera (docs/model-card.md); its sweeps name
it, so that they stay on it when the reference changes."""
REFERENCE_HEAD = "src/wcd/wam/tiny/reference-mt10-workspace/progress_head.safetensors"
"""The reference's demonstration-progress head (relative to the repository root: the path
enters the fingerprint as written)."""
WORKSPACE_PROTOCOL = "protocols/tinywam-mt10-workspace.json"
"""The reference's calibrated protocol (`wcd calibrate`; docs/benchmark.md)."""
WORKSPACE_VERIFIER = "results/testbed/verifier-workspace.safetensors"
"""The verifier (`wcd testbed probe`) trained on mt10-workspace's per-step tune testbed."""
V2 = "mt10"
"""TinyWAM v2 (`corner3`), the reference the sweeps named ``*-v2*`` ran on, which name it."""
V2_HEAD = "src/wcd/wam/tiny/reference-mt10/progress_head.safetensors"
"""v2's demonstration-progress head, which the sweeps of docs/results/sweeps.md read."""
V2_PROTOCOL = "protocols/tinywam-v2.json"
"""v2's calibrated protocol."""


@dataclass(frozen=True)
class Experiment:
    """A named sweep."""

    description: str
    """One line: what it measures and where its numbers are."""
    sweep: SweepConfig
    """The sweep it runs."""


_LEAN = {"hindsight_all": False, "score_all": False, "pilot_seeds": 0}
"""The settings of the selection sweeps on v1 and v2: only the oracles branch, only the
selector's scores are computed, no pilot."""


def _sweep(**fields: object) -> SweepConfig:
    return SweepConfig(**fields)  # type: ignore[arg-type]


def _magnitude(variants: tuple[str, ...], episodes: int) -> SweepConfig:
    return _sweep(
        tasks="mt10", scenes=("hard",), variants=variants, n=(8,), episodes=episodes, **_LEAN
    )


_V2_HARD = _sweep(
    tasks="mt10",
    scenes=("hard",),
    variants=(
        "base",
        "random",
        "wcd",
        "demo-progress",
        "wcd-progress",
        "motion",
        "oracle",
        "oracle-progress",
    ),
    n=(8,),
    episodes=20,
    checkpoint=V2,
    planner=PlannerConfig(progress_head=V2_HEAD),
    **_LEAN,
)

_ABLATION = ("base", "random", "action", "surprisal", "predictor", "wcd", "oracle-progress")
"""The paper's module ablation beside Base, Random-N and Progress-Oracle-N."""

_PROTOCOL_V2 = _sweep(
    tasks="mt10",
    scenes=("protocol",),
    protocol=V2_PROTOCOL,
    checkpoint=V2,
    variants=("base", "random", "wcd"),
    n=(8,),
    episodes=143,
    **_LEAN,
)

_PROTOCOL_WORKSPACE = dataclasses.replace(
    _PROTOCOL_V2, checkpoint=WORKSPACE, protocol=WORKSPACE_PROTOCOL
)

_PROGRESS_PREDICTOR = dataclasses.replace(
    _PROTOCOL_V2,
    variants=("base", "random", "predictor", "wcd"),
    episodes=43,
    planner=PlannerConfig(progress_head=V2_HEAD, predictor=PredictorConfig(target="demo-progress")),
)

_STANDARD_V2 = _sweep(
    tasks="mt10",
    scenes=("easy", "hard"),
    variants=("base", "random", "wcd"),
    n=(8,),
    episodes=50,
    checkpoint=V2,
    **_LEAN,
)

EXPERIMENTS: dict[str, Experiment] = {
    "mt10-hard": Experiment(
        "v1's main sweep: MT10 Hard, every default variant, N = 8, 20 episodes (results/sweeps.md)",
        _sweep(tasks="mt10", scenes=("hard",), episodes=20, n=(8,), hindsight_all=False),
    ),
    "scaling-hard": Experiment(
        "N = 2 and 4 of Random-N and WCD on the two tasks with headroom, Hard (results/sweeps.md)",
        _sweep(
            tasks="button-press-topdown,door-open",
            scenes=("hard",),
            episodes=8,
            n=(2, 4),
            variants=("base", "random", "wcd"),
            hindsight_all=False,
            pilot_seeds=0,
        ),
    ),
    "mt10-scaling": Experiment(
        "N-scaling over MT10 Hard, N = 2, 4, 6, 8 (paper Figure 6; not run yet, results/sweeps.md)",
        _sweep(n=(2, 4, 6, 8), variants=("base", "random", "action", "predictor", "wcd")),
    ),
    "quick": Experiment(
        "a quick look: 2 tasks, Hard, 3 episodes, N = 2 and 4, 60-step episodes (evaluation.md)",
        _sweep(tasks="drawer-close,reach", episodes=3, n=(2, 4), max_steps=60),
    ),
    "magnitude": Experiment(
        "Action-magnitude against Random-N and Progress-Oracle-N, MT10 Hard, 4 episodes",
        _magnitude(("base", "random", "magnitude", "oracle-progress"), 4),
    ),
    "magnitude-confirm": Experiment(
        "the confirmation run of Action-magnitude, MT10 Hard, 10 episodes (results/sweeps.md)",
        _magnitude(("base", "random", "magnitude"), 10),
    ),
    "mt10-hard-100": Experiment(
        "WCD, Action-magnitude and Progress-Oracle-N, MT10 Hard, 10 episodes "
        "(started, results/sweeps.md)",
        _magnitude(("base", "random", "wcd", "magnitude", "oracle-progress"), 10),
    ),
    "oracles-v2": Experiment(
        "selection headroom on v2: both oracles against Base, MT10 Hard, 8 episodes (model-card.md)",
        dataclasses.replace(_magnitude(("base", "oracle", "oracle-progress"), 8), checkpoint=V2),
    ),
    "v2-hard": Experiment(
        "the reward-free selectors on v2 with the shipped head, MT10 Hard, 20 episodes "
        "(results/sweeps.md)",
        _V2_HARD,
    ),
    "v2-easy": Experiment(
        "the Easy-scene check of v2-hard: WCD, motion, Progress-Oracle-N, 10 episodes "
        "(results/sweeps.md)",
        dataclasses.replace(
            _V2_HARD,
            scenes=("easy",),
            variants=("base", "random", "wcd", "motion", "oracle-progress"),
            episodes=10,
        ),
    ),
    "protocol-v2": Experiment(
        "the main contrasts on v2's calibrated protocol: Base, Random-N and WCD, N = 8, 143 "
        "episodes per task (docs/results/protocol.md)",
        _PROTOCOL_V2,
    ),
    "protocol-v2-ablation": Experiment(
        "the paper's module ablation and Progress-Oracle-N on the same protocol, 43 episodes "
        "per task (docs/results/protocol.md)",
        dataclasses.replace(
            _PROTOCOL_V2,
            variants=_ABLATION,
            episodes=43,
        ),
    ),
    "protocol-v2-scaling": Experiment(
        "N-scaling on the same protocol (the paper's Figure 6): Random-N and WCD at N = 2, 4 "
        "and 16, 43 episodes per task (docs/results/protocol.md)",
        dataclasses.replace(_PROTOCOL_V2, n=(2, 4, 16), episodes=43),
    ),
    "protocol-v2-progress-predictor": Experiment(
        "the online predictor aimed at progress (predictor.target demo-progress, the shipped "
        "head) on the same protocol: Predictor-only and WCD, 43 episodes per task "
        "(docs/results/protocol.md)",
        _PROGRESS_PREDICTOR,
    ),
    "protocol-v2-progress-confirm": Experiment(
        "the confirmation of WCD with the predictor aimed at progress, on fresh seeds (sweep "
        "seed 1): Base, Random-N and WCD, 100 episodes per task (docs/results/selection.md)",
        dataclasses.replace(
            _PROGRESS_PREDICTOR, variants=("base", "random", "wcd"), episodes=100, seed=1
        ),
    ),
    "protocol-workspace": Experiment(
        "the main contrasts on mt10-workspace's calibrated protocol: Base, Random-N and WCD, "
        "N = 8, 143 episodes per task (docs/results/protocol.md)",
        _PROTOCOL_WORKSPACE,
    ),
    "protocol-workspace-ablation": Experiment(
        "the module ablation, motion, Oracle-N and Progress-Oracle-N on mt10-workspace's "
        "protocol, 72 episodes per task (docs/results/protocol.md)",
        dataclasses.replace(
            _PROTOCOL_WORKSPACE,
            variants=(*_ABLATION, "motion", "oracle"),
            episodes=72,
        ),
    ),
    "protocol-workspace-scaling": Experiment(
        "N-scaling on mt10-workspace's protocol (the paper's Figure 6): Random-N, WCD and "
        "Progress-Oracle-N at N = 2, 4 and 16, 43 episodes per task (docs/results/protocol.md)",
        dataclasses.replace(
            _PROTOCOL_WORKSPACE,
            variants=("base", "random", "wcd", "oracle-progress"),
            n=(2, 4, 16),
            episodes=43,
        ),
    ),
    "selection-workspace": Experiment(
        "the rules chosen on mt10-workspace's per-step tune testbed, against Base and Random-N on "
        "its protocol, fresh seeds (sweep seed 1): action-magnitude (reward-free) and the "
        "verifier (trained on rewards), 100 episodes per task (docs/results/selection.md)",
        dataclasses.replace(
            _PROTOCOL_WORKSPACE,
            variants=("base", "random", "magnitude", "verifier"),
            episodes=100,
            seed=1,
            planner=PlannerConfig(verifier=WORKSPACE_VERIFIER),
        ),
    ),
    "standard-v2": Experiment(
        "the paper's no-harm claims on the standard scenes: Base, Random-N and WCD, MT10 Easy and "
        "Hard, N = 8, 50 episodes per task (docs/results/protocol.md)",
        _STANDARD_V2,
    ),
    "standard-workspace": Experiment(
        "the paper's no-harm claims on the standard scenes on mt10-workspace: Base, Random-N and "
        "WCD, MT10 Easy and Hard, N = 8, 50 episodes per task (docs/results/protocol.md)",
        dataclasses.replace(_STANDARD_V2, checkpoint=WORKSPACE),
    ),
    "reward-free": Experiment(
        "the reward-free selectors with the default sweep's settings and the shipped head "
        "(evaluation.md)",
        _sweep(
            variants=("base", "random", "demo-progress", "wcd-progress", "coherence"),
            planner=PlannerConfig(progress_head=REFERENCE_HEAD),
        ),
    ),
}
"""Every named sweep, by name."""


def experiment_lines() -> list[str]:
    """One line per named sweep: its name and description (``wcd eval --list_configs``)."""
    width = max(map(len, EXPERIMENTS))
    return [f"{name:<{width}}  {e.description}" for name, e in EXPERIMENTS.items()]
