"""The LeRobot side of scripts/check_lerobot.py: runs in the scratch venv, with LeRobot's code.

Each check uses LeRobot's own functions (0.6.1 or 0.4.4) on the dataset ``wcd collect`` wrote into
``<work>/collect``, and then writes ``<work>/lerobot-video`` and ``<work>/lerobot-image`` with
LeRobot's writer for ``wcd train`` to read. The outcomes go to ``<work>/lerobot_results.json``.
"""

from __future__ import annotations

import importlib.machinery
import json
import shutil
import sys
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def install_torchvision_stand_in() -> None:
    """A ``torchvision`` module with only ``transforms.ToTensor``, what LeRobot's dataset
    modules use of it outside video decoding (PyPI's torchvision does not load beside this
    torch), and an empty ``transforms.functional``, which LeRobot's processor package imports
    (for image crops that no check here runs). Anything else LeRobot asks of it fails loudly."""
    import torch

    class ToTensor:
        """PIL image or uint8 HWC array -> float32 CHW tensor in [0, 1] (torchvision's rule)."""

        def __call__(self, pic: Any) -> torch.Tensor:
            arr = np.asarray(pic)
            if arr.ndim == 2:
                arr = arr[:, :, None]
            x = torch.from_numpy(np.array(arr)).permute(2, 0, 1)
            return x.float().div(255) if x.dtype == torch.uint8 else x.float()

    def module(name: str, package: bool) -> types.ModuleType:
        m = types.ModuleType(name)
        m.__spec__ = importlib.machinery.ModuleSpec(name, None, is_package=package)
        if package:
            m.__path__ = []
        sys.modules[name] = m
        return m

    tv = module("torchvision", True)
    transforms = module("torchvision.transforms", True)
    functional = module("torchvision.transforms.functional", False)
    transforms.ToTensor = ToTensor  # type: ignore[attr-defined]
    transforms.functional = functional  # type: ignore[attr-defined]
    tv.transforms = transforms  # type: ignore[attr-defined]
    tv.__version__ = "0+stand-in"  # type: ignore[attr-defined]


def _first_image_key(features: dict[str, Any]) -> str:
    return next(k for k, f in features.items() if f["dtype"] in ("image", "video"))


