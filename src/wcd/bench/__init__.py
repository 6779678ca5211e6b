"""Benchmarks run by `wcd bench NAME`: each prints ratios measured within one run.

A benchmark module exposes ``add_arguments(parser)`` and ``run(args) -> int``. `wcd bench
latency` has two parts, `latency` (TinyWAM) and `lingbot_latency` (LingBot-VA), over the cycle
of `cycle`; `wcd.commands.bench` runs the second after the first.
"""

BENCHMARKS: dict[str, tuple[str, str]] = {
    "latency": (
        "wcd.bench.latency",
        "the decision cycle of every configuration, its parts, and the cost over N",
    ),
    "surprisal": (
        "wcd.bench.surprisal",
        "surprisal accuracy, probe variance and fused-vs-replay cost",
    ),
}
