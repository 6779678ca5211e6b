"""The policy server over a real socket on loopback: handshake, episodes equal to the in-process
planner (our messages and LingBot-VA's), error replies, concurrent sessions, restart."""

from __future__ import annotations

import copy
import signal
import threading
import time
import urllib.request

import msgpack
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosedError, InvalidStatus

from tests.serve.conftest import TASK, planner_config
from wcd.envs import MetaWorldEnv
from wcd.planner import Planner
from wcd.rollout.agents import PlannerAgent, make_env
from wcd.rollout.loop import run_episode
from wcd.serve import (
    BackgroundServer,
    PolicyClient,
    ServerConfig,
    ServerError,
    packb,
    run_lingbot_episode,
    run_remote_episode,
)
from wcd.testing.serve_process import ServeProcess
from wcd.testing.tiny import random_tiny_wam

STEPS = 32  # four decision steps of 8 actions: short, ends on a chunk boundary


@pytest.fixture(scope="module")
def env(wam) -> MetaWorldEnv:
    return make_env(wam, TASK)


def in_process(wam, env, seed: int, n: int = 4, steps: int = STEPS):
    agent = PlannerAgent(Planner(wam, planner_config(n)))
    result = run_episode(agent, env, seed=seed, max_steps=steps)
    return result, [d.record.chosen for d in agent.decisions], agent.decisions


def test_handshake_metadata_and_healthz(wam) -> None:
    with BackgroundServer(wam, ServerConfig(port=0), planner_config(4)) as srv:
        with PolicyClient(port=srv.port) as client:
            meta = client.metadata
            assert meta["server"] == "wcd" and meta["backbone"] == wam.spec.name
            assert meta["chunk_length"] == 8 and meta["action_dim"] == 4
            assert meta["frames_per_chunk"] == 2 and meta["n_candidates"] == 4
            assert meta["selector"] == "wcd"
            assert meta["observation"]["image"] == {"shape": [64, 64, 3], "dtype": "|u1"}
            assert meta["observation"]["state"]["shape"] == [4]
            assert meta["camera"] == wam.spec.camera == "workspace"  # the reference's
            assert meta["rendering"] == {}  # collected with the environment's defaults
            again = client.request({"type": "metadata"})
            assert again["backbone"] == meta["backbone"]
        with urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/healthz", timeout=10) as r:
            assert r.status == 200 and r.read() == b"OK\n"


def test_api_key_is_required_when_set(wam) -> None:
    with BackgroundServer(wam, ServerConfig(port=0, api_key="s3cret"), planner_config(2)) as srv:
        with pytest.raises(InvalidStatus):
            PolicyClient(port=srv.port, connect_timeout=2)
        with pytest.raises(InvalidStatus):
            PolicyClient(port=srv.port, api_key="wrong", connect_timeout=2)
        with PolicyClient(port=srv.port, api_key="s3cret") as client:
            assert client.metadata["server"] == "wcd"


@pytest.mark.integration
@pytest.mark.parametrize("seed,steps", [(5, STEPS), (8, STEPS - 4)])  # the second ends mid-chunk
def test_meta_world_episode_through_the_server_equals_the_in_process_run(
    wam, env, seed: int, steps: int
) -> None:
    episode, chosen, decisions = in_process(wam, env, seed=seed, steps=steps)
    with BackgroundServer(wam, ServerConfig(port=0), planner_config(4)) as srv:  # noqa: SIM117
        with PolicyClient(port=srv.port) as client:
            remote = run_remote_episode(client, env, seed=seed, max_steps=steps)
            assert remote.success == episode.success and remote.chosen == chosen
            assert remote.steps == episode.steps
            # the audit happened on the server: the same backward errors as in process
            assert [r["backward_error"] for r in remote.records] == pytest.approx(
                [d.record.backward_error for d in decisions]
            )
            status = client.status()
            assert status["buffer"] == len(chosen) and status["warm"]


