"""``wcd client``: run Meta-World episodes through a WCD policy server.

    wcd serve &                                   # in another shell
    wcd client --task drawer-close --seeds 0,1,2 --scene hard

Each episode executes the server's chunks, sends the key frames back after every chunk (the
feedback WCD audits and learns from) and prints success, steps, the chosen candidates and the
round-trip latency.
"""

from __future__ import annotations

import argparse
import os
import statistics

from wcd.cli import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd client``."""
    parser.add_argument("--host", default="127.0.0.1", help="[default: %(default)s]")
    parser.add_argument("--port", type=int, default=8000, help="[default: %(default)s]")
    parser.add_argument("--api-key", default=None, help="API key [default: $WCD_API_KEY if set]")
    parser.add_argument("--task", default="drawer-close", help="[default: %(default)s]")
    parser.add_argument("--scene", default="easy", choices=("easy", "hard"))
    parser.add_argument("--seeds", default="0", help="episode seeds [default: %(default)s]")
    parser.add_argument(
        "--max-steps", type=int, default=None, help="environment step budget [default: the env's]"
    )
    parser.add_argument(
        "--timeout", type=float, default=30.0, help="seconds to wait for the server [default: 30]"
    )
    parser.add_argument(
        "--dialect",
        choices=("wcd", "lingbot"),
        default="wcd",
        help="our messages, or LingBot-VA's (as its RoboTwin client sends them) [default: wcd]",
    )


def run(args: argparse.Namespace) -> int:
    from wcd.serve.client import PolicyClient, ServerError
    from wcd.serve.runtime import run_remote_episode

    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--seeds takes comma-separated integers, got {args.seeds!r}") from None
    from wcd.envs import MetaWorldEnv, UnknownTaskError

    try:
        env = MetaWorldEnv(args.task)
    except (UnknownTaskError, ValueError) as exc:
        raise UserError(str(exc)) from None
    key = args.api_key or os.environ.get("WCD_API_KEY")
    try:
        client = PolicyClient(args.host, args.port, api_key=key, connect_timeout=args.timeout)
    except OSError as exc:
        raise UserError(f"cannot reach ws://{args.host}:{args.port}: {exc}") from None
    except Exception as exc:  # e.g. HTTP 401 on a wrong key
        raise UserError(f"the server refused the connection: {exc}") from None
    meta = client.metadata
    print(f"server: {meta.get('backbone')}, N = {meta.get('n_candidates')}, {meta.get('selector')}")
    wins = 0
    with client:
        for seed in seeds:
            try:
                ep = run_remote_episode(
                    client, env, seed, args.scene, dialect=args.dialect, max_steps=args.max_steps
                )
            except ServerError as exc:
                raise UserError(f"the server refused a request: {exc}") from None
            wins += ep.success
            rt = statistics.median(ep.round_trip_ms) if ep.round_trip_ms else float("nan")
            print(
                f"  {args.task} {args.scene} seed {seed}: {'success' if ep.success else 'failure'} "
                f"in {ep.steps} steps, chosen {ep.chosen[:12]}{' ...' if len(ep.chosen) > 12 else ''}, "
                f"median round trip {rt:.1f} ms",
                flush=True,
            )
    print(f"success {wins}/{len(seeds)}")
    env.close()
    return 0
