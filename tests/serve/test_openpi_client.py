"""The stock `openpi-client` (0.1.2, from PyPI, unmodified) against a real `wcd serve`.

openpi's `WebsocketClientPolicy` runs in a scratch virtual environment of its own (numpy,
msgpack, websockets, dm-tree: no torch, no wcd), driven line by line over stdin/stdout by a
small script. The Meta-World episodes run here, in the test process, so the only thing between
the simulator and the planner is openpi's client and the socket. The same frames drive an
in-process planner as the openpi dialect defines it (the prompt is the task; each observation
after the first is the feedback of the chunk before it, its only key frame the chunk's last);
the served run must choose the same candidates, audit the same errors and end the same way.

The environment is built once under /tmp (or ``$WCD_OPENPI_VENV``) and reused; the test is
skipped only when PyPI cannot be reached to build it.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.serve.conftest import TASK, planner_config
from wcd.envs import MetaWorldEnv
from wcd.planner import Planner
from wcd.rollout.agents import make_env
from wcd.testing.serve_process import ServeProcess
from wcd.wam.protocol import Observation

# it pip-installs openpi-client from the registry and runs `wcd serve` in a subprocess
pytestmark = [pytest.mark.network, pytest.mark.integration]

OPENPI_CLIENT = "openpi-client==0.1.2"
# its websocket client imports typing_extensions without declaring it
REQUIREMENTS = (OPENPI_CLIENT, "typing_extensions")
VENV = Path(os.environ.get("WCD_OPENPI_VENV", Path(tempfile.gettempdir()) / "wcd-openpi-client"))
N = 2  # candidates: small, so that full episodes stay quick

# runs in the scratch environment: openpi's client as shipped, numpy arrays as base64 in JSON
DRIVER = r"""
import base64, json, sys
import numpy as np
from openpi_client.websocket_client_policy import WebsocketClientPolicy