def test_candidates_and_latents_are_returned_on_request(wam, env) -> None:
    with BackgroundServer(wam, ServerConfig(port=0), planner_config(3)) as srv:  # noqa: SIM117
        with PolicyClient(port=srv.port) as client:
            obs, _ = env.reset(seed=1)
            client.reset(TASK, seed=1)
            reply = client.infer(
                obs["image"], obs["state"], return_candidates=True, return_latents=True
            )
            assert reply["candidates"].shape == (3, 8, 4)
            assert reply["latents"].shape == (3, *wam.spec.latent_shape)
            assert np.array_equal(reply["candidates"][reply["chosen"]], reply["actions"])
            assert len(reply["scores"]["fused"]) == 3
            assert "infer_ms" in client.last_timing


def lingbot_episode(client: PolicyClient, env: MetaWorldEnv, seed: int) -> list[int]:
    """LingBot-VA's RoboTwin client loop, message for message, over Meta-World."""
    obs, _ = env.reset(seed=seed)

    def fmt(image, state):
        return {"observation.images.cam_high": image, "observation.state": state}

    assert (
        client.request({"reset": True, "prompt": TASK, "seed": seed, "save_visualization": False})
        == {}
    )
    first, steps, chosen = True, 0, []
    first_obs = fmt(obs["image"], obs["state"])
    while steps < STEPS:
        ret = client.request(
            {
                "obs": first_obs,
                "prompt": TASK,
                "save_visualization": False,
                "video_guidance_scale": 5,
                "action_guidance_scale": 1,
            }
        )
        action = ret["action"]  # [A, F, N]
        chosen.append(ret["chosen"])
        assert action.shape == (4, 3 if first else 2, 4)
        per_frame = action.shape[2] // 4  # LingBot grabs a key frame every N // 4 actions
        key_frames = []
        for i in range(1 if first else 0, action.shape[1]):
            for j in range(action.shape[2]):
                chunk = env.step_chunk(action[:, i, j][None])
                steps += 1
                if (j + 1) % per_frame == 0:
                    key_frames.append(fmt(chunk.frames[-1], chunk.states[-1]))
        first = False
        reply = client.request(
            {
                "obs": key_frames,
                "compute_kv_cache": True,
                "imagine": False,
                "save_visualization": False,
                "state": action,
            }
        )
        assert reply["record"]["backward_error"] is not None
    return chosen


@pytest.mark.integration
def test_the_lingbot_runtime_loop_drives_the_same_episode(wam, env) -> None:
    _, chosen, _ = in_process(wam, env, seed=10)
    with BackgroundServer(wam, ServerConfig(port=0), planner_config(4)) as srv:  # noqa: SIM117
        with PolicyClient(port=srv.port) as client:
            remote = run_lingbot_episode(client, env, seed=10, max_steps=STEPS)
    assert remote.chosen == chosen and remote.steps == STEPS


@pytest.mark.integration
def test_lingbot_va_messages_drive_the_same_episode(wam, env) -> None:
    _, chosen, _ = in_process(wam, env, seed=9)
    with BackgroundServer(wam, ServerConfig(port=0), planner_config(4)) as srv:  # noqa: SIM117
        with PolicyClient(port=srv.port) as client:
            assert lingbot_episode(client, env, seed=9) == chosen


def bad_inputs(frame: np.ndarray) -> list[tuple[str, bytes | dict]]:
    """(expected error code, message) for each kind of bad input."""
    nan_state = np.full(4, np.nan, np.float32)
    return [
        ("malformed_message", b"\xc1\x00garbage"),
        (
            "malformed_message",
            msgpack.packb(
                {"x": {b"__ndarray__": True, b"data": b"12", b"dtype": "<f4", b"shape": [3]}}
            ),
        ),
        (
            "malformed_message",
            msgpack.packb(
                {"x": {b"__ndarray__": True, b"data": b"", b"dtype": "|O", b"shape": [0]}}
            ),
        ),
        ("unknown_message", {"type": "teleport"}),
        ("unknown_message", {"hello": 1}),
        ("bad_request", {"type": "reset"}),
        ("bad_request", {"type": "reset", "task": "no-such-task"}),  # the episode survives it
        ("bad_observation", {"type": "infer", "observation": {"image": frame[:32]}}),
        ("bad_observation", {"type": "infer", "observation": {"image": frame.astype(np.float32)}}),
        ("bad_observation", {"type": "infer", "observation": {"image": frame[..., :2]}}),
        ("bad_observation", {"type": "infer", "observation": {"state": np.zeros(4, np.float32)}}),
        ("bad_observation", {"type": "infer", "observation": {"image": frame, "state": nan_state}}),
        (
            "bad_observation",
            {"type": "infer", "observation": {"image": frame, "state": np.zeros(3, np.float32)}},
        ),
    ]


