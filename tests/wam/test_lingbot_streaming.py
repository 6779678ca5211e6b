"""The LingBot-VA adapter against LingBot-VA's own inference loop, chunk after chunk.

LingBot-VA's server (`wan_va/wan_va_server.py`, `VA_Server`) runs here as it is: its `_reset`,
`_infer` and `_compute_kv_cache` with its streaming VAE wrapper, its FlowMatchScheduler and the
transformer's own in-place KV cache, fed the messages of its RoboTwin client. Only what it
would load from a checkpoint or a GPU is replaced: the same tiny random transformer and Wan VAE
the adapter tests build, a stand-in text encoder, and the CPU. The adapter is driven the way the
planner drives it: encode the real frames once (`encode_observation`), sample, commit.

Needs LingBot-VA's source at $WCD_LINGBOT_SRC and the `lingbot` extra (see test_lingbot.py).
"""

from __future__ import annotations

import contextlib
import importlib.util
import sys
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from wcd.wam.lingbot import lingbot_source
from wcd.wam.protocol import StreamingEncoder, encode_observation

needs_lingbot = pytest.mark.skipif(
    lingbot_source() is None, reason="LingBot-VA's source is absent (set WCD_LINGBOT_SRC)"
)

TASK = "stack the blocks"
CHANNELS = 48  # LingBot-VA's `_infer` draws its video noise with 48 channels, the Wan2.2 VAE's


def test_a_stateless_backbone_encodes_as_before_and_keeps_its_cache() -> None:
    from wcd.testing import GaussianFlowWAM

    wam = GaussianFlowWAM(mu=torch.zeros(1, 4), std=torch.ones(1, 4), frames=2)
    assert not isinstance(wam, StreamingEncoder)
    cache = wam.reset("task")
    frames = torch.randn(2, *wam.spec.frame_shape)
    latents, same = encode_observation(wam, cache, frames)
    assert same is cache
    torch.testing.assert_close(latents, wam.encode(frames))


# ------------------------------------------------------------------------------ LingBot-VA's server


@contextlib.contextmanager
def _modules(extra: dict[str, types.ModuleType]) -> Iterator[None]:
    """Put modules into sys.modules for an import; restore sys.modules and sys.path after."""
    saved = {name: sys.modules.get(name) for name in extra}
    path = list(sys.path)
    sys.modules.update(extra)
    try:
        yield
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module
        sys.path[:] = path


def _module(name: str, **attrs: Any) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__dict__.update(attrs)
    return module


