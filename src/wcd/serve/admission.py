"""Who may open a connection, and how refusals are logged: budgets a hostile peer cannot exhaust.

Two budgets sit beside the connection cap (`ServerConfig.max_connections`):

- **Per-peer slots** (`PeerSlots`): one peer address holds at most
  `ServerConfig.max_connections_per_peer` connections at once. Without it, 32 idle clients of
  one host that answer their pings hold every slot until the idle timeout, and reconnect then.
- **A rate-limited refusal log** (`RefusalLog`): a flood of refused handshakes would otherwise
  write a log line per connection, and websockets' own logger three. At most
  `ServerConfig.refusal_log_burst` refusals are logged per `ServerConfig.refusal_log_interval`;
  the others are counted, and one summary line per interval says how many were not logged, and
  why they were refused.

websockets' own per-connection lines ("connection open", "connection rejected", "connection
closed") are dropped by `quiet_websockets_logger`: the server logs its refusals itself, and a
line per connection is what a flood turns into a disk-filler.
"""

from __future__ import annotations

import functools
import hmac
import http
import logging
import time
from collections import Counter
from collections.abc import Callable

from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

from wcd.serve.connection import TimedConnection, peer, peer_host
from wcd.serve.server_config import ServerConfig

log = logging.getLogger("wcd.serve")

WEBSOCKETS_CONNECTION_LINES = ("connection open", "connection rejected", "connection closed")
"""The INFO lines websockets writes for every connection (dropped, see the module's text)."""


class PeerSlots:
    """Connections open per peer address, bounded by `limit` each (0: no bound).

    Peers are told apart by their IP address alone: the ports of one host's connections differ.
    """

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._open: Counter[str] = Counter()

    def admit(self, host: str) -> bool:
        """Take a slot for `host`; False when it already holds `limit`."""
        if self.limit and self._open[host] >= self.limit:
            return False
        self._open[host] += 1
        return True

    def release(self, host: str) -> None:
        """Give back a slot that `admit` took."""
        self._open[host] -= 1
        if self._open[host] <= 0:
            del self._open[host]

    def held(self, host: str) -> int:
        """The slots `host` holds now."""
        return self._open[host]