def test_every_bad_input_gets_an_error_reply_and_nothing_is_lost(wam, env) -> None:
    cfg = ServerConfig(port=0, max_message_bytes=160 * 1024)
    with BackgroundServer(wam, cfg, planner_config(3)) as srv:
        with PolicyClient(port=srv.port) as client:
            obs, _ = env.reset(seed=2)
            frame = obs["image"]
            # before any episode: feedback and infer are out of order
            for msg in (
                {"type": "feedback", "observation": {"image": frame[None]}},
                {
                    "compute_kv_cache": True,
                    "obs": [{"image": frame}],
                    "state": np.zeros((4, 2, 4), np.float32),
                },
            ):
                with pytest.raises(ServerError) as err:
                    client.request(msg)
                assert err.value.code == "out_of_order"
            client.reset(TASK, seed=2)
            with pytest.raises(ServerError, match="out_of_order"):  # feedback before any infer
                client.feedback(images=frame[None])
            for code, msg in bad_inputs(frame):  # at the first infer of the episode
                data = msg if isinstance(msg, bytes) else packb(msg)
                out = client.send_raw(data)
                assert out["error"]["code"] == code, (code, out)
                assert out["error"]["message"]
            reply = client.infer(frame, obs["state"])
            chunk = env.step_chunk(reply["actions"])
            client.feedback(chunk.frames[[3, 7]], chunk.states[[3, 7]], reply["actions"])
            before = client.status()
            reply = client.infer()
            chunk = env.step_chunk(reply["actions"])
            for code, msg in bad_inputs(frame)[:7]:  # while a chunk is pending
                data = msg if isinstance(msg, bytes) else packb(msg)
                assert client.send_raw(data)["error"]["code"] == code
            # feedback with bad frames: NaN actions, wrong dtype, too many frames, out-of-range
            for code, fb in [
                (
                    "bad_request",
                    {
                        "image": chunk.frames[[3, 7]],
                        "executed_actions": np.full((8, 4), np.nan, np.float32),
                    },
                ),
                ("bad_observation", {"image": chunk.frames[[3, 7]].astype(np.int16)}),
                ("bad_observation", {"image": chunk.frames}),
                (
                    "bad_request",
                    {
                        "image": chunk.frames[[3, 7]],
                        "executed_actions": np.zeros((9, 4), np.float32),
                    },
                ),
            ]:
                msg = {"type": "feedback", "observation": {"image": fb["image"]}}
                if "executed_actions" in fb:
                    msg["executed_actions"] = fb["executed_actions"]
                assert client.send_raw(packb(msg))["error"]["code"] == code
            with pytest.raises(ServerError, match="out_of_order"):  # infer while a chunk is pending
                client.infer()
            # the connection, the episode and the task state survived every refusal
            mid = client.status()
            assert {k: mid[k] for k in ("buffer", "updates", "predictor_checksum", "step")} == {
                k: before[k] for k in ("buffer", "updates", "predictor_checksum", "step")
            }
            record = client.feedback(chunk.frames[[3, 7]], chunk.states[[3, 7]], reply["actions"])
            assert record["step"] == 1 and client.status()["buffer"] == before["buffer"] + 1
        with PolicyClient(port=srv.port) as other:  # the server serves new connections too
            assert other.status(TASK)["buffer"] == before["buffer"] + 1
            # a request above max_message_bytes is never buffered: websockets closes with 1009
            with pytest.raises(ConnectionClosedError) as closed:
                other.send_raw(packb({"type": "infer", "blob": b"\0" * 400_000}))
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
        with PolicyClient(port=srv.port) as third:  # and nothing was lost
            assert third.status(TASK)["buffer"] == before["buffer"] + 1
        assert srv.server.crashes == 0


