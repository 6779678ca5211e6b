"""Benchmarks run by `wcd bench NAME`: each prints ratios measured within one run.

A benchmark module exposes ``add_arguments(parser)`` and ``run(args) -> int``.
"""

BENCHMARKS: dict[str, tuple[str, str]] = {
    "surprisal": (
        "wcd.bench.surprisal",
        "surprisal accuracy, probe variance and fused-vs-replay cost",
    ),
}