class RefusalLog:
    """Logs refusals of connections, at most `burst` lines per `interval` seconds.

    Refusals beyond the burst are counted by reason; `flush` (called at the end of each interval
    by the server, and at its stop) writes one summary line of what was counted and not logged.
    `burst` 0 logs no single refusal, only the summaries.

    Args:
        logger: where the lines go.
        burst: refusals logged one by one per interval.
        interval: seconds of one window (and between summaries).
        clock: seconds, monotonic (a test's own clock).
    """

    def __init__(
        self,
        logger: logging.Logger,
        burst: int,
        interval: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger = logger
        self.burst = burst
        self.interval = interval
        self.clock = clock
        self.total: Counter[str] = Counter()
        """Every refusal so far, by reason (logged or not)."""
        self._window_start = clock()
        self._logged = 0
        self._suppressed: Counter[str] = Counter()

    def refused(self, reason: str, message: str, *args: object) -> None:
        """Count a refusal for `reason`, and log `message % args` if the burst allows it."""
        now = self.clock()
        if now - self._window_start >= self.interval:
            self.flush(now)
        self.total[reason] += 1
        if self._logged < self.burst:
            self._logged += 1
            self.logger.info(message, *args)
        else:
            self._suppressed[reason] += 1

    def flush(self, now: float | None = None) -> None:
        """End the window: one summary line of the refusals not logged in it, if any."""
        now = self.clock() if now is None else now
        if self._suppressed:
            reasons = ", ".join(f"{n} {r}" for r, n in self._suppressed.most_common())
            self.logger.warning(
                "wcd serve: %d more refused connection(s) not logged in the last %.0f s (%s); "
                "at most %d logged per %g s (--server.refusal_log_burst, "
                "--server.refusal_log_interval)",
                sum(self._suppressed.values()),
                now - self._window_start,
                reasons,
                self.burst,
                self.interval,
            )
        self._window_start = now
        self._logged = 0
        self._suppressed.clear()


class _DropConnectionLines(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno > logging.INFO:
            return True
        return not str(record.msg).startswith(WEBSOCKETS_CONNECTION_LINES)


def quiet_websockets_logger(name: str = "wcd.serve.websockets") -> logging.Logger:
    """The logger to hand to websockets' server: its warnings and errors pass, its lines per
    connection do not."""
    logger = logging.getLogger(name)
    if not any(isinstance(f, _DropConnectionLines) for f in logger.filters):
        logger.addFilter(_DropConnectionLines())
    return logger


class Admission:
    """The HTTP side of every handshake: health checks, the API key and the connection caps.

    A connection is counted against `ServerConfig.max_connections` and its peer's
    `max_connections_per_peer` from the moment its handshake is accepted, not from its
    handler's start, so that handshakes racing each other cannot overshoot the caps; its slots
    are freed when its TCP connection is gone.

    Args:
        config: the caps, timeouts and the refusal log's rate.
        api_key: the key every handshake must carry (None: no key).
    """

    def __init__(self, config: ServerConfig, api_key: str | None) -> None:
        self.config = config
        self.api_key = api_key
        self.admitted: set[TimedConnection] = set()
        """The websocket connections open now."""
        self.peers = PeerSlots(config.max_connections_per_peer)
        self.refusals = RefusalLog(log, config.refusal_log_burst, config.refusal_log_interval)
        self.refused = 0
        """Handshakes refused by either connection cap."""

    def process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        """websockets' ``process_request``: ``/healthz`` and the API key."""
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        key = self.api_key
        if key is None:
            return None
        authorization = request.headers.get_all("Authorization")
        api_key = request.headers.get_all("Api-Key")
        if len(authorization) > 1 or len(api_key) > 1:
            self.refusals.refused(
                "repeated_key_headers",
                "wcd serve: %s: refused a handshake with repeated key headers",
                peer(connection),
            )
            return connection.respond(
                http.HTTPStatus.BAD_REQUEST, "send the Authorization or Api-Key header once\n"
            )
        given = None
        if authorization and authorization[0].startswith("Api-Key "):
            given = authorization[0][len("Api-Key ") :]
        elif api_key:
            given = api_key[0]
        if given is None or not hmac.compare_digest(
            given.encode("utf-8", "surrogateescape"), key.encode()
        ):
            self.refusals.refused(
                "api_key", "wcd serve: %s: refused, missing or wrong API key", peer(connection)
            )
            return connection.respond(http.HTTPStatus.UNAUTHORIZED, "missing or wrong API key\n")
        return None

    def process_response(
        self, connection: ServerConnection, request: Request, response: Response
    ) -> Response | None:
        """websockets' ``process_response``: the connection caps, once the handshake is
        otherwise accepted."""
        if response.status_code != http.HTTPStatus.SWITCHING_PROTOCOLS:
            return None  # /healthz, a refused key, a request that is no websocket handshake
        assert isinstance(connection, TimedConnection)
        cap, host = self.config.max_connections, peer_host(connection)
        full = len(self.admitted) >= cap
        # counted from here, not from the handler's start, so that handshakes racing each other
        # cannot overshoot the caps; the slots are freed when the TCP connection is gone
        if full or not self.peers.admit(host):
            self.refused += 1
            reason = "max_connections" if full else "max_connections_per_peer"
            limit = cap if full else self.config.max_connections_per_peer
            what = "open" if full else f"open from {host}"
            self.refusals.refused(
                reason,
                "wcd serve: %s: refused, %d connections %s (%s)",
                peer(connection),
                limit,
                what,
                reason,
            )
            refusal = connection.respond(
                http.HTTPStatus.SERVICE_UNAVAILABLE,
                f"too many connections: {limit} are {what} ({reason}), retry later\n",
            )
            refusal.headers["Retry-After"] = "5"
            return refusal
        self.admitted.add(connection)
        connection.on_lost = functools.partial(self._lost, host)
        connection.idle_timeout = self.config.idle_timeout or None
        connection.read_timeout = self.config.read_timeout or None
        return None

    def _lost(self, host: str, connection: TimedConnection) -> None:
        self.admitted.discard(connection)
        self.peers.release(host)