@pytest.mark.integration
def test_two_concurrent_clients_on_different_tasks_do_not_mix_state(wam) -> None:
    tasks = [(TASK, 11), ("reach", 12)]
    expected = {}
    for task, seed in tasks:
        e = make_env(wam, task)
        expected[task] = in_process(wam, e, seed)[1]
        e.close()
    results: dict[str, list[int]] = {}
    status: dict[str, dict] = {}
    errors: list[BaseException] = []

    def drive(task: str, seed: int, port: int) -> None:
        try:
            e = make_env(wam, task)
            with PolicyClient(port=port) as client:
                results[task] = run_remote_episode(client, e, seed=seed, max_steps=STEPS).chosen
                status[task] = client.status()
            e.close()
        except BaseException as exc:  # surfaced in the main thread
            errors.append(exc)

    with BackgroundServer(wam, ServerConfig(port=0), planner_config(4)) as srv:
        threads = [threading.Thread(target=drive, args=(t, s, srv.port)) for t, s in tasks]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
    assert not errors, errors
    for task, _ in tasks:
        assert results[task] == expected[task]
        assert status[task]["buffer"] == len(expected[task]) and status[task]["episodes"] == 1
    assert status[TASK]["predictor_checksum"] != status["reach"]["predictor_checksum"]


@pytest.mark.integration
def test_server_restart_restores_predictor_and_buffer(wam, env, tmp_path) -> None:
    cfg = ServerConfig(port=0, state_dir=str(tmp_path / "state"))
    with BackgroundServer(wam, cfg, planner_config(3)) as srv:  # noqa: SIM117
        with PolicyClient(port=srv.port) as client:
            run_remote_episode(client, env, seed=4, max_steps=STEPS)
            first = client.status()
    assert list((tmp_path / "state").glob("*.safetensors"))
    with BackgroundServer(wam, cfg, planner_config(3)) as srv:
        assert srv.server.restored == [TASK]  # found at start
        with PolicyClient(port=srv.port) as client:
            restored = client.status(TASK)
            for key in ("buffer", "added", "updates", "episodes", "predictor_checksum", "warm"):
                assert restored[key] == first[key], key
            # and learning continues from there
            run_remote_episode(client, env, seed=6, max_steps=STEPS)
            assert client.status()["buffer"] == first["buffer"] + STEPS // 8


def test_a_deferred_training_owed_when_a_connection_closes_is_run_and_saved(wam, tmp_path) -> None:
    """openpi's and LingBot-VA's clients close without asking for the last trainings of a
    deferred update: the server runs them when the connection closes, so the saved state is
    that of a client that asked (``trained``) before closing."""
    from dataclasses import replace

    from tests.serve.conftest import observation

    deferred = replace(planner_config(3), predictor_update="deferred")

    def served(state: str, ask: bool) -> dict:
        cfg = ServerConfig(port=0, state_dir=str(tmp_path / state))
        with BackgroundServer(wam, cfg, deferred) as srv:  # noqa: SIM117
            with PolicyClient(port=srv.port) as client:
                client.reset(TASK, seed=0)
                first = observation(0)
                client.infer(first["image"], first["state"])
                for step in (1, 2):
                    seen = observation(step, 2)
                    client.feedback(seen["image"], seen["state"])
                    if step == 1:
                        client.infer()
                if ask:
                    client.trained()
        with BackgroundServer(wam, cfg, deferred) as srv:  # noqa: SIM117
            with PolicyClient(port=srv.port) as client:
                return client.status(TASK)

    asked, closed = served("asked", True), served("closed", False)
    assert closed["added"] == asked["added"] == 2
    assert closed["updates"] == asked["updates"] > 0
    assert closed["predictor_checksum"] == asked["predictor_checksum"]


def test_a_corrupt_state_file_is_moved_aside_and_the_server_serves(
    wam, env, tmp_path, caplog
) -> None:
    """An unreadable task file never stops the server: it is renamed to ``*.corrupt-<time>``
    with a logged warning, and its task starts afresh."""
    import logging

    from wcd.online.persist import task_filename

    state = tmp_path / "state"
    state.mkdir()
    (state / task_filename(TASK)).write_bytes(b"not a state file either")
    cfg = ServerConfig(port=0, state_dir=str(state))
    with (
        caplog.at_level(logging.WARNING),
        BackgroundServer(wam, cfg, planner_config(2)) as srv,
        PolicyClient(port=srv.port) as client,
    ):
        run_remote_episode(client, env, seed=4, max_steps=STEPS)
        assert client.status()["episodes"] == 1
    assert len(list(state.glob("*.corrupt-*"))) == 1
    assert caplog.text.count("not a readable WCD task state") == 1


