"""``wcd serve``: WCD planners behind a websocket policy server (openpi format, LingBot-VA messages).

    wcd serve                                          # the built-in WAM on 127.0.0.1:8000
    wcd serve --server.port 9000 --server.state_dir runs/state --planner.n_candidates 8
    WCD_API_KEY=... wcd serve --server.host 0.0.0.0    # exposed: require a key
    wcd serve --server.host 0.0.0.0 --server.api_key_file /etc/wcd/api-key
    WCD_LINGBOT_SRC=~/lingbot-va wcd serve --backbone lingbot --lingbot-checkpoint ckpt/ \\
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
from typing import TYPE_CHECKING

from wcd.cli import UserError
from wcd.config import add_config_args, config_from_args

if TYPE_CHECKING:
    from wcd.serve.server import PolicyServer, ServerConfig

API_KEY_ENV = "WCD_API_KEY"
"""Environment variable read for the API key when no ``--server.api_key(_file)`` is given."""
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
"""Signals that stop the server gracefully (systemd and container runtimes send SIGTERM)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd serve``."""
    from wcd.planner import PlannerConfig
    from wcd.serve.server import ServerConfig
    from wcd.wam.lingbot import LingBotConfig

    parser.add_argument(
        "--backbone",
        choices=("tiny", "lingbot"),
        default="tiny",
        help="the built-in WAM or LingBot-VA (needs $WCD_LINGBOT_SRC) [default: %(default)s]",
    )
    parser.add_argument(
        "--checkpoint", default=None, help="a TinyWAM folder [default: the reference checkpoint]"
    )
    parser.add_argument(
        "--lingbot-checkpoint",
        default=None,
        help="a LingBot-VA checkpoint folder (--backbone lingbot)",
    )
    parser.add_argument(
        "--device", default="cuda", help="device of the LingBot-VA model [default: %(default)s]"
    )
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads [default: torch's choice]"
    )
    add_config_args(parser, ServerConfig, "server")
    add_config_args(parser, PlannerConfig, "planner")
    add_config_args(parser, LingBotConfig, "lingbot")


def load_backbone(args: argparse.Namespace) -> object:
    """The backbone named on the command line."""
    if args.backbone == "tiny":
        from wcd.wam.tiny import load_model

        try:
            return load_model(args.checkpoint)
        except FileNotFoundError as exc:
            raise UserError(str(exc)) from None
    from wcd.wam.lingbot import LingBotConfig, lingbot_source, load_lingbot

    if lingbot_source() is None:
        raise UserError("set WCD_LINGBOT_SRC to a checkout of github.com/Robbyant/lingbot-va")
    if not args.lingbot_checkpoint:
        raise UserError("--backbone lingbot needs --lingbot-checkpoint")
    try:
        cfg = config_from_args(LingBotConfig, args, "lingbot")
    except ValueError as exc:
        raise UserError(str(exc)) from None
    return load_lingbot(args.lingbot_checkpoint, cfg, device=args.device)


def server_config(args: argparse.Namespace, environ: Mapping[str, str]) -> ServerConfig:
    """The ``--server.*`` options, with the API key from `environ` when no option names one."""
    from dataclasses import replace

    from wcd.serve.server import ServerConfig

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

    from wcd.planner import PlannerConfig
    from wcd.serve.server import PolicyServer

    if args.threads is not None:
        torch.set_num_threads(max(1, args.threads))
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    server_cfg = server_config(args, os.environ)
    try:
        planner_cfg = config_from_args(PlannerConfig, args, "planner")
    except ValueError as exc:
        raise UserError(str(exc)) from None
    model = load_backbone(args)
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
    from wcd.online.state import StateSaveError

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
