"""A policy server on its own event loop in a daemon thread (tests, notebooks, benchmarks)."""

from __future__ import annotations

import asyncio
import threading

from wcd.planner import PlannerConfig
from wcd.serve.server import PolicyServer
from wcd.serve.server_config import ServerConfig
from wcd.wam.protocol import WorldActionModel


class BackgroundServer:
    """A `PolicyServer` on its own event loop in a daemon thread (tests, notebooks, benchmarks).

    with BackgroundServer(model, ServerConfig(port=0)) as srv:
        client = PolicyClient(port=srv.port)
    """

    def __init__(
        self,
        model: WorldActionModel,
        config: ServerConfig | None = None,
        planner: PlannerConfig | None = None,
    ) -> None:
        self.server = PolicyServer(model, config, planner)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)

    @property
    def port(self) -> int:
        return self.server.port

    def start(self) -> BackgroundServer:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self.server.start(), self._loop).result(timeout=30)
        return self

    def stop(self) -> None:
        timeout = self.server.config.shutdown_timeout + 60
        asyncio.run_coroutine_threadsafe(self.server.stop(), self._loop).result(timeout=timeout)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=30)
        self.server.close()
        self._loop.close()

    def __enter__(self) -> BackgroundServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
