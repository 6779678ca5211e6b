"""The `wcd` command: one entry point with verbs.

Each verb lives in its own module under `wcd.commands` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``, and its options are the fields of one frozen
dataclass (`wcd.config`): ``--field`` for its own, ``--prefix.field`` for those of its nested
configs. Modules are imported only when their verb runs, so ``wcd --help`` stays fast and a
verb's optional dependencies (MuJoCo, websockets) are needed only by that verb.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Any, TypeVar

from wcd import __version__

T = TypeVar("T", bound=Any)

# verb -> (module, one-line help)
VERBS: dict[str, tuple[str, str]] = {
    "demo": ("wcd.commands.demo", "run WCD against the base policy and print a small table"),
    "bench": ("wcd.commands.bench", "benchmarks that print ratios measured in one run"),
    "collect": ("wcd.commands.collect", "record scripted-expert demonstrations (Meta-World)"),
    "train": ("wcd.commands.train", "train the built-in World Action Model from demonstrations"),
    "progress-head": (
        "wcd.commands.progress_head",
        "train a demonstration-progress head on a backbone's latents (reward-free selectors)",
    ),
    "serve": ("wcd.commands.serve", "serve WCD planners over a websocket (openpi / LingBot-VA)"),
    "client": ("wcd.commands.client", "run Meta-World episodes through a WCD policy server"),
    "eval": ("wcd.commands.eval", "evaluation sweeps: tasks x scenes x variants x N x seeds"),
    "calibrate": (
        "wcd.commands.calibrate",
        "a selection-sensitive protocol: each task's scene strength where Base is middling",
    ),
    "report": ("wcd.commands.report", "a Markdown report with figures from a results folder"),
    "testbed": ("wcd.commands.testbed", "branch-outcome testbed: build once, score rules offline"),
}


class UserError(Exception):
    """An error caused by the user's input; printed as one line, without a traceback."""


def parsed_config(
    cls: type[T], args: argparse.Namespace, prefix: str = "", base: T | None = None
) -> T:
    """The config `cls` from its ``--prefix.*`` options (a verb's own with the empty prefix),
    starting from `base` where given; a field the config refuses is a `UserError` (one line
    naming it)."""
    from wcd.config import config_from_args

    try:
        return config_from_args(cls, args, prefix, base)
    except (TypeError, ValueError) as exc:
        raise UserError(str(exc)) from None


def episode_seeds(seeds: tuple[int, ...]) -> tuple[int, ...]:
    """`seeds` (``--seeds``), or a `UserError` for none or a negative one (the simulator takes
    seeds >= 0)."""
    if not seeds or any(s < 0 for s in seeds):
        raise UserError(f"--seeds takes one or more seeds >= 0, got {','.join(map(str, seeds))!r}")
    return seeds


def step_budget(max_steps: int | None) -> dict[str, Any]:
    """The environment option of ``--max_steps`` (none where it is None: the environment's
    own budget), or a `UserError` for a budget under 1."""
    if max_steps is None:
        return {}
    return {"max_steps": at_least(max_steps, 1, "--max_steps")}


def at_least(value: int, minimum: int, option: str) -> int:
    """`value`, or a `UserError` saying that `option` must be >= `minimum`."""
    if value < minimum:
        raise UserError(f"{option} must be >= {minimum}, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wcd",
        description="World-Coherent Decoding: self-verifying test-time planning for WAMs.",
    )
    parser.add_argument("--version", action="version", version=f"wcd {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True
    for verb, (_, help_text) in VERBS.items():
        sub.add_parser(verb, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] not in VERBS:  # help, --version, or an unknown verb
        parser.parse_args(argv)  # prints help or the unknown-verb error, then exits
        return 2
    from wcd.config import normalize_options

    verb, rest = argv[0], normalize_options(argv[1:])
    module = importlib.import_module(VERBS[verb][0])
    verb_parser = argparse.ArgumentParser(prog=f"wcd {verb}", description=VERBS[verb][1])
    module.add_arguments(verb_parser)
    args = verb_parser.parse_args(rest)
    try:
        return int(module.run(args) or 0)
    except UserError as exc:
        print(f"wcd {verb}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
