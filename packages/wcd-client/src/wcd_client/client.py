"""A small synchronous client of the WCD policy server (robot or simulator side).

    client = PolicyClient("127.0.0.1", 8000)
    client.metadata["chunk_length"]
    client.reset("drawer-close", seed=0)
    reply = client.infer(image=frame, state=proprio)        # reply["actions"]: [L, A] float32
    record = client.feedback(images=key_frames, states=key_states, executed=reply["actions"])

It depends on `websockets` and `msgpack` only (plus numpy), not on torch, so it fits a robot's
own environment. An error reply raises `ServerError` (the connection stays usable).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from wcd_client.wire import packb, unpackb


class ServerError(RuntimeError):
    """The server refused a request; `code` is its error code."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class PolicyClient:
    """One connection (one planner session) to a WCD server.

    Args:
        host, port: the server.
        api_key: sent as `Authorization: Api-Key <key>` when set.
        connect_timeout: seconds to keep retrying while the server is not up yet.
        max_size: largest reply accepted (bytes; None: no limit).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8000,
        api_key: str | None = None,
        connect_timeout: float = 30.0,
        max_size: int | None = 256 * 2**20,
    ) -> None:
        self.uri = f"ws://{host}:{port}"
        headers = {"Authorization": f"Api-Key {api_key}"} if api_key else None
        deadline = time.monotonic() + connect_timeout
        while True:
            try:
                self._ws: ClientConnection = connect(
                    self.uri,
                    compression=None,
                    max_size=max_size,
                    additional_headers=headers,
                    open_timeout=max(1.0, connect_timeout),
                ).__enter__()  # entered by hand: the connection lives as long as this client
                break
            except InvalidStatus:
                raise  # e.g. 401: retrying will not help
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        try:
            self.metadata: dict[str, Any] = unpackb(self._ws.recv())
        except BaseException:  # no client is returned to close it: close it here
            self._ws.close()
            raise
        self.last_timing: dict[str, float] = {}

    # -- raw ------------------------------------------------------------------------------------
    def send_raw(self, data: bytes | str) -> Any:
        """Send one frame as is and return the decoded reply (for tests and fuzzing); a text
        reply (the server's refusal of an openpi message) is returned as the text."""
        self._ws.send(data)
        reply = self._ws.recv()
        return reply if isinstance(reply, str) else unpackb(reply)

    def request(self, message: dict[str, Any]) -> dict[str, Any]:
        """Send a message map; return the reply, raising ServerError on an error reply."""
        reply = self.send_raw(packb(message))
        self.last_timing = reply.pop("server_timing", {}) if isinstance(reply, dict) else {}
        if isinstance(reply, str):  # "wcd serve refused the request (<code>): <message>"
            code, _, text = reply.partition("): ")
            raise ServerError(code.rpartition("(")[2] or "error", text or reply)
        if isinstance(reply, dict) and "error" in reply:
            err = reply["error"]
            raise ServerError(str(err.get("code")), str(err.get("message")))
        return reply

    # -- the wcd messages -------------------------------------------------------------------
    def reset(self, task: str, seed: int | None = None) -> dict[str, Any]:
        """Start an episode of `task` (the episode seed fixes the candidates' noise)."""
        msg: dict[str, Any] = {"type": "reset", "task": task}
        if seed is not None:
            msg["seed"] = int(seed)
        return self.request(msg)

    def infer(
        self,
        image: np.ndarray | None = None,
        state: np.ndarray | None = None,
        *,
        return_candidates: bool = False,
        return_latents: bool = False,
    ) -> dict[str, Any]:
        """The next action chunk (``reply["actions"]`` [L, A]); image and state only at the first
        infer of an episode (later frames go through `feedback`)."""
        msg: dict[str, Any] = {"type": "infer"}
        if image is not None:
            obs: dict[str, Any] = {"image": np.asarray(image)}
            if state is not None:
                obs["state"] = np.asarray(state, dtype=np.float32)
            msg["observation"] = obs
        if return_candidates:
            msg["return_candidates"] = True
        if return_latents:
            msg["return_latents"] = True
        return self.request(msg)

    def feedback(
        self,
        images: np.ndarray,
        states: np.ndarray | None = None,
        executed: np.ndarray | None = None,
    ) -> dict[str, Any]:
        """Hand back the K real key frames [K', H, W, 3] seen while the chunk ran (and the
        actions actually executed, [L', A]); returns the audited step record."""
        obs: dict[str, Any] = {"image": np.asarray(images)}
        if states is not None:
            obs["state"] = np.asarray(states, dtype=np.float32)
        msg: dict[str, Any] = {"type": "feedback", "observation": obs}
        if executed is not None:
            msg["executed_actions"] = np.asarray(executed, dtype=np.float32)
        return self.request(msg)["record"]

    def trained(self) -> list[dict[str, Any]]:
        """The training results of this episode's audited steps not reported yet (the
        predictor trains in the background after each feedback; the server waits for it):
        ``{"step", "train_loss", "predictor_train"}`` per step."""
        return list(self.request({"type": "trained"})["trained"])

    def status(self, task: str | None = None) -> dict[str, Any]:
        """The task's online state: buffer size, predictor updates, a weight checksum."""
        msg: dict[str, Any] = {"type": "status"}
        if task is not None:
            msg["task"] = task
        return self.request(msg)

    def close(self) -> None:
        self._ws.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
