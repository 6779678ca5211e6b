"""``wcd serve``: WCD planners behind a websocket policy server (openpi format, LingBot-VA messages).

    wcd serve                                          # the built-in WAM on 127.0.0.1:8000
    wcd serve --server.port 9000 --server.state_dir runs/state --planner.n_candidates 8
    WCD_API_KEY=... wcd serve --server.host 0.0.0.0    # exposed: require a key
    wcd serve --server.host 0.0.0.0 --server.api_key_file /etc/wcd/api-key
    WCD_LINGBOT_SRC=~/lingbot-va wcd serve --backbone lingbot --lingbot_checkpoint ckpt/ \\
        --lingbot.guidance_scale 5

Every connection gets its own planner session; what the predictor learns about a task is shared
by all sessions of that task and saved to ``--server.state_dir`` after every feedback.
SIGTERM and SIGINT stop the server gracefully: it stops listening, lets the requests under way
finish, saves every task's state and exits with status 0. A second signal stops it at once,
without that save. See docs/serving.md for the messages.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from wcd.cli import UserError, parsed_config
from wcd.config import add_config_args, config_from_args
from wcd.planner import PlannerConfig
from wcd.serve.server import ServerConfig
from wcd.wam.lingbot import LingBotConfig

if TYPE_CHECKING:
    from wcd.serve.server import PolicyServer

API_KEY_ENV = "WCD_API_KEY"
"""Environment variable read for the API key when no ``--server.api_key(_file)`` is given."""
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
"""Signals that stop the server gracefully (systemd and container runtimes send SIGTERM)."""


@dataclass(frozen=True)
class ServeArgs:
    """Options of ``wcd serve``."""

    backbone: Literal["tiny", "lingbot"] = "tiny"
    """The built-in WAM or LingBot-VA (needs $WCD_LINGBOT_SRC)."""
    checkpoint: str | None = None
    """A TinyWAM folder, or a shipped checkpoint's name
    (`wcd.wam.tiny.checkpoint.REFERENCES`: mt10-workspace, mt10, mt50); None: the reference,
    mt10-workspace."""
    lingbot_checkpoint: str | None = None
    """A LingBot-VA checkpoint folder (--backbone lingbot)."""
    device: str = "cuda"
    """Device of the LingBot-VA model."""
    threads: int | None = None
    """Torch threads; None: torch's choice."""
    server: ServerConfig = field(default_factory=ServerConfig)
    """The server: address, API key, sessions, saved state."""
    planner: PlannerConfig = field(
        default_factory=lambda: PlannerConfig(predictor_update="deferred")
    )
    """The planner every session runs. Its predictor update is deferred by default: a robot
    waits on every decision, and a deferred update trains while the chunk executes."""
    lingbot: LingBotConfig = field(default_factory=LingBotConfig)
    """LingBot-VA's sampling (--backbone lingbot)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd serve``."""
    add_config_args(parser, ServeArgs)


def load_backbone(opts: ServeArgs) -> object:
    """The backbone named on the command line."""
    if opts.backbone == "tiny":
        from wcd.wam.tiny import load_model

        try:
            return load_model(opts.checkpoint)
        except FileNotFoundError as exc:
            raise UserError(str(exc)) from None
    from wcd.wam.lingbot import lingbot_source, load_lingbot

    if lingbot_source() is None:
        raise UserError("set WCD_LINGBOT_SRC to a checkout of github.com/Robbyant/lingbot-va")
    if not opts.lingbot_checkpoint:
        raise UserError("--backbone lingbot needs --lingbot_checkpoint")
    return load_lingbot(opts.lingbot_checkpoint, opts.lingbot, device=opts.device)


def server_config(args: argparse.Namespace, environ: Mapping[str, str]) -> ServerConfig:
    """The ``--server.*`` options, with the API key from `environ` when no option names one."""
    from dataclasses import replace

    try:
        cfg = config_from_args(ServerConfig, args, "server")
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if cfg.api_key is not None:
        logging.warning(
            "wcd serve: --server.api_key is visible to every user of this machine in the process "
            "list; prefer $%s or --server.api_key_file",
            API_KEY_ENV,
        )
    elif cfg.api_key_file is None and environ.get(API_KEY_ENV):
        cfg = replace(cfg, api_key=environ[API_KEY_ENV])
    return cfg


async def serve_until_signalled(server: PolicyServer) -> None:
    """Serve until SIGTERM or SIGINT, then stop gracefully (`PolicyServer.stop`)."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()

    def on_signal(sig: signal.Signals) -> None:
        logging.info("wcd serve: %s: stopping (send it again to stop at once)", sig.name)
        # the default actions come back, so that a second signal does not wait for the save
        for s in STOP_SIGNALS:
            loop.remove_signal_handler(s)
        stop.set()

    for sig in STOP_SIGNALS:
        loop.add_signal_handler(sig, on_signal, sig)
    try:
        await server.serve_forever(until=stop)
    finally:
        for sig in STOP_SIGNALS:
            loop.remove_signal_handler(sig)


def run(args: argparse.Namespace) -> int:
    import torch

    from wcd.serve.server import PolicyServer

    opts = parsed_config(ServeArgs, args)
    if opts.threads is not None:
        torch.set_num_threads(max(1, opts.threads))
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    server_cfg = server_config(args, os.environ)
    planner_cfg = opts.planner
    model = load_backbone(opts)
    try:
        server = PolicyServer(model, server_cfg, planner_cfg)  # type: ignore[arg-type]
    except (ValueError, FileNotFoundError) as exc:  # e.g. an unreadable API key file, no head
        raise UserError(str(exc)) from None
    exposed = server_cfg.host not in ("127.0.0.1", "localhost", "::1")
    if exposed and server_cfg.api_key is None and server_cfg.api_key_file is None:
        logging.warning("wcd serve: listening on %s without an API key", server_cfg.host)
    spec = server.model.spec
    print(
        f"wcd serve: {spec.name}, N = {planner_cfg.n_candidates}, selector {planner_cfg.selector}, "
        f"ws://{server_cfg.host}:{server_cfg.port}"
        + (f", state in {server_cfg.state_dir}" if server_cfg.state_dir else ""),
        flush=True,
    )
    from wcd.online.persist import StateSaveError

    try:
        asyncio.run(serve_until_signalled(server))
    except KeyboardInterrupt:  # a second SIGINT during the graceful stop
        return 130
    except StateSaveError as exc:  # the final save: a nonzero status tells the service manager
        raise UserError(str(exc)) from None
    except OSError as exc:  # e.g. the port is taken
        raise UserError(f"cannot listen on {server_cfg.host}:{server_cfg.port}: {exc}") from None
    finally:
        server.close()
    return 0
