"""The policy server's settings, and reading its API key from a file."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

from wcd.serve.config import SessionConfig

log = logging.getLogger("wcd.serve")


@dataclass(frozen=True)
class ServerConfig:
    """Where the server listens, what it accepts and how long it waits."""

    host: str = "127.0.0.1"
    """Interface to bind; 127.0.0.1 keeps the server local (use 0.0.0.0 only behind a firewall)."""
    port: int = 8000
    """TCP port (0: any free port, see `PolicyServer.port`)."""
    api_key: str | None = None
    """Required in every handshake as `Authorization: Api-Key <key>` when set. On the command line
    it is visible to every user of the machine (ps); prefer $WCD_API_KEY or api_key_file there."""
    api_key_file: str | None = None
    """A file holding the API key (surrounding whitespace is stripped); instead of api_key."""
    max_message_bytes: int = 64 * 2**20
    """Largest request accepted; websockets closes a connection that sends a larger one with
    code 1009 before buffering more than this."""
    max_connections: int = 32
    """Most websocket connections open at once; a handshake beyond them gets HTTP 503."""
    max_connections_per_peer: int = 8
    """Most connections open at once from one IP address (0: no per-peer bound); a handshake
    beyond them gets HTTP 503, so that one host cannot hold every slot of `max_connections`."""
    refusal_log_burst: int = 10
    """Refused handshakes (connection cap, per-peer cap, API key) and connections closed before
    the metadata logged one by one per `refusal_log_interval`; the rest are counted and
    summed up in one line per interval, so that a flood of connections cannot flood the log."""
    refusal_log_interval: float = 60.0
    """Seconds of one window of `refusal_log_burst`, and between the summary lines."""
    max_task_files: int = 1024
    """Most task-state files in `state_dir` (task names are free text, so any new prompt is a
    new file): a reset to a new task beyond it is refused with ``bad_request`` naming this
    option; the tasks already there keep working (0: no bound)."""
    max_task_bytes: int = 2**30
    """Most bytes of task-state files in `state_dir` (1 GiB): a reset to a new task is refused
    once the files hold this much; the tasks already there keep working, and their files can
    still grow by their buffers' rows (0: no bound)."""
    ping_interval: float = 20.0
    """Seconds between keepalive pings (0: no pings). Clients' websocket libraries answer pings
    on their own, also while the robot executes a chunk."""
    ping_timeout: float = 20.0
    """Seconds to wait for a ping's pong before closing the connection with code 1011 (0: wait
    forever)."""
    handshake_timeout: float = 10.0
    """Seconds a client has to complete the opening handshake (0: no limit)."""
    idle_timeout: float = 600.0
    """Seconds a connection may wait between a reply and the first byte of its next request
    before it is closed with code 1000 (0: no limit)."""
    read_timeout: float = 60.0
    """Seconds a request may take to arrive once its first byte has (0: no limit); a slower one
    closes the connection with code 1008."""
    shutdown_timeout: float = 30.0
    """Seconds a graceful stop waits for requests under way before dropping their connections
    (their task states are still saved)."""
    state_dir: str | None = None
    """Folder of the per-task online state (saved after every feedback, restored on restart)."""
    save_every: int = 1
    """Save a task's state every this many feedbacks (0: only when a session ends or the server
    stops)."""
    session: SessionConfig = field(default_factory=SessionConfig)
    """Observation keys and reply options of every session."""

    def __post_init__(self) -> None:
        if not 0 <= self.port < 65536:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")
        if self.max_message_bytes < 1024:
            raise ValueError("max_message_bytes must be at least 1024")
        if self.max_connections < 1:
            raise ValueError(f"max_connections must be >= 1, got {self.max_connections}")
        if self.save_every < 0:
            raise ValueError("save_every must be >= 0")
        for name in ("max_connections_per_peer", "refusal_log_burst", "max_task_files"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.max_task_bytes < 0:
            raise ValueError(f"max_task_bytes must be >= 0, got {self.max_task_bytes}")
        if not self.refusal_log_interval > 0:
            raise ValueError(f"refusal_log_interval must be > 0, got {self.refusal_log_interval}")
        if self.api_key is not None and not self.api_key:
            raise ValueError("api_key must be non-empty when set")
        if self.api_key is not None and self.api_key_file is not None:
            raise ValueError("set api_key or api_key_file, not both")
        for name in (
            "ping_interval",
            "ping_timeout",
            "handshake_timeout",
            "idle_timeout",
            "read_timeout",
            "shutdown_timeout",
        ):
            value = getattr(self, name)
            if not value >= 0:  # NaN too
                raise ValueError(f"{name} must be >= 0 seconds (0: no limit), got {value}")


def read_api_key_file(path: str | os.PathLike[str]) -> str:
    """The API key stored in `path`; a ValueError when it cannot be read or is empty.

    A file that other users can read is accepted with a warning: it is the operator's choice,
    but it defeats the point of keeping the key off the command line.
    """
    try:
        key = Path(path).read_text(encoding="utf-8").strip()
        mode = Path(path).stat().st_mode
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read the API key file {path}: {exc}") from None
    if not key:
        raise ValueError(f"the API key file {path} is empty")
    if mode & 0o077:
        log.warning("wcd serve: the API key file %s is readable by other users (chmod 600)", path)
    return key