def _exec(name: str, path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def lingbot_server_module(lb) -> types.ModuleType:
    """wan_va/wan_va_server.py, imported with its checkpoint, distributed and text-encoder
    dependencies replaced by stand-ins (it imports them by top-level names, `sys.path`-style):
    its streaming VAE wrapper, scheduler and helpers are LingBot-VA's own files."""
    root = lb.source / "wan_va"
    # modules/utils.py: the streaming VAE wrapper; its transformers import only names the
    # UMT5 loaders, which are not used here
    package = _module("wcd_lingbot_va_modules", __path__=[str(root / "modules")])
    with _modules(
        {
            "wcd_lingbot_va_modules": package,
            "wcd_lingbot_va_modules.model": lb.model,
            "transformers": _module("transformers", T5TokenizerFast=None, UMT5EncoderModel=None),
        }
    ):
        modules_utils = _exec("wcd_lingbot_va_modules.utils", root / "modules" / "utils.py")
    logging = _exec("wcd_lingbot_va_logging", root / "utils" / "logging.py")
    scheduler = _exec("wcd_lingbot_va_scheduler", root / "utils" / "scheduler.py")
    utils = _module(
        "utils",
        FlowMatchScheduler=scheduler.FlowMatchScheduler,
        data_seq_to_patch=lb.data_seq_to_patch,
        get_mesh_id=lb.get_mesh_id,
        init_logger=logging.init_logger,
        logger=logging.logger,
        run_async_server_mode=None,
        save_async=lambda obj, path: None,  # its debug dumps of every chunk
    )
    stand_ins = {
        "configs": _module("configs", VA_CONFIGS={}),
        "distributed": _module("distributed"),
        "distributed.fsdp": _module("distributed.fsdp", shard_model=lambda model, **kw: model),
        "distributed.util": _module(
            "distributed.util", _configure_model=None, init_distributed=None
        ),
        "modules": _module("modules", utils=modules_utils),
        "modules.utils": modules_utils,
        "utils": utils,
        # only `prompt_clean`, for the UMT5 prompt encoding that the stand-in text encoder skips
        "diffusers.pipelines.wan.pipeline_wan": _module(
            "diffusers.pipelines.wan.pipeline_wan", prompt_clean=lambda text: text
        ),
    }
    with _modules(stand_ins):
        return _exec("wcd_lingbot_va_server", root / "wan_va_server.py")


def lingbot_server(wam, job_config: types.SimpleNamespace, text_encoder):
    """LingBot-VA's `VA_Server`, constructed by its own __init__ around the adapter's
    transformer and VAE, on the CPU."""
    srv = lingbot_server_module(wam.lb)
    srv.load_vae = lambda path, torch_dtype, torch_device: wam.vae
    srv.load_transformer = lambda path, torch_dtype, torch_device: wam.transformer
    srv.load_tokenizer = lambda path: None
    srv.load_text_encoder = lambda path, torch_dtype, torch_device: None
    srv._configure_model = lambda model, shard_fn, param_dtype, device: model  # no FSDP
    server = srv.VA_Server(job_config)
    server.device = torch.device("cpu")

    def encode_prompt(prompt, do_classifier_free_guidance=True, **kwargs):
        negative = text_encoder("")[None] if do_classifier_free_guidance else None
        return text_encoder(prompt)[None], negative

    server.encode_prompt = encode_prompt
    return server


def job_config(wam, save_root: str) -> types.SimpleNamespace:
    """LingBot-VA's job config (va_robotwin_cfg's fields) for the adapter's configuration."""
    cfg = wam.config
    action_dim = wam.model_action_dim
    used = list(cfg.action_channels)
    inverse = [len(used)] * action_dim
    for i, j in enumerate(used):
        inverse[j] = i
    return types.SimpleNamespace(
        wan22_pretrained_model_name_or_path="unused",
        save_root=save_root,
        param_dtype=torch.float32,
        local_rank=0,
        patch_size=(1, 2, 2),
        env_type="robotwin_tshape" if cfg.layout == "robotwin_tshape" else "franka",
        obs_cam_keys=list(cfg.cameras),
        height=cfg.height,
        width=cfg.width,
        attn_window=cfg.attn_window,
        frame_chunk_size=cfg.frames,
        action_dim=action_dim,
        action_per_frame=cfg.action_per_frame,
        guidance_scale=cfg.guidance_scale,
        action_guidance_scale=cfg.action_guidance_scale,
        num_inference_steps=cfg.video_steps,
        action_num_inference_steps=cfg.action_steps,
        video_exec_step=-1,
        snr_shift=cfg.video_shift,
        action_snr_shift=cfg.action_shift,
        used_action_channel_ids=used,
        inverse_used_action_channel_ids=inverse,
        action_norm_method="quantiles",
        norm_stat={"q01": list(cfg.action_q01), "q99": list(cfg.action_q99)},
    )


# ------------------------------------------------------------------------------ the equivalence

CHUNKS = 3
TOL = {"rtol": 1e-5, "atol": 1e-5}
"""Both flows run float32 on the CPU and differ by rounding only (float64 vs float32 sigmas,
the adapter's log-sum-exp attention vs SDPA over the cache slots): at most about 2e-6 over the
3 chunks, on latents of magnitude up to 5. The VAE runs the same operations on both sides, so the
committed latents are compared exactly."""

LAYOUTS = {
    "width": {
        "height": 32,
        "width": 32,
        "cameras": ("observation.images.cam_high", "observation.images.cam_left_wrist"),
        "layout": "width",
    },
    "robotwin_tshape": {
        "height": 64,
        "width": 64,
        "cameras": (
            "observation.images.cam_high",
            "observation.images.cam_left_wrist",
            "observation.images.cam_right_wrist",
        ),
        "layout": "robotwin_tshape",
    },
}


@pytest.fixture
def one_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@needs_lingbot
@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_three_chunks_equal_lingbot_vas_own_inference_loop(layout, tmp_path, one_thread) -> None:
    """Same noise, same real frames: over 3 chunks the adapter's imagined latents, decoded
    actions, committed latents and committed actions equal those of LingBot-VA's loop."""
    from tests.wam.test_lingbot import build, text_encoder
    from wcd.wam.sampling import propose

    q01 = tuple(-0.5 - 0.1 * i for i in range(6))
    q99 = tuple(0.5 + 0.2 * i for i in range(6))
    wam = build(
        seed=9,
        channels=CHANNELS,
        video_steps=4,
        action_steps=4,
        action_q01=q01,
        action_q99=q99,
        **LAYOUTS[layout],
    )
    cfg = wam.config
    f, per, a = cfg.frames, cfg.action_per_frame, len(cfg.action_channels)
    h, w = cfg.latent_size
    server = lingbot_server(wam, job_config(wam, str(tmp_path)), text_encoder)
    committed: list[tuple[torch.Tensor, torch.Tensor]] = []
    prepare = server._prepare_latent_input

    def record_commit(latents, actions, *args, **kwargs):
        if latents is not None and actions is not None:  # only `_compute_kv_cache` passes both
            committed.append((latents.clone(), actions.clone()))
        return prepare(latents, actions, *args, **kwargs)

    server._prepare_latent_input = record_commit

    rng = np.random.default_rng(3)
    sizes = cfg.camera_sizes()

    def observation() -> dict[str, np.ndarray]:
        """One frame of the cameras, each at the size LingBot-VA resizes it to."""
        return {
            key: rng.integers(0, 256, (*size, 3), dtype=np.uint8)
            for key, size in zip(cfg.cameras, sizes, strict=True)
        }

    def canvas(frames: list[dict[str, np.ndarray]]) -> np.ndarray:
        return np.stack([wam.compose_observation(frame) for frame in frames])

    # LingBot-VA's RoboTwin client: reset, then per chunk an inference on the initial
    # observation and the chunk's key frames with the executed actions (compute_kv_cache)
    first = observation()
    assert server.infer({"reset": True, "prompt": TASK}) == {}
    # the planner: reset, commit the initial observation
    latents, cache = encode_observation(wam, wam.reset(TASK), canvas([first]))
    cache = wam.commit(cache, latents, None, None)
    stateless_gap = None
    for m in range(CHUNKS):
        torch.manual_seed(1000 + m)  # LingBot-VA draws its noise from the global generator
        their_actions, their_video = server._infer({"obs": first}, frame_st_id=server.frame_st_id)
        torch.manual_seed(1000 + m)
        video_noise = torch.randn(1, CHANNELS, f, h, w)  # as its `_infer` draws them
        action_noise = torch.randn(1, wam.model_action_dim, f, per, 1)
        # the same noise in the protocol's layouts ([N, F, C, h, w], [N, L, A_active]), and a
        # second candidate of other noise beside it (the candidates share the history)
        vn = video_noise.permute(0, 2, 1, 3, 4)
        an = action_noise[0, list(cfg.action_channels), :, :, 0].permute(1, 2, 0)
        an = an.reshape(1, f * per, a)
        cands = propose(
            wam, cache, torch.cat([vn, torch.randn_like(vn)]), torch.cat([an, torch.randn_like(an)])
        )
        torch.testing.assert_close(cands.video[0], their_video[0].permute(1, 0, 2, 3), **TOL)
        # LingBot-VA's reply [A, F, N] in robot units
        robot = wam.to_robot_actions(cands.actions[0].numpy()).reshape(f, per, a).transpose(2, 0, 1)
        np.testing.assert_allclose(robot, their_actions, **TOL)

        # the client executes the chunk (on the first, from latent frame 1: frame 0 is the
        # initial observation) and observes 4 key frames per latent frame
        key_frames = [observation() for _ in range(4 * (f - 1 if m == 0 else f))]
        server.infer(
            {"obs": key_frames, "compute_kv_cache": True, "imagine": False, "state": their_actions}
        )
        their_latents, their_executed = committed[m]
        # the planner: encode the key frames once, audit, commit them with the chosen actions
        latents, cache = encode_observation(wam, cache, canvas(key_frames))
        assert latents.shape == (f, CHANNELS, h, w)
        assert torch.equal(latents, their_latents[0].permute(1, 0, 2, 3))
        chosen = cands.actions[0]
        their_chosen = their_executed[0, list(cfg.action_channels), :, :, 0]  # [A, F, N]
        torch.testing.assert_close(chosen.reshape(f, per, a).permute(2, 0, 1), their_chosen, **TOL)
        if m == 1:  # what a stateless encoder would have committed instead
            stateless = wam.encode(canvas(key_frames))
            stateless_gap = float((stateless - latents).abs().max())
        cache = wam.commit(cache, latents, None, chosen)
        assert cache.next_frame == server.frame_st_id == (m + 1) * f
    # the streamed state matters: encoding a chunk on its own commits other latents
    assert stateless_gap is not None and stateless_gap > 1e-2


@needs_lingbot
def test_the_streaming_encoder_is_functional(one_thread) -> None:
    """encode_stream leaves the cache it is given valid: the same frames from the same cache
    give the same latents, whatever was encoded from it in between."""
    from tests.wam.test_lingbot import build

    wam = build(seed=10)
    assert isinstance(wam, StreamingEncoder)
    g = torch.Generator().manual_seed(0)
    frames = lambda t: torch.randint(0, 256, (t, 32, 64, 3), generator=g, dtype=torch.uint8)
    start = wam.reset(TASK)
    with pytest.raises(ValueError, match="first observation is one frame"):
        wam.encode_stream(start, frames(4))
    initial = frames(1)
    z0, cache = wam.encode_stream(start, initial)
    assert start.encoder is None and cache.encoder is not None
    assert torch.equal(z0, wam.encode(initial))  # the stateless encoder starts an episode alike
    chunk = frames(4)
    state = [t.clone() for group in cache.encoder for t in group if isinstance(t, torch.Tensor)]
    a, after_a = wam.encode_stream(cache, chunk)
    b, _ = wam.encode_stream(after_a, frames(8))
    again, _ = wam.encode_stream(cache, chunk)
    assert torch.equal(a, again) and b.shape[0] == 2
    now = [t for group in cache.encoder for t in group if isinstance(t, torch.Tensor)]
    assert all(torch.equal(x, y) for x, y in zip(state, now, strict=True))
    with pytest.raises(ValueError, match="multiple of 4"):
        wam.encode_stream(cache, frames(6))
    # the first chunk's latents begin with the held initial latent, and commit insists on it
    held = wam.commit(cache, z0, None, None)
    assert held.keys == () and torch.equal(held.pinned, z0[0])
    first_chunk, held = wam.encode_stream(held, chunk)
    assert first_chunk.shape[0] == 2 and torch.equal(first_chunk[0], z0[0])
    torch.testing.assert_close(first_chunk[1:], a)
    with pytest.raises(ValueError, match="begin with the initial observation"):
        wam.commit(held, torch.flip(first_chunk, [0]), None, torch.zeros(8, 4))
    done = wam.commit(held, first_chunk, None, torch.zeros(8, 4))
    assert done.pinned is None and done.next_frame == 2


@needs_lingbot
def test_the_first_chunk_holds_the_initial_observation(one_thread) -> None:
    """Frame 0 of the first imagined chunk is the initial latent and action frame 0 is zero,
    whatever the noise; later frames do not depend on the noise of frame 0."""
    from tests.wam.test_lingbot import build
    from wcd.wam.sampling import candidate_noise, propose

    wam = build(seed=11)
    spec = wam.spec
    g = torch.Generator().manual_seed(0)
    first = torch.randint(0, 256, (1, 32, 64, 3), generator=g, dtype=torch.uint8)
    z0, cache = encode_observation(wam, wam.reset(TASK), first)
    cache = wam.commit(cache, z0, None, None)
    vn = candidate_noise(0, 0, 2, spec.latent_shape, "video")
    an = candidate_noise(0, 0, 2, spec.action_shape, "action")
    c = propose(wam, cache, vn, an)
    torch.testing.assert_close(c.video[:, 0], z0.expand(2, -1, -1, -1), rtol=0, atol=1e-6)
    per = wam.config.action_per_frame
    torch.testing.assert_close(c.actions[:, :per], torch.zeros(2, per, 4), rtol=0, atol=1e-6)
    other = vn.clone()
    other[:, 0] = torch.randn_like(other[:, 0])
    d = propose(wam, cache, other, an)
    torch.testing.assert_close(d.video, c.video, rtol=0, atol=1e-6)
    torch.testing.assert_close(d.actions, c.actions, rtol=0, atol=1e-6)
    # the held frame's velocity, (x - z) / sigma, is differentiable like the rest
    x = vn.clone().requires_grad_(True)
    v = wam.video_velocity(cache, x, 0.5)
    torch.testing.assert_close(v[:, 0], (vn[:, 0] - z0) / 0.5)
    (grad,) = torch.autograd.grad(v[:, 1].sum(), x)
    assert grad[:, 0].abs().max() == 0 and grad[:, 1].abs().max() > 0
