"""`wcd serve` as a subprocess on a free loopback port, as a robot's host runs it.

    with ServeProcess(["--server.save_every", "0"], model=wam, workdir=tmp_path) as srv:
        client = PolicyClient(port=srv.port)
        srv.stop(signal.SIGTERM)

The tests of the server's signals and of stock clients and the robustness benchmark start the
server this way, so that what they exercise is the command a deployment runs, argument parsing
and signal handlers included. The server always binds 127.0.0.1 (any ``--server.host`` in
`args` is refused), on port 0, and its bound port is read from its ``listening on`` line.

Only the standard library is imported here; the model, when one is given, is saved with
`wcd.wam.tiny`.
"""

from __future__ import annotations

import contextlib
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

LISTENING = re.compile(r"listening on ws://127\.0\.0\.1:(\d+)")
"""The line `wcd serve` logs once it accepts connections, with the bound port."""


class ServeProcess:
    """A `wcd serve` subprocess on 127.0.0.1 whose output is collected by a thread.

    Args:
        args: further command-line arguments (``--server.*``, ``--planner.*``, ...).
        model: a TinyWAM to serve instead of the shipped reference; it is saved under
            `workdir` and passed as ``--checkpoint``.
        workdir: where the model's checkpoint is written (required with a model).
        threads: torch threads of the server (``--threads``).
        start_timeout: seconds to wait for the ``listening`` line.

    `$WCD_API_KEY` is removed from the server's environment, so that a key set in the caller's
    shell never turns authentication on behind a test's back. Entering starts the server;
    leaving kills it if it is still running. `output()` is everything it printed so far.
    """

    def __init__(
        self,
        args: list[str] | tuple[str, ...] = (),
        *,
        model: Any = None,
        workdir: str | Path | None = None,
        threads: int = 1,
        start_timeout: float = 180.0,
    ) -> None:
        if any(a == "--server.host" or a.startswith("--server.host=") for a in args):
            raise ValueError("ServeProcess always binds 127.0.0.1; drop --server.host")
        self.cmd = [sys.executable, "-m", "wcd.cli", "serve", "--server.host", "127.0.0.1"]
        self.cmd += ["--server.port", "0", "--threads", str(threads), *args]
        if model is not None and not _is_the_reference(model):
            if workdir is None:
                raise ValueError("a model to serve needs a workdir for its checkpoint")
            from wcd.wam.tiny import save_model

            save_model(model.net, Path(workdir) / "ckpt")
            self.cmd += ["--checkpoint", str(Path(workdir) / "ckpt")]
        self.start_timeout = start_timeout
        self.port = 0
        self._proc: subprocess.Popen[str] | None = None
        self._lines: queue.Queue[str] = queue.Queue()
        self._output: list[str] = []
        self._lock = threading.Lock()
        self._reader: threading.Thread | None = None

    def start(self) -> ServeProcess:
        """Start the server and wait until it listens (RuntimeError with its output if not)."""
        env = {k: v for k, v in os.environ.items() if k != "WCD_API_KEY"}
        self._proc = subprocess.Popen(
            self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + self.start_timeout
        while not self.port and time.monotonic() < deadline and self.proc.poll() is None:
            with contextlib.suppress(queue.Empty):
                found = LISTENING.search(self._lines.get(timeout=0.5))
                self.port = int(found.group(1)) if found else 0
        if not self.port:
            self.kill()
            raise RuntimeError("wcd serve did not start:\n" + "".join(self.output()[-8000:]))
        return self

    @property
    def proc(self) -> subprocess.Popen[str]:
        """The server's process (after `start`), e.g. to send it a signal."""
        if self._proc is None:
            raise RuntimeError("the server was not started")
        return self._proc

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._lock:
                self._output.append(line)
            self._lines.put(line)

    def output(self) -> str:
        """Everything the server printed so far (stdout and stderr)."""
        with self._lock:
            return "".join(self._output)

    def lines(self) -> list[str]:
        """The server's output so far, line by line."""
        with self._lock:
            return list(self._output)

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def healthy(self, timeout: float = 10.0) -> bool:
        """Whether ``GET /healthz`` answers 200."""
        try:
            url = f"http://127.0.0.1:{self.port}/healthz"
            with urllib.request.urlopen(url, timeout=timeout) as r:
                return bool(r.status == 200)
        except OSError:
            return False

    def tracebacks(self) -> int:
        """How many tracebacks the server printed."""
        return sum("Traceback" in line for line in self.lines())

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 90.0) -> int | None:
        """Send `sig` and wait for the exit status; SIGKILL after `timeout` (then None)."""
        if self._proc is None:
            return None
        code: int | None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                code = self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                code = None
                self.kill()
        else:
            code = self.proc.returncode
        self._join()
        return code

    def kill(self) -> None:
        """Kill the server if it still runs, and wait for it."""
        if self._proc is not None and self._proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=30)
        self._join()

    def _join(self) -> None:
        if self._reader is not None:
            self._reader.join(timeout=10)

    def __enter__(self) -> ServeProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.kill()


def _is_the_reference(model: Any) -> bool:
    """Whether `model` was loaded from the shipped reference's weights, which `wcd serve` loads
    when no ``--checkpoint`` is given."""
    from wcd.wam.tiny.checkpoint import weights_digest

    sha = getattr(model, "weights_sha256", None)
    return sha is not None and sha == weights_digest(None)
