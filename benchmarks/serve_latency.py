"""Policy-server latency and throughput against the in-process planner, N = 1 and N = 8, one run.

    python benchmarks/serve_latency.py [--checkpoint DIR] [--episodes 4] [--steps 8] [--threads 1]

The server runs in its own process (`wcd.serve.PolicyServer` over the built-in WAM, selector wcd)
and the client in this one, over loopback. Both sides replay the same recorded Meta-World frames
(the initial frame and, per decision step, the K key frames of a chunk of random actions), so the
planner does the same work in process and behind the socket and no simulator time is counted.

Per N it prints, over `episodes` x `steps` decision steps after one warm-up episode:
infer (decision) and feedback (audit + predictor update) latency, p50 and p99 in ms, client-side
round trip for the server and call time for the in-process planner; requests per second (infer
and feedback requests over their total time); the server's own compute (`server_timing`); and
the socket's overhead as server / in-process ratios, and the socket's own share of each infer
(client round trip minus the server's compute for it).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import socket
import time
import urllib.request

import numpy as np
import torch


def load_wam(checkpoint: str | None, task: str):
    """The built-in WAM; without a shipped checkpoint, the reference architecture with seeded
    random weights (the same compute per step)."""
    from wcd.wam.tiny import REFERENCE_DIR, TinyWAM, TinyWAMConfig, TinyWAMNet, load_model

    if checkpoint is not None or (REFERENCE_DIR / "model.safetensors").exists():
        return load_model(checkpoint)
    torch.manual_seed(0)
    return TinyWAM(TinyWAMNet(TinyWAMConfig(tasks=(task,))).eval(), name="tiny-wam:random-init")


def serve(port: int, n: int, checkpoint: str | None, task: str, threads: int) -> None:
    """Child process: a policy server until terminated."""
    import asyncio

    from wcd.planner import PlannerConfig
    from wcd.serve.server import PolicyServer, ServerConfig

    torch.set_num_threads(threads)
    server = PolicyServer(
        load_wam(checkpoint, task), ServerConfig(port=port), PlannerConfig(n_candidates=n, seed=0)
    )
    asyncio.run(server.serve_forever())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def record(task: str, episodes: int, steps: int, stride: int, k: int) -> list[dict]:
    """Frames of `episodes` episodes: the first frame, then per step the key frames of a chunk."""
    from wcd.envs import MetaWorldEnv

    env = MetaWorldEnv(task)
    rng = np.random.default_rng(0)
    out = []
    for e in range(episodes):
        obs, _ = env.reset(seed=e)
        chunks = []
        for _ in range(steps):
            actions = rng.uniform(-1, 1, (stride * k, 4)).astype(np.float32)
            chunk = env.step_chunk(actions)
            if chunk.n < stride * k:
                break
            idx = [stride * (i + 1) - 1 for i in range(k)]
            chunks.append((chunk.frames[idx], chunk.states[idx], actions))
        out.append({"seed": e, "image": obs["image"], "state": obs["state"], "chunks": chunks})
    env.close()
    return out


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


def in_process(wam, n: int, task: str, data: list[dict]) -> dict:
    from wcd.planner import Planner, PlannerConfig
    from wcd.wam.protocol import Observation

    planner = Planner(wam, PlannerConfig(n_candidates=n, seed=0))
    infer, feedback, wall = [], [], 0.0
    for e, ep in enumerate(data):
        planner.reset(task, seed=ep["seed"])
        obs = Observation(frames=ep["image"][None], state=ep["state"][None])
        for m, (frames, states, actions) in enumerate(ep["chunks"]):
            t0 = time.perf_counter()
            planner.act(obs if m == 0 else None)
            t1 = time.perf_counter()
            planner.observe(Observation(frames=frames, state=states), actions)
            t2 = time.perf_counter()
            if e > 0:  # the first episode warms up
                infer.append((t1 - t0) * 1000)
                feedback.append((t2 - t1) * 1000)
                wall += t2 - t0
    return {"infer": infer, "feedback": feedback, "rps": 2 * len(infer) / wall}


def remote(port: int, task: str, data: list[dict]) -> dict:
    from wcd.serve.client import PolicyClient

    infer, feedback, server_ms, wall = [], [], [], 0.0
    with PolicyClient(port=port, connect_timeout=120) as client:
        for e, ep in enumerate(data):
            client.reset(task, seed=ep["seed"])
            for m, (frames, states, actions) in enumerate(ep["chunks"]):
                t0 = time.perf_counter()
                if m == 0:
                    client.infer(ep["image"], ep["state"])
                else:
                    client.infer()
                t1 = time.perf_counter()
                s_infer = client.last_timing["infer_ms"]
                client.feedback(frames, states, actions)
                t2 = time.perf_counter()
                if e > 0:
                    infer.append((t1 - t0) * 1000)
                    feedback.append((t2 - t1) * 1000)
                    server_ms.append(s_infer)
                    wall += t2 - t0
    return {"infer": infer, "feedback": feedback, "rps": 2 * len(infer) / wall, "server": server_ms}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--task", default="drawer-close")
    parser.add_argument("--episodes", type=int, default=4, help="measured episodes (+1 warm-up)")
    parser.add_argument("--steps", type=int, default=8, help="decision steps per episode")
    parser.add_argument("--threads", type=int, default=1, help="torch threads on each side")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    wam = load_wam(args.checkpoint, args.task)
    spec = wam.spec
    k = spec.frames_per_chunk
    data = record(args.task, args.episodes + 1, args.steps, spec.chunk_length // k, k)
    steps = sum(len(ep["chunks"]) for ep in data[1:])
    print(
        f"{spec.name}, selector wcd, {args.threads} torch thread(s) per side, "
        f"{steps} measured decision steps (infer + feedback) per N, loopback"
    )
    header = (
        f"{'N':>2} {'where':<10} {'infer p50':>9} {'p99':>7} {'feedback p50':>12} {'p99':>7} "
        f"{'req/s':>7} {'server compute p50':>18}"
    )
    print(header)
    ratios = []
    ctx = mp.get_context("spawn")
    for n in (1, 8):
        local = in_process(wam, n, args.task, data)
        port = free_port()
        proc = ctx.Process(
            target=serve, args=(port, n, args.checkpoint, args.task, args.threads), daemon=True
        )
        proc.start()
        try:
            deadline = time.time() + 120
            while True:
                try:
                    urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2)
                    break
                except OSError:
                    if time.time() > deadline:
                        raise
                    time.sleep(0.2)
            far = remote(port, args.task, data)
        finally:
            proc.terminate()
            proc.join(timeout=10)
        for name, r in (("in-process", local), ("server", far)):
            compute = f"{pct(r['server'], 50):>18.2f}" if "server" in r else f"{'':>18}"
            print(
                f"{n:>2} {name:<10} {pct(r['infer'], 50):>9.2f} {pct(r['infer'], 99):>7.2f} "
                f"{pct(r['feedback'], 50):>12.2f} {pct(r['feedback'], 99):>7.2f} "
                f"{r['rps']:>7.1f} {compute}"
            )
        overhead = [a - b for a, b in zip(far["infer"], far["server"], strict=True)]
        print(
            f"{n:>2} socket share of an infer (round trip - server compute): "
            f"p50 {pct(overhead, 50):.2f} ms, p99 {pct(overhead, 99):.2f} ms"
        )
        ratios.append(
            (
                n,
                pct(far["infer"], 50) / pct(local["infer"], 50),
                pct(far["feedback"], 50) / pct(local["feedback"], 50),
                local["rps"] / far["rps"],
            )
        )
    print("socket overhead (server / in-process):")
    for n, ri, rf, rt in ratios:
        print(f"  N = {n}: infer p50 x{ri:.3f}, feedback p50 x{rf:.3f}, time per request x{rt:.3f}")


if __name__ == "__main__":
    main()