def test_openpi_style_flat_observation_keys_without_a_reset(wam, env) -> None:
    """openpi clients send flat keys and never a reset: the prompt (else a default task) starts
    the episode, the reply is openpi's `actions` [L, A], and the next observation is the
    chunk's feedback."""
    from wcd.serve.session import SessionConfig

    cfg = ServerConfig(port=0, session=SessionConfig(default_task=TASK))
    obs, _ = env.reset(seed=0)
    flat = {"observation/image": obs["image"], "observation/state": obs["state"]}
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:  # noqa: SIM117
        with PolicyClient(port=srv.port) as client:
            reply = client.request(flat)  # no prompt: the default task
            assert reply["actions"].shape == (8, 4) and reply["actions"].dtype == np.float32
            assert client.status()["task"] == TASK and client.status()["pending"]
            reply = client.request({**flat, "prompt": TASK})  # the same task: the feedback
            assert reply["step"] == 1 and reply["record"]["step"] == 0
            with pytest.raises(ServerError) as info:  # a new prompt is a new task
                client.request({**flat, "prompt": "x"})
            assert info.value.code == "bad_request" and "'x'" in str(info.value)
            assert client.status()["step"] == 1 and client.status()["pending"]


@pytest.mark.integration
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_wcd_serve_saves_every_acknowledged_feedback_on_a_stop_signal(
    wam, env, tmp_path, sig: signal.Signals
) -> None:
    """`wcd serve` as systemd or a container runtime runs it: with ``save_every 0`` nothing is
    saved along the way, so every acknowledged row on disk was written by the graceful stop."""
    from wcd.online.persist import load_state

    state_dir = tmp_path / "state"
    args = ["--server.state_dir", str(state_dir), "--server.save_every", "0"]
    with ServeProcess([*args, "--planner.n_candidates", "2"], model=wam, workdir=tmp_path) as srv:
        client = PolicyClient(port=srv.port)
        remote = run_remote_episode(client, env, seed=4, max_steps=STEPS)
        acknowledged = client.status()["buffer"]
        assert acknowledged == len(remote.records) == STEPS // 8
        assert not list(state_dir.glob("*.safetensors"))  # save_every 0: nothing saved yet
        srv.proc.send_signal(sig)  # the client is still connected, as a robot would be
        assert srv.proc.wait(timeout=60) == 0
        client.close()
    output = srv.output()
    (saved,) = state_dir.glob("*.safetensors")
    state = load_state(saved)
    assert state.task == TASK and len(state.buffer) == acknowledged, output
    assert state.episodes == 1
    assert "Traceback" not in output


@pytest.mark.integration
@pytest.mark.parametrize("dialect", ["wcd", "lingbot"])
def test_the_server_trains_in_the_background_and_reports_every_loss(
    wam, env, dialect, monkeypatch
) -> None:
    """A feedback is answered before the predictor's training ends (the training is slowed
    down here, so that it cannot finish first); its loss arrives later, and the episode's
    records end up with the losses of the same deferred update run in process."""
    from dataclasses import replace

    from wcd.online.predictor import OnlinePredictor

    deferred = replace(planner_config(4), predictor_update="deferred")
    sync = PlannerAgent(Planner(wam, deferred))
    run_episode(sync, env, seed=3, max_steps=STEPS)
    want = [d.record.train_loss for d in sync.decisions]

    train = OnlinePredictor.train
    monkeypatch.setattr(
        OnlinePredictor, "train", lambda self, *a, **k: (time.sleep(0.3), train(self, *a, **k))[1]
    )
    replies: list[dict] = []
    request = PolicyClient.request

    def spy(self, message):
        reply = request(self, message)
        replies.append(copy.deepcopy(reply))  # as sent: the runtime completes its records
        return reply

    monkeypatch.setattr(PolicyClient, "request", spy)
    with BackgroundServer(wam, ServerConfig(port=0), deferred) as srv:  # noqa: SIM117
        with PolicyClient(port=srv.port) as client:
            remote = run_remote_episode(client, env, seed=3, max_steps=STEPS, dialect=dialect)
    fed_back = [r["record"] for r in replies if "record" in r]
    assert len(fed_back) == len(want) >= 3
    assert all(r["training"] == "background" and r["train_loss"] is None for r in fed_back)
    assert [r["train_loss"] for r in remote.records] == pytest.approx(want, rel=1e-6)
    assert all("training" not in r for r in remote.records)
    # later replies carry the losses of the trainings that have finished since
    assert any("trained" in r for r in replies)