def encode(x):
    if isinstance(x, np.ndarray):
        return {"b64": base64.b64encode(x.tobytes()).decode(), "dtype": x.dtype.str,
                "shape": list(x.shape)}
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        return {str(k): encode(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [encode(v) for v in x]
    return x

def decode(x):
    if isinstance(x, dict) and "b64" in x:
        raw = base64.b64decode(x["b64"])
        return np.frombuffer(raw, dtype=x["dtype"]).reshape(x["shape"]).copy()
    if isinstance(x, dict):
        return {k: decode(v) for k, v in x.items()}
    return x

policy = WebsocketClientPolicy(host="127.0.0.1", port=int(sys.argv[1]))
print(json.dumps({"metadata": encode(policy.get_server_metadata())}), flush=True)
for line in sys.stdin:
    try:
        reply = {"result": encode(policy.infer(decode(json.loads(line))))}
    except RuntimeError as exc:  # how openpi's client reports a server's failure
        reply = {"raised": str(exc)}
    print(json.dumps(reply), flush=True)
"""


def _encode(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        data = base64.b64encode(np.ascontiguousarray(x).tobytes()).decode()
        return {"b64": data, "dtype": x.dtype.str, "shape": list(x.shape)}
    return x


def _decode(x: Any) -> Any:
    if isinstance(x, dict) and "b64" in x:
        raw = base64.b64decode(x["b64"])
        return np.frombuffer(raw, dtype=x["dtype"]).reshape(x["shape"]).copy()
    if isinstance(x, dict):
        return {k: _decode(v) for k, v in x.items()}
    return x


def _pip(python: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [str(python), "-m", "pip", "--disable-pip-version-check", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def openpi_python() -> Path:
    """The python of a scratch environment with the stock openpi-client (and no torch)."""
    python = VENV / "bin" / "python"
    marker = VENV / ".installed"
    if not marker.exists() or marker.read_text().split() != list(REQUIREMENTS):
        subprocess.run(["rm", "-rf", str(VENV)], check=True)
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True, timeout=300)
        done = _pip(python, "install", "-q", *REQUIREMENTS)
        if done.returncode != 0:
            # skipped only when the registry cannot be reached; any other failure fails
            probe = _pip(python, "download", "--no-deps", "-q", "-d", str(VENV), OPENPI_CLIENT)
            if probe.returncode != 0:
                pytest.skip(
                    f"PyPI unreachable, cannot install {OPENPI_CLIENT}: {probe.stderr[-300:]}"
                )
            pytest.fail(f"pip could not install {OPENPI_CLIENT}:\n{done.stderr[-2000:]}")
        marker.write_text(" ".join(REQUIREMENTS) + "\n")
    check = "import importlib.util as u, sys; sys.exit(u.find_spec('torch') is not None)"
    assert subprocess.run([str(python), "-c", check]).returncode == 0, "torch in the venv"
    return python


@contextlib.contextmanager
def wcd_serve(wam: Any, tmp_path: Path) -> Iterator[int]:
    """`wcd serve` as a robot would run it, with the planner of `planner_config(N)`; its port."""
    cfg = planner_config(N)
    pred = cfg.predictor
    args = ["--planner.n_candidates", str(N), "--planner.selector", cfg.selector]
    args += ["--planner.seed", str(cfg.seed)]
    args += ["--planner.predictor.warmup", str(pred.warmup)]
    args += ["--planner.predictor.train_steps", str(pred.train_steps)]
    args += ["--planner.predictor.hidden", str(pred.hidden)]
    with ServeProcess(args, model=wam, workdir=tmp_path) as srv:
        try:
            yield srv.port
        finally:
            srv.proc.terminate()
            srv.proc.wait(timeout=60)


class OpenPiDriver:
    """openpi's `WebsocketClientPolicy` in the scratch environment, one infer per line."""

    def __init__(self, python: Path, script: Path, port: int) -> None:
        self.proc = subprocess.Popen(
            [str(python), str(script), str(port)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self.metadata: dict[str, Any] = _decode(self._read())["metadata"]

    def _read(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        assert line, "the openpi client exited"
        return json.loads(line)

    def infer(self, obs: dict[str, Any]) -> dict[str, Any]:
        """`policy.infer(obs)`'s result, or ``{"raised": text}`` where the client raised."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps({k: _encode(v) for k, v in obs.items()}) + "\n")
        self.proc.stdin.flush()
        reply = self._read()
        return reply if "raised" in reply else _decode(reply["result"])

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=30)


class InProcessOpenPi:
    """The reference: a planner fed what the openpi dialect feeds it from the same frames."""

    def __init__(self, wam: Any) -> None:
        self.planner = Planner(wam, planner_config(N))
        self.records: list[dict[str, Any]] = []

    def infer(self, image: np.ndarray, state: np.ndarray, new_episode: bool) -> dict[str, Any]:
        seen = Observation(frames=image[None].copy(), state=state[None].astype(np.float32))
        if new_episode:  # the chunk still pending at an episode's end is never audited
            self.planner.reset(TASK)
            decision = self.planner.act(seen)
        else:  # the chunk's last key frame; the earlier ones are masked
            record = self.planner.observe(seen, trailing=True)
            self.records.append(record.to_dict())
            decision = self.planner.act()
        return {"actions": decision.actions.astype(np.float32), "chosen": decision.record.chosen}


def openpi_episode(
    infer: Any, env: MetaWorldEnv, seed: int, keys: tuple[str, str]
) -> tuple[bool, int, list[int]]:
    """openpi's loop: observe, infer a chunk, execute all of it, repeat until the episode ends.

    `infer(obs, image, state, first)` answers one observation map; returns success, steps and
    the chosen candidates."""
    obs, _ = env.reset(seed=seed)
    chosen: list[int] = []
    done, first = False, True
    while not done:
        message = {keys[0]: obs["image"], keys[1]: obs["state"].astype(np.float32), "prompt": TASK}
        reply = infer(message, obs["image"], obs["state"], first)
        assert reply["actions"].shape == (8, 4) and reply["actions"].dtype == np.float32
        chosen.append(int(reply["chosen"]))
        first = False
        for action in reply["actions"]:
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            if done:
                break
    return env.succeeded, env.steps, chosen


def test_stock_openpi_client_runs_full_episodes_as_the_in_process_planner(
    wam, openpi_python: Path, tmp_path: Path
) -> None:
    script = tmp_path / "openpi_driver.py"
    script.write_text(DRIVER)
    env = make_env(wam, TASK)
    seeds = (3, 11)

    reference = InProcessOpenPi(wam)
    want = [
        openpi_episode(lambda m, i, s, f: reference.infer(i, s, f), env, seed, ("image", "state"))
        for seed in seeds
    ]

    with wcd_serve(wam, tmp_path) as port:
        client = OpenPiDriver(openpi_python, script, port)
        try:
            meta = client.metadata
            assert "openpi" in meta["dialects"]
            announced = tuple(meta["openpi"]["observation"])
            assert announced == ("image", "state")
            assert meta["openpi"]["action_horizon"] == meta["chunk_length"] == 8

            records: list[dict[str, Any]] = []

            def served(message: dict[str, Any], image: Any, state: Any, first: bool) -> Any:
                reply = client.infer(message)
                assert "raised" not in reply, reply
                if first:
                    assert "record" not in reply
                else:
                    records.append(reply["record"])
                return reply

            # episode 1 with the keys the metadata announces; episode 2 with openpi's own
            # keys, the same prompt, after the bare reset openpi's runtime can send
            got = [openpi_episode(served, env, seeds[0], announced)]
            assert set(client.infer({"reset": True})) == {"server_timing"}  # openpi's {} reply
            got.append(
                openpi_episode(served, env, seeds[1], ("observation/image", "observation/state"))
            )
            assert got == want
            assert any(len(chosen) > 4 for _, _, chosen in got)  # long loops, not one chunk
            # the audits the server ran on the implicit feedback: only the last key frame
            assert len(records) == len(reference.records)
            for mine, theirs in zip(records, reference.records, strict=True):
                assert mine["chosen"] == theirs["chosen"]
                assert np.isnan(theirs["frame_errors"][0]) and mine["frame_errors"][0] is None
                assert mine["frame_errors"][1] == pytest.approx(theirs["frame_errors"][1])
                assert mine["backward_error"] == pytest.approx(theirs["backward_error"])

            # a refusal reaches an openpi caller as openpi's client reports one: it raises
            obs, _ = env.reset(seed=0)
            bad = {"observation/image": obs["image"].astype(np.float32), "prompt": TASK}
            raised = client.infer(bad)["raised"]
            assert "Error in inference server" in raised and "bad_observation" in raised
            assert "uint8" in raised
            unknown = client.infer({"observation/image": obs["image"], "prompt": "no-such-task"})
            assert "bad_request" in unknown["raised"]
            # the connection is still usable: a new prompt starts a new episode
            again = {"observation/image": obs["image"], "observation/state": obs["state"]}
            reply = client.infer({**again, "prompt": TASK, "reset": True})
            assert reply["actions"].shape == (8, 4) and reply["step"] == 0
        finally:
            client.close()


# -- the dialect's rules, in process (no scratch environment needed) ---------------------------


def test_prompt_reset_and_implicit_feedback_in_a_session(wam) -> None:
    from tests.serve.test_hardening import observation, refused, session

    s = session(wam, n=2)
    first = {"observation/image": observation(0)["image"], "prompt": TASK}
    assert s.text_errors(first)  # the connection's first message is openpi's
    reply = s.handle(first)
    assert reply["step"] == 0 and "record" not in reply
    again = s.handle({"observation/image": observation(1)["image"]})  # no prompt: the episode
    assert again["step"] == 1 and again["record"]["step"] == 0
    errors = again["record"]["frame_errors"]
    assert errors[0] is None and errors[-1] is not None  # only the last key frame was seen
    # a refused observation changes nothing: still step 1 with its chunk pending
    refused(s, {"observation/image": observation(2)["image"][:8]}, "bad_observation")
    assert s.core.step == 1 and s.core.pending
    assert s.handle({"reset": True}) == {}  # the next observation starts an episode
    assert s.handle(first)["step"] == 0 and s.core.episodes == 2
    assert s.handle({**first, "reset": True})["step"] == 0 and s.core.episodes == 3
    refused(s, {**first, "prompt": "no-such-task"}, "bad_request")
    assert s.task == TASK and s.core.pending  # a refused task left the episode as it was
    assert s.handle({**first, "prompt": "reach"})["step"] == 0 and s.task == "reach"


def test_errors_are_text_only_on_an_openpi_connection(wam) -> None:
    from tests.serve.test_hardening import observation, session

    flat = {"image": observation(0)["image"]}  # the key the metadata announces works flat
    s = session(wam)
    assert not s.text_errors({"type": "reset", "task": TASK})
    assert not s.text_errors(flat)  # a wcd connection reads maps, whatever it sends
    s = session(wam)
    assert s.text_errors(flat) and s.text_errors({"reset": True})
    assert not s.text_errors({"type": "status"}) and not s.text_errors({"obs": {}})
    assert s.handle({**flat, "prompt": TASK})["actions"].shape == (8, 4)