def inside_main(work: Path, run_check: Callable[..., None]) -> int:
    install_torchvision_stand_in()
    import torch
    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.dataset_tools import delete_episodes, split_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from wcd.data import DemoDataset

    src = work / "collect"
    results: list[tuple[str, bool, str]] = []
    base = LeRobotDataset("wcd/collect", root=src)
    fps = base.meta.fps
    cam = _first_image_key(base.meta.features)
    lengths = [int(n) for n in base.meta.episodes["length"]]

    def load() -> str:
        chunk = [i / fps for i in range(8)]
        ds = LeRobotDataset(
            "wcd/collect", root=src, delta_timestamps={"action": chunk, cam: [-1 / fps, 0.0]}
        )
        assert len(ds) == sum(lengths), (len(ds), lengths)
        item = ds[0]
        assert tuple(item["action"].shape) == (8, 4) and tuple(item[cam].shape) == (2, 3, 64, 64)
        assert item[f"{cam}_is_pad"].tolist() == [True, False]
        last = ds[lengths[0] - 1]  # the episode's last row: its real action, then padding
        assert last["action_is_pad"].tolist() == [False] + [True] * 7, last["action_is_pad"]
        assert float(last["action"][0].abs().sum()) > 0, "the last row's action is zero"
        assert bool(last["next.success"]), "the last row is not the success"
        batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=False)))
        assert tuple(batch["action"].shape) == (4, 8, 4)
        return f"{len(ds)} frames, {len(lengths)} episodes"

    def aggregate() -> str:
        out = work / "aggregated"
        shutil.rmtree(out, ignore_errors=True)
        aggregate_datasets(
            repo_ids=["wcd/a", "wcd/b"], aggr_repo_id="wcd/ab", roots=[src, src], aggr_root=out
        )
        ds = LeRobotDataset("wcd/ab", root=out)
        assert ds.meta.total_episodes == 2 * len(lengths) and len(ds) == 2 * sum(lengths)
        count = int(ds.meta.stats[cam]["count"][0])
        assert count == 2 * sum(lengths), f"image count {count}, frames {2 * sum(lengths)}"
        for key in ("q01", "q99"):
            assert np.allclose(ds.meta.stats["action"][key], base.meta.stats["action"][key])
        assert len(DemoDataset(out)) == 2 * len(lengths)
        return f"{ds.meta.total_episodes} episodes, image count {count} = frames"

    def delete() -> str:
        out = work / "deleted"
        shutil.rmtree(out, ignore_errors=True)
        ds = delete_episodes(base, [0], output_dir=out, repo_id="wcd/deleted")
        assert ds.meta.total_episodes == len(lengths) - 1 and len(ds) == sum(lengths[1:])
        reread = LeRobotDataset("wcd/deleted", root=out)
        assert reread[0]["episode_index"].item() == 0
        wcd_view = DemoDataset(out)
        assert len(wcd_view) == len(lengths) - 1
        ep = wcd_view.episode(0)
        assert ep.frames.shape[0] == lengths[1] and ep.length == lengths[1] - 1
        return f"{ds.meta.total_episodes} episodes left, reopened by LeRobot and by wcd"

    def split() -> str:
        out = work / "split"
        shutil.rmtree(out, ignore_errors=True)
        n = len(lengths)
        parts = split_dataset(base, {"train": list(range(n - 1)), "val": [n - 1]}, output_dir=out)
        assert parts["train"].meta.total_episodes == n - 1 and len(parts["val"]) == lengths[-1]
        val_stats = parts["val"].meta.stats["action"]
        assert "q01" in val_stats and "q99" in val_stats
        return f"train {n - 1} / val 1 episodes"

    def quantiles() -> str:
        from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature

        try:  # LeRobot 0.6
            from lerobot.processor import NormalizerProcessorStep, TransitionKey, create_transition
        except ImportError:  # 0.4
            from lerobot.processor.converters import create_transition
            from lerobot.processor.core import TransitionKey
            from lerobot.processor.normalize_processor import NormalizerProcessorStep

        features = {
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(4,)),
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(4,)),
        }
        modes = {FeatureType.STATE: NormalizationMode.QUANTILES,
                 FeatureType.ACTION: NormalizationMode.QUANTILES}  # fmt: skip
        step = NormalizerProcessorStep.from_lerobot_dataset(base, features, modes)
        loader = torch.utils.data.DataLoader(
            base, batch_size=32, shuffle=True, generator=torch.Generator().manual_seed(0)
        )
        batch = next(iter(loader))
        state, action = batch["observation.state"], batch["action"]
        out = step(create_transition(observation={"observation.state": state}, action=action))
        for key, x, y in (("action", action, out[TransitionKey.ACTION]),
                          ("observation.state", state,
                           out[TransitionKey.OBSERVATION]["observation.state"])):  # fmt: skip
            q01 = torch.as_tensor(base.meta.stats[key]["q01"], dtype=torch.float32)
            q99 = torch.as_tensor(base.meta.stats[key]["q99"], dtype=torch.float32)
            span = torch.where(q99 == q01, torch.tensor(step.eps), q99 - q01)
            assert bool((q01 <= q99).all()), (key, q01, q99)
            want = 2 * (x - q01) / span - 1
            assert torch.isfinite(y).all() and torch.allclose(y, want, atol=1e-4), key
        assert bool((base.meta.stats["action"]["q01"] < base.meta.stats["action"]["q99"]).all())
        return f"a DataLoader batch of {len(action)}: state and action scaled by q01/q99"

    def episode_stats() -> str:
        import pandas as pd
        from lerobot.datasets.compute_stats import compute_episode_stats

        episodes = pd.read_parquet(src / "meta/episodes/chunk-000/file-000.parquet")
        ours = episodes.iloc[0]
        n = lengths[0]
        rows = base.hf_dataset.with_format("numpy")[:n]
        feats = {k: base.meta.features[k] for k in ("observation.state", "action")}
        theirs = compute_episode_stats({k: np.asarray(rows[k]) for k in feats}, feats)
        worst = 0.0
        for key in feats:
            span = float(np.max(theirs[key]["max"] - theirs[key]["min"])) or 1.0
            for stat in ("min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99"):
                mine = np.asarray(ours[f"stats/{key}/{stat}"], dtype=np.float64)
                err = float(np.max(np.abs(mine - theirs[key][stat]))) / span
                worst = max(worst, err)
                # LeRobot's quantiles come from a 5000-bin histogram: equal to a bin or so
                assert err < 2e-3, f"{key} {stat}: ours {mine}, LeRobot's {theirs[key][stat]}"
            assert int(np.asarray(ours[f"stats/{key}/count"])[0]) == n
        image_count = int(np.asarray(ours[f"stats/{cam}/count"])[0])
        assert image_count == n, f"image count {image_count} for {n} frames"
        return f"episode 0 agrees with compute_episode_stats (worst {worst:.1e} of the range)"

    def rewrite_info() -> str:
        try:  # LeRobot 0.6: info is a typed DatasetInfo
            from lerobot.datasets.dataset_metadata import CODEBASE_VERSION
            from lerobot.datasets.feature_utils import create_empty_dataset_info
            from lerobot.datasets.io_utils import write_info
        except ImportError:  # 0.4: a dict
            from lerobot.datasets.lerobot_dataset import CODEBASE_VERSION
            from lerobot.datasets.utils import create_empty_dataset_info, write_info

        out = work / "rewritten"
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(src, out)
        old = json.loads((out / "meta" / "info.json").read_text())
        info = create_empty_dataset_info(
            CODEBASE_VERSION, old["fps"], old["features"], False, old["robot_type"]
        )  # LeRobot's template: only the keys LeRobot knows
        for key in ("total_episodes", "total_frames", "total_tasks", "splits"):
            if isinstance(info, dict):
                info[key] = old[key]
            else:
                setattr(info, key, old[key])
        write_info(info, out)
        assert len(LeRobotDataset("wcd/rewritten", root=out)) == sum(lengths)
        a, b = DemoDataset(src), DemoDataset(out)
        assert b.camera == a.camera and b.tasks == a.tasks
        ea, eb = a.episode(1), b.episode(1)
        assert np.array_equal(ea.frames, eb.frames) and ea.seed == eb.seed
        return f"camera {b.camera!r} and tasks {b.tasks} kept; LeRobot reopens it too"

    def writer(video: bool) -> str:
        name = "lerobot-video" if video else "lerobot-image"
        out = work / name
        shutil.rmtree(out, ignore_errors=True)
        demos = DemoDataset(src)
        if video:
            cam_key, state_key, action_key, size = (
                "observation.images.front",
                "observation.state",
                "action",
                64,
            )
        else:
            cam_key, state_key, action_key, size = (
                "observation.images.wrist",
                "observation.joints",
                "action.delta",
                48,
            )
        features = {
            cam_key: {"dtype": "video" if video else "image", "shape": (size, size, 3),
                      "names": ["height", "width", "channels"]},
            state_key: {"dtype": "float32", "shape": (4,), "names": None},
            action_key: {"dtype": "float32", "shape": (4,), "names": None},
        }  # fmt: skip
        ds = LeRobotDataset.create(
            f"wcd/{name}", fps=int(fps), features=features, root=out, use_videos=video
        )
        from PIL import Image

        for i in range(3):
            ep = demos.episode(i % len(demos))
            for t in range(ep.length):
                frame = ep.frames[t]
                if size != frame.shape[0]:
                    frame = np.asarray(Image.fromarray(frame).resize((size, size)))
                ds.add_frame({cam_key: frame, state_key: ep.states[t], action_key: ep.actions[t],
                              "task": ep.instruction})  # fmt: skip
            ds.save_episode()
        ds.finalize()
        info = json.loads((out / "meta" / "info.json").read_text())
        assert info["features"][cam_key]["dtype"] == ("video" if video else "image")
        if video:
            assert list(out.glob("videos/*/chunk-*/file-*.mp4")), "no video file"
        read = DemoDataset(out, config=_config(cam_key, state_key, action_key))
        assert len(read) == 3
        got, want = read.episode(1), demos.episode(1)
        assert got.frames.shape == (want.length, size, size, 3)
        note = ""
        if video:
            import av

            # every frame of the file, in order: episode 1 must be its own slice of them
            (path,) = out.glob("videos/*/chunk-000/file-000.mp4")
            with av.open(str(path)) as container:
                every = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
            first = demos.episode(0).length
            assert np.array_equal(got.frames, np.stack(every[first : first + want.length]))
            err = np.abs(got.frames.astype(float) - want.frames[: want.length]).mean()
            assert err < 20.0, f"decoded frames {err:.1f}/255 from the source frames"
            note = f", wcd's frames are the file's frames {first}..{first + want.length - 1}"
            note += f" ({err:.1f}/255 from the source: AV1 is lossy)"
        codec = info["features"][cam_key].get("info", {}).get("video.codec", "image")
        return f"3 episodes, {codec}{note}"

    for name, fn in (
        ("LeRobotDataset load + delta_timestamps + DataLoader", load),
        ("aggregate_datasets", aggregate),
        ("delete_episodes", delete),
        ("split_dataset", split),
        ("QUANTILES normalization on our stats", quantiles),
        ("per-episode stats equal LeRobot's compute_episode_stats", episode_stats),
        ("info.json rebuilt from LeRobot's template: wcd reopens", rewrite_info),
        ("LeRobot writer: video dataset", lambda: writer(True)),
        ("LeRobot writer: image dataset", lambda: writer(False)),
    ):
        run_check(results, name, fn)
    (work / "lerobot_results.json").write_text(json.dumps(results))
    return 0 if all(ok for _, ok, _ in results) else 1


def _config(image_key: str, state_key: str, action_key: str) -> Any:
    from wcd.data import DataConfig

    return DataConfig(image_key=image_key, state_key=state_key, action_key=action_key)
