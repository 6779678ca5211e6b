"""Does the TinyWAM autoencoder keep the objects a task is about?

Trains the autoencoder stage alone on a `wcd collect` dataset (or loads a checkpoint), then
encodes and decodes fresh Meta-World frames and measures the reconstruction error where it
matters: in a 5x5 pixel window around the task's object and its goal, found by projecting the
simulator's object and goal positions into the camera. The whole-frame error is printed beside
it. A plain MSE autoencoder can score a low whole-frame error while erasing a puck.

    python benchmarks/autoencoder_detail.py --data data/mt10 --steps 600 --detail 0
    python benchmarks/autoencoder_detail.py --data data/mt10 --steps 600 --detail 8
    python benchmarks/autoencoder_detail.py --checkpoint mt10   (or a run folder)

Each run prints `object_mse`, `goal_mse` and `frame_mse` per scene (mean over tasks and
seeds, [-1, 1] pixel units) and writes a picture (frame | reconstruction) with --picture.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace

import numpy as np
import torch

from wcd.data import DemoDataset
from wcd.envs import EnvConfig, MetaWorldEnv
from wcd.envs.tasks import MT10
from wcd.wam.tiny import load_model
from wcd.wam.tiny.batches import load_demos
from wcd.wam.tiny.model import TinyWAMConfig, TinyWAMNet
from wcd.wam.tiny.train import train
from wcd.wam.tiny.train_config import TrainConfig

# Meta-World v3's observation: hand xyz, gripper, object xyz at 4:7, ..., goal xyz at 36:39
OBJECT, GOAL = slice(4, 7), slice(36, 39)


def window_mse(err: np.ndarray, point: tuple[float, float], half: int = 2) -> float:
    """Mean of err [H, W] in the (2 half + 1)^2 window around pixel (column, row) `point`."""
    h, w = err.shape
    c, r = int(point[0]), int(point[1])
    win = err[max(r - half, 0) : min(r + half + 1, h), max(c - half, 0) : min(c + half + 1, w)]
    return float(win.mean()) if win.size else float("nan")


def frames_and_points(camera: str, seeds: int) -> list[tuple[str, str, np.ndarray, tuple, tuple]]:
    """(task, scene, frame uint8 [64, 64, 3], object pixel, goal pixel) of fresh episodes."""
    out = []
    for task in MT10:
        env = MetaWorldEnv(task, camera=camera)
        for scene in ("easy", "hard"):
            for seed in range(100000, 100000 + seeds):
                obs, _ = env.reset(seed=seed, options={"scene": scene})
                # the simulator positions of the object and goal: privileged, for measuring only
                priv = env._privileged
                renderer = env._renderer
                assert renderer is not None
                obj = renderer.project(env.data, priv[OBJECT])
                goal = renderer.project(env.data, priv[GOAL])
                out.append((task, scene, obs["image"], obj, goal))
        env.close()
    return out


def measure(net: TinyWAMNet, samples: list) -> dict[str, dict[str, float]]:
    """Per scene: mean object-window, goal-window and whole-frame squared error."""
    frames = torch.from_numpy(np.stack([s[2] for s in samples]))
    x = frames.permute(0, 3, 1, 2).float() / 127.5 - 1.0
    with torch.no_grad():
        rec = net.decoder(net.encoder(x)).clamp(-1, 1)
    err = (rec - x).square().mean(1).numpy()  # [N, H, W]
    res: dict[str, dict[str, list[float]]] = {}
    for (_, scene, _, obj, goal), e in zip(samples, err, strict=True):
        r = res.setdefault(scene, {"object_mse": [], "goal_mse": [], "frame_mse": []})
        r["object_mse"].append(window_mse(e, obj))
        r["goal_mse"].append(window_mse(e, goal))
        r["frame_mse"].append(float(e.mean()))
    return {s: {k: float(np.nanmean(v)) for k, v in r.items()} for s, r in res.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="a wcd collect dataset to train the autoencoder on")
    ap.add_argument("--checkpoint", help="measure this checkpoint's autoencoder instead")
    ap.add_argument("--steps", type=int, default=600, help="autoencoder steps")
    ap.add_argument("--detail", type=float, default=0.0, help="TrainConfig.ae_detail")
    ap.add_argument("--latent-channels", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=3, help="episodes per task and scene")
    ap.add_argument(
        "--camera", help="camera of the fresh frames (default: the checkpoint's or dataset's)"
    )
    ap.add_argument("--picture", help="write frame | reconstruction of the first seed here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    if args.checkpoint:
        wam = load_model(args.checkpoint)
        net, camera = wam.net, wam.camera
    else:
        dataset = DemoDataset(args.data)
        camera = dataset.camera
        demos = load_demos(dataset)
        cfg = replace(TrainConfig(), ae_steps=args.steps, ae_detail=args.detail)
        model_cfg = TinyWAMConfig(tasks=demos.tasks, latent_channels=args.latent_channels)
        with tempfile.TemporaryDirectory() as tmp:
            net = train(demos, cfg, tmp, model_cfg, progress=False, stop_after=args.steps)
    net.eval()
    samples = frames_and_points(args.camera or camera or EnvConfig().camera, args.seeds)
    for scene, r in measure(net, samples).items():
        print(scene, " ".join(f"{k} {v:.4f}" for k, v in r.items()))
    print(f"seconds {time.perf_counter() - t0:.0f}")
    if args.picture:
        from PIL import Image

        first = [s for s in samples if s[0] in ("pick-place", "push", "peg-insert-side")][::3]
        x = torch.from_numpy(np.stack([s[2] for s in first])).permute(0, 3, 1, 2).float()
        with torch.no_grad():
            rec = net.decoder(net.encoder(x / 127.5 - 1)).clamp(-1, 1)
        rec_u8 = ((rec + 1) * 127.5).round().byte().permute(0, 2, 3, 1).numpy()
        rows = [np.concatenate([s[2], r], 1) for s, r in zip(first, rec_u8, strict=True)]
        img = np.concatenate(rows, 0)
        Image.fromarray(img).resize((img.shape[1] * 3, img.shape[0] * 3)).save(args.picture)


if __name__ == "__main__":
    main()
