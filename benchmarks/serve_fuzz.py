"""A bounded fuzz run of the policy server: malformed messages between valid episode steps.

    python benchmarks/serve_fuzz.py [--messages 2000] [--seed 0]

One server over a small seeded TinyWAM (what is fuzzed is the protocol, not the model), one
connection. Between the valid requests of a running episode it sends, in a seeded random mix:
random bytes; valid messages with bytes flipped, dropped, inserted or cut; valid msgpack of the
wrong shape (random types, unknown types and fields, out-of-order requests); arrays with wrong
dtypes, shapes, byte counts, NaN and inf, refused dtypes; text frames; oversized payloads.

Counted: messages sent, error replies by code, crashes (an ``internal_error`` reply, a dropped
connection, a reply that is not a map, or a server that stops answering). An oversized payload is
answered by closing the connection with code 1009 (the server never buffers more than
``max_message_bytes``); that is counted as its refusal, and the run goes on over a new connection. The run ends by
checking that the task's replay buffer holds exactly one row per accepted feedback. Exit status 1 when anything crashed or the state does not add up.
"""

from __future__ import annotations

import argparse
import collections
import random
import sys
import time

import msgpack
import numpy as np
import torch
from websockets.exceptions import ConnectionClosed

from wcd.testing.fuzz import mutate
from wcd.testing.tiny import random_tiny_wam

TASK = "drawer-close"


def random_value(rng: random.Random, depth: int = 0):
    kinds = ["int", "float", "str", "bytes", "none", "bool", "list", "map", "array", "nan"]
    kind = rng.choice(kinds if depth < 3 else kinds[:6])
    if kind == "int":
        return rng.choice([0, -1, 1, 2**63 - 1, -(2**63), rng.randint(-1000, 1000)])
    if kind == "float":
        return rng.choice([0.0, 1e308, -1e-308, rng.uniform(-5, 5)])
    if kind == "str":
        return rng.choice(["", "reset", "infer", "feedback", "x" * rng.randint(1, 50), "\u2603"])
    if kind == "bytes":
        return bytes(rng.randrange(256) for _ in range(rng.randint(0, 40)))
    if kind == "none":
        return None
    if kind == "bool":
        return rng.random() < 0.5
    if kind == "list":
        return [random_value(rng, depth + 1) for _ in range(rng.randint(0, 4))]
    if kind == "map":
        keys = [
            "type",
            "task",
            "seed",
            "observation",
            "image",
            "state",
            "obs",
            "reset",
            "compute_kv_cache",
            "executed_actions",
            "prompt",
            "return_latents",
            "zz",
        ]
        return {rng.choice(keys): random_value(rng, depth + 1) for _ in range(rng.randint(0, 4))}
    if kind == "nan":
        return np.full(rng.randint(1, 8), np.nan, np.float32)
    shape = tuple(rng.randint(0, 5) for _ in range(rng.randint(0, 4)))
    dtype = rng.choice([np.uint8, np.float32, np.float64, np.int16, np.bool_])
    return np.zeros(shape, dtype=dtype)