def test_the_server_loads_the_progress_head_once_and_refuses_a_selector_without_one(
    wam, tmp_path, monkeypatch
) -> None:
    import wcd.planner.config
    from tests.scores.test_demo_progress import monotone_head
    from wcd.planner import PlannerConfig
    from wcd.scores.demo_progress import ProgressHeadConfig, save_progress_head
    from wcd.serve.server import PolicyServer

    with pytest.raises(ValueError, match="needs a demonstration-progress head"):
        PolicyServer(wam, ServerConfig(port=0), PlannerConfig(selector="demo-progress"))
    path = tmp_path / "head.safetensors"
    save_progress_head(
        monotone_head(wam.spec.latent_shape[1:], wam.tasks), path, ProgressHeadConfig(hidden=8)
    )
    loads = []
    load = wcd.planner.config.load_progress_head
    monkeypatch.setattr(
        wcd.planner.config, "load_progress_head", lambda *a: loads.append(a) or load(*a)
    )
    cfg = PlannerConfig(n_candidates=3, selector="demo-progress", progress_head=str(path))
    frame = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    with BackgroundServer(wam, ServerConfig(port=0), cfg) as srv:
        for _ in range(2):  # two connections, two sessions: one head, loaded at the start
            with PolicyClient(port=srv.port) as client:
                client.reset(TASK, seed=0)
                reply = client.infer(frame, np.zeros(4, np.float32), return_candidates=True)
                progress = reply["scores"]["demo_progress"]
                assert len(progress) == 3 and reply["chosen"] == int(np.argmin(progress))
    assert len(loads) == 1


def test_the_reference_is_served_from_its_own_folder(wam, tmp_path) -> None:
    """ServeProcess passes no --checkpoint for the shipped reference (wcd serve's default,
    with its camera and progress head beside it), and a copy of any other model."""
    from wcd.wam.tiny.checkpoint import weights_digest

    if wam.weights_sha256 != weights_digest(None):
        pytest.skip("the served model is not the shipped reference")
    assert "--checkpoint" not in ServeProcess(model=wam).cmd
    other = random_tiny_wam((TASK, "reach"), video_steps=2, action_steps=2)
    cmd = ServeProcess(model=other, workdir=tmp_path).cmd
    assert cmd[cmd.index("--checkpoint") + 1] == str(tmp_path / "ckpt")


def test_requests_that_change_a_task_hold_its_lock_openpi_ones_too(wam) -> None:
    """A ``status`` on a control thread waits on a task's lock; every request that may change
    the task's state holds it: an openpi observation that is a chunk's feedback, and a reset
    to another task holds the old task's and the new one's (once the store has it)."""
    from tests.serve.conftest import observation
    from wcd.serve.server import PolicyServer, _Client
    from wcd.serve.session import Session

    server = PolicyServer(wam, ServerConfig(port=0), planner_config(3))
    session = Session(wam, server.planner_config, server.store, server.config.session)
    client = _Client(session)
    held: list[list[str]] = []
    handle = session.handle

    def spy(msg):
        held.append(sorted(t for t, lock in server._task_locks.items() if lock.locked()))
        return handle(msg)

    session.handle = spy  # type: ignore[method-assign]
    openpi = {
        "observation/image": observation(0)["image"],
        "observation/state": observation(0)["state"],
    }
    server._plan(client, {**openpi, "prompt": TASK})  # the episode's start
    seen = observation(1)
    reply = server._plan(
        client, {"observation/image": seen["image"], "observation/state": seen["state"]}
    )
    assert "record" in reply  # it was the feedback of the first chunk
    assert held[1] == [TASK]
    server._plan(client, {"type": "reset", "task": "reach", "seed": 1})
    server._plan(client, {"type": "reset", "task": TASK, "seed": 2})  # both in the store now
    assert held[2] == [TASK] and held[3] == sorted([TASK, "reach"])
    server._plan(client, {"type": "infer", "observation": observation(2)})
    assert held[4] == []  # an infer only reads
    server.close()
