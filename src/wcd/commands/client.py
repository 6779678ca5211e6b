"""``wcd client``: run Meta-World episodes through a WCD policy server.

    wcd serve &                                   # in another shell
    wcd client --task drawer-close --seeds 0,1,2 --scene hard

The environment renders the camera and image size the server announces for its backbone. Each
episode executes the server's chunks, sends the key frames back after every chunk (the
feedback WCD audits and learns from) and prints success, steps, the chosen candidates and the
round-trip latency.
"""

from __future__ import annotations

import argparse
import os
import statistics
from dataclasses import dataclass
from typing import Any, Literal

from wcd.base.rendering import rendering_options
from wcd.cli import UserError, episode_seeds, parsed_config, step_budget
from wcd.config import add_config_args


@dataclass(frozen=True)
class ClientArgs:
    """Options of ``wcd client``."""

    host: str = "127.0.0.1"
    """The server's host."""
    port: int = 8000
    """The server's port."""
    api_key: str | None = None
    """API key; None: $WCD_API_KEY if set."""
    task: str = "drawer-close"
    """The Meta-World task."""
    scene: Literal["easy", "hard"] = "easy"
    """The scene: easy or hard."""
    seeds: tuple[int, ...] = (0,)
    """Episode seeds, one episode each."""
    max_steps: int | None = None
    """Environment step budget of an episode; None: the environment's."""
    timeout: float = 30.0
    """Seconds to wait for the server."""
    dialect: Literal["wcd", "lingbot"] = "wcd"
    """Our messages, or LingBot-VA's (as its RoboTwin client sends them)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd client``."""
    add_config_args(parser, ClientArgs)


def env_options(metadata: dict[str, Any], image_key: str = "image") -> dict[str, Any]:
    """The `wcd.envs.EnvConfig` fields that render what the server's backbone was trained on:
    the camera it announces, its rendering settings (`wcd.base.rendering`) and the size of its
    image (none where it announces any size). Raises ValueError for a damaged rendering record."""
    options: dict[str, Any] = {}
    if isinstance(metadata.get("camera"), str):
        options["camera"] = metadata["camera"]
    rendering = metadata.get("rendering") or {}
    if not isinstance(rendering, dict):
        raise ValueError(f"the server's rendering settings are no map: {rendering!r}")
    options.update(rendering_options(rendering))
    shape = metadata.get("observation", {}).get(image_key, {}).get("shape")
    if isinstance(shape, list) and len(shape) == 3 and all(int(d) > 0 for d in shape[:2]):
        options["height"], options["width"] = int(shape[0]), int(shape[1])
    return options


def run(args: argparse.Namespace) -> int:
    from wcd_client import PolicyClient, ServerError, run_remote_episode

    opts = parsed_config(ClientArgs, args)
    seeds = episode_seeds(opts.seeds)
    budget = step_budget(opts.max_steps)
    from wcd.envs import MetaWorldEnv, UnknownTaskError, canonical_task

    try:
        canonical_task(opts.task)  # a wrong name fails before connecting
    except UnknownTaskError as exc:
        raise UserError(str(exc)) from None
    key = opts.api_key or os.environ.get("WCD_API_KEY")
    try:
        client = PolicyClient(opts.host, opts.port, api_key=key, connect_timeout=opts.timeout)
    except OSError as exc:
        raise UserError(f"cannot reach ws://{opts.host}:{opts.port}: {exc}") from None
    except Exception as exc:  # e.g. HTTP 401 on a wrong key
        raise UserError(f"the server refused the connection: {exc}") from None
    meta = client.metadata
    try:
        env = MetaWorldEnv(opts.task, **env_options(meta), **budget)
    except ValueError as exc:
        client.close()
        raise UserError(f"cannot render what the server announces: {exc}") from None
    print(f"server: {meta.get('backbone')}, N = {meta.get('n_candidates')}, {meta.get('selector')}")
    wins = 0
    with client:
        for seed in seeds:
            try:
                ep = run_remote_episode(
                    client, env, seed, opts.scene, dialect=opts.dialect, max_steps=opts.max_steps
                )
            except ServerError as exc:
                raise UserError(f"the server refused a request: {exc}") from None
            wins += ep.success
            rt = statistics.median(ep.round_trip_ms) if ep.round_trip_ms else float("nan")
            print(
                f"  {opts.task} {opts.scene} seed {seed}: {'success' if ep.success else 'failure'} "
                f"in {ep.steps} steps, chosen {ep.chosen[:12]}{' ...' if len(ep.chosen) > 12 else ''}, "
                f"median round trip {rt:.1f} ms",
                flush=True,
            )
    print(f"success {wins}/{len(seeds)}")
    env.close()
    return 0