def bad_array_map(rng: random.Random) -> bytes:
    """A raw array map with a wrong byte count, a refused dtype or a strange shape."""
    dtype = rng.choice(["<f4", "|u1", "|O", "|V4", "<c8", "not-a-dtype", "<U3", 5])
    shape = rng.choice([[2, 2], [-1], [10**12], ["a"], [], [1] * 20, "3"])
    data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 32)))
    arr = {b"__ndarray__": True, b"data": data, b"dtype": dtype, b"shape": shape}
    if rng.random() < 0.3:
        arr = {b"__npgeneric__": True, b"data": rng.choice([1, "x", None]), b"dtype": dtype}
    msg = {"type": "infer", "observation": {"image": arr}}
    return msgpack.packb(msg, use_bin_type=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)

    from wcd.base.keyframes import key_frame_indices
    from wcd.envs import MetaWorldEnv
    from wcd.planner import PlannerConfig
    from wcd.serve import BackgroundServer, PolicyClient, ServerConfig, packb

    rng = random.Random(args.seed)
    env = MetaWorldEnv(TASK)
    obs, _ = env.reset(seed=args.seed)
    frame, state = obs["image"], obs["state"]
    valid = [
        packb({"type": "infer", "observation": {"image": frame, "state": state}}),
        packb({"type": "feedback", "observation": {"image": np.stack([frame, frame])}}),
        packb({"reset": True, "prompt": TASK}),
        packb(
            {
                "obs": [{"image": frame}],
                "compute_kv_cache": True,
                "state": np.zeros((4, 2, 4), np.float32),
            }
        ),
        packb({"type": "status"}),
    ]
    codes: collections.Counter[str] = collections.Counter()
    crashes, sent, feedbacks = 0, 0, 0
    cfg = ServerConfig(port=0, max_message_bytes=256 * 1024)
    t0 = time.perf_counter()
    with BackgroundServer(
        random_tiny_wam((TASK,), name="tiny-wam:fuzz", video_steps=3, action_steps=3),
        cfg,
        PlannerConfig(n_candidates=2, seed=0),
    ) as srv:
        client = PolicyClient(port=srv.port)
        client.reset(TASK, seed=args.seed)
        pending = client.infer(frame, state)
        steps = 0
        while sent < args.messages:
            op = rng.random()
            if op < 0.25:
                data: bytes | str = bytes(rng.randrange(256) for _ in range(rng.randint(0, 64)))
            elif op < 0.5:
                data = mutate(rng.choice(valid), rng, max_edits=6)
            elif op < 0.7:
                value = random_value(rng)
                if rng.random() < 0.7:  # mostly maps: they reach the message dispatch
                    value = {
                        "type": rng.choice(["reset", "infer", "feedback", "status", "x"]),
                        **(value if isinstance(value, dict) else {"v": value}),
                    }
                data = packb(value)
            elif op < 0.85:
                data = bad_array_map(rng)
            elif op < 0.9:
                data = "a text frame"
            elif op < 0.93:
                data = packb({"type": "infer", "blob": b"\0" * rng.randint(300_000, 600_000)})
            else:
                data = rng.choice(valid[:2] + valid[3:])  # valid bytes at the wrong moment
            sent += 1
            try:
                reply = client.send_raw(data)
            except ConnectionClosed as exc:
                too_big = len(data) > cfg.max_message_bytes
                if too_big and exc.rcvd is not None and exc.rcvd.code == 1009:
                    codes["closed 1009 (message too big)"] += 1
                else:
                    crashes += 1
                client = PolicyClient(port=srv.port)
                client.reset(TASK, seed=args.seed)
                pending = client.infer(frame, state)
                continue
            if not isinstance(reply, dict):
                crashes += 1
                continue
            err = reply.get("error")
            if err is not None:
                codes[err["code"]] += 1
                crashes += err["code"] == "internal_error"
            elif "record" in reply:
                feedbacks += 1  # a fuzzed message that happened to be a valid feedback
            # keep an episode going between the fuzz: execute and feed back the pending chunk
            if rng.random() < 0.05:
                status = client.status()
                if status["pending"]:
                    chunk = env.step_chunk(pending["actions"])
                    idx = key_frame_indices(chunk.n, 4, 2)
                    client.feedback(
                        chunk.frames[idx], chunk.states[idx], pending["actions"][: chunk.n]
                    )
                    feedbacks += 1
                    steps += chunk.n
                    if chunk.done:
                        obs, _ = env.reset(seed=args.seed)
                        client.reset(TASK, seed=args.seed)
                        pending = client.infer(obs["image"], obs["state"])
                    else:
                        pending = client.infer()
        final = client.status(TASK)
        client.close()
        server_crashes = srv.server.crashes
    seconds = time.perf_counter() - t0
    accepted = sent - sum(codes.values())
    print(f"sent {sent} fuzzed messages in {seconds:.1f} s over one connection")
    print(
        f"error replies: {sum(codes.values())} ({', '.join(f'{k} {v}' for k, v in sorted(codes.items()))})"
    )
    print(f"accepted as valid requests: {accepted}")
    print(
        f"crashes: {crashes + server_crashes} (internal errors, dropped connections, non-map replies)"
    )
    intact = final["buffer"] == feedbacks
    print(
        f"task state: buffer {final['buffer']} rows for {feedbacks} accepted feedbacks "
        f"({'intact' if intact else 'MISMATCH'}), predictor updates {final['updates']}"
    )
    env.close()
    return 1 if crashes + server_crashes or not intact else 0


if __name__ == "__main__":
    sys.exit(main())
