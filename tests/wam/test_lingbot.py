"""The LingBot-VA adapter, for real: LingBot-VA's own transformer and diffusers' Wan VAE with a
tiny random configuration, on CPU.

Needs LingBot-VA's source (not part of WCD) and the `lingbot` extra:

    git clone https://github.com/Robbyant/lingbot-va /path/to/lingbot-va
    pip install -e '.[lingbot]'
    WCD_LINGBOT_SRC=/path/to/lingbot-va pytest tests/wam/test_lingbot.py
"""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from wcd.testing.lingbot import CHANNELS, text_encoder, tiny_random_lingbot
from wcd.wam.lingbot import ENV_VAR, lingbot_source

pytestmark = pytest.mark.skipif(
    lingbot_source() is None,
    reason=(
        f"LingBot-VA's source is absent: set {ENV_VAR} to a checkout of "
        "github.com/Robbyant/lingbot-va and pip install -e '.[lingbot]' to run these tests"
    ),
)

C = CHANNELS  # latent channels


def build(**kwargs):
    """`wcd.testing.lingbot.tiny_random_lingbot`, skipping where the lingbot extra is absent."""
    pytest.importorskip("diffusers")
    pytest.importorskip("einops")
    return tiny_random_lingbot(**kwargs)


@pytest.fixture(scope="module")
def wam():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield build()
    torch.set_num_threads(threads)


def episode_cache(wam, seed: int = 0):
    """A cache with the initial frame and the first executed chunk committed, encoded as the
    planner encodes them (LingBot-VA's streaming VAE): the first chunk's frame 0 is the initial
    observation, so its feedback brings 4 real frames, one latent frame."""
    from wcd.wam.protocol import encode_observation

    g = torch.Generator().manual_seed(seed)
    first = torch.randint(0, 256, (1, 32, 64, 3), generator=g, dtype=torch.uint8)
    chunk = torch.randint(0, 256, (4, 32, 64, 3), generator=g, dtype=torch.uint8)
    z, cache = encode_observation(wam, wam.reset("stack the blocks"), first)
    cache = wam.commit(cache, z, None, None)
    actions = torch.rand(8, 4, generator=g) * 2 - 1
    z, cache = encode_observation(wam, cache, chunk)
    return wam.commit(cache, z, None, actions)


def test_shapes_and_candidates_differ(wam) -> None:
    from wcd.wam.sampling import candidate_noise, propose

    spec = wam.spec
    assert spec.latent_shape == (2, C, 2, 4) and spec.action_shape == (8, 4)
    lat = wam.encode(torch.zeros(1, 32, 64, 3, dtype=torch.uint8))
    assert lat.shape == (1, C, 2, 4)
    assert wam.encode(torch.zeros(8, 32, 64, 3, dtype=torch.uint8)).shape == (2, C, 2, 4)
    with pytest.raises(ValueError, match="multiple of 4"):
        wam.encode(torch.zeros(3, 32, 64, 3, dtype=torch.uint8))
    cache = episode_cache(wam)
    # the first chunk: the initial frame and one new frame of 2 video tokens, then 8 actions
    assert cache.tokens == 4 + 8 and cache.next_frame == 2 and cache.pinned is None
    assert cache.keys[0].shape == (2, 12, 2, 12)  # [cond/uncond, T, heads, head_dim]
    n = 3
    c = propose(
        wam,
        cache,
        candidate_noise(0, 0, n, spec.latent_shape, "video"),
        candidate_noise(0, 0, n, spec.action_shape, "action"),
    )
    assert c.video.shape == (n, *spec.latent_shape) and c.actions.shape == (n, *spec.action_shape)
    assert torch.isfinite(c.video).all() and torch.isfinite(c.actions).all()
    for i in range(n):
        for j in range(i):
            assert not torch.allclose(c.video[i], c.video[j])
            assert not torch.allclose(c.actions[i], c.actions[j])


def test_shared_history_batch_equals_candidates_one_by_one(wam) -> None:
    from wcd.wam.sampling import candidate_noise, propose

    spec = wam.spec
    cache = episode_cache(wam, seed=1)
    vn = candidate_noise(3, 1, 4, spec.latent_shape, "video")
    an = candidate_noise(3, 1, 4, spec.action_shape, "action")
    batch = propose(wam, cache, vn, an)
    for i in range(4):
        one = propose(wam, cache, vn[i : i + 1], an[i : i + 1])
        torch.testing.assert_close(one.video[0], batch.video[i], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(one.actions[0], batch.actions[i], rtol=1e-5, atol=1e-5)
    x = torch.randn(4, *spec.latent_shape)
    v = wam.video_velocity(cache, x, 0.6)
    for i in range(4):
        torch.testing.assert_close(wam.video_velocity(cache, x[i : i + 1], 0.6)[0], v[i])


def test_velocities_equal_lingbot_vas_own_kv_cache_path() -> None:
    """Our functional shared-history attention against LingBot-VA's in-place KV cache."""
    from wcd.wam.protocol import encode_observation

    wam = build(seed=2)
    lb, tr, cfg = wam.lb, wam.transformer, wam.config
    cache = episode_cache(wam, seed=2)
    g = torch.Generator().manual_seed(2)  # the frames and actions episode_cache committed
    first = torch.randint(0, 256, (1, 32, 64, 3), generator=g, dtype=torch.uint8)
    chunk = torch.randint(0, 256, (4, 32, 64, 3), generator=g, dtype=torch.uint8)
    actions = torch.rand(8, 4, generator=g) * 2 - 1
    z, start = encode_observation(wam, wam.reset("stack the blocks"), first)
    # the first chunk as committed: the initial latent, then the chunk's new latent frame
    z_chunk, _ = encode_observation(wam, wam.commit(start, z, None, None), chunk)
    text = torch.cat([cache.prompt, cache.negative])

    def inputs(x, t, start, action):
        if action:
            grid = lb.get_mesh_id(x.shape[2], x.shape[3], 1, 1, 1, start, action=True)
        else:
            grid = lb.get_mesh_id(x.shape[2], x.shape[3] // 2, x.shape[4] // 2, 0, 1, start)
        return {
            "noisy_latents": x.repeat(2, 1, 1, 1, 1),
            "timesteps": torch.full((2, x.shape[2]), float(t)),
            "grid_id": grid[None].repeat(2, 1, 1),
            "text_emb": text,
        }

    # LingBot-VA's path: its attention layers with their own cache, batch 2 (cond, uncond)
    tr.create_empty_cache(
        "pos", cfg.attn_window, 4, 8, device="cpu", dtype=torch.float32, batch_size=2
    )
    with torch.no_grad():
        tr(
            inputs(z_chunk.permute(1, 0, 2, 3)[None], 0, 0, False),
            update_cache=2,
            action_mode=False,
        )
        a = wam._actions_in(actions[None], 2)
        tr(inputs(a, 0, 0, True), update_cache=2, action_mode=True)
        x = torch.randn(1, C, 2, 2, 4, generator=g)
        out = tr(inputs(x, 700.0, 2, False), update_cache=0, action_mode=False)
        out = lb.data_seq_to_patch(wam.patch, out, 2, 2, 4, batch_size=2)
        ref = out[1:] + cfg.guidance_scale * (out[:1] - out[1:])
        mine = wam.video_velocity(cache, x.permute(0, 2, 1, 3, 4), 0.7).permute(0, 2, 1, 3, 4)
        torch.testing.assert_close(mine, ref, rtol=1e-4, atol=1e-5)
        # action pass: the clean predicted video enters the cache (is_pred), actions attend to it
        video = torch.randn(1, C, 2, 2, 4, generator=g)
        tr(inputs(video, 0, 2, False), update_cache=1, action_mode=False)
        xa = torch.randn(1, 8, 4, generator=g)
        out = tr(inputs(wam._actions_in(xa, 2), 400.0, 2, True), update_cache=0, action_mode=True)
        ref_a = out[:1][..., list(cfg.action_channels)]
        condition = wam.prepare_actions(cache, video.permute(0, 2, 1, 3, 4))
        torch.testing.assert_close(
            wam.action_velocity(condition, xa, 0.4), ref_a, rtol=1e-4, atol=1e-5
        )
    tr.clear_cache("pos")


def test_hutchinson_divergence_matches_finite_differences() -> None:
    wam = build(dtype=torch.float64, seed=3)
    cache = episode_cache(wam, seed=3)
    g = torch.Generator().manual_seed(11)
    x = torch.randn(3, *wam.spec.latent_shape, generator=g, dtype=torch.float64)
    probes = (torch.randint(0, 2, x.shape, generator=g) * 2 - 1).to(torch.float64)
    x_in = x.clone().requires_grad_(True)
    v = wam.video_velocity(cache, x_in, 0.5)
    (vjp,) = torch.autograd.grad(v, x_in, probes)
    hutchinson = (vjp * probes).flatten(1).sum(1)  # eps^T (dv/dx) eps per candidate
    # LingBot-VA's layer norms compute in float32 whatever the weights: a step of 1e-2 balances
    # their rounding against the O(h^2) error of central differences
    h = 1e-2
    with torch.no_grad():
        jvp = (
            wam.video_velocity(cache, x + h * probes, 0.5)
            - wam.video_velocity(cache, x - h * probes, 0.5)
        ) / (2 * h)
    finite = (jvp * probes).flatten(1).sum(1)
    torch.testing.assert_close(hutchinson, finite, rtol=1e-3, atol=1e-3)
    assert hutchinson.abs().min() > 1e-3  # a real signal, not zero against zero


def test_no_in_place_writes_on_the_differentiable_path() -> None:
    wam = build(seed=4)
    cache = episode_cache(wam, seed=4)
    tensors = [*cache.keys, *cache.values]
    versions = [t._version for t in tensors]
    copies = [t.clone() for t in tensors]
    x = torch.randn(2, *wam.spec.latent_shape).requires_grad_(True)
    v = wam.video_velocity(cache, x, 0.3)
    v.pow(2).sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()
    assert [t._version for t in tensors] == versions
    assert all(torch.equal(a, b) for a, b in zip(tensors, copies, strict=True))
    assert all(not t.requires_grad and t.grad_fn is None for t in tensors)
    # LingBot-VA's own in-layer caches were never created
    assert all(layer.module.attn_caches == {} for layer in wam.layers)
    # commit is functional: the old cache is untouched and still valid
    later = wam.commit(cache, torch.randn(2, C, 2, 4), None, torch.zeros(8, 4))
    assert later.tokens == cache.tokens + 12 and [t._version for t in tensors] == versions


def test_planner_runs_wcd_over_the_adapter(wam) -> None:
    from wcd.online.predictor import PredictorConfig
    from wcd.planner import Planner, PlannerConfig
    from wcd.wam.protocol import Observation

    planner = Planner(
        wam,
        PlannerConfig(n_candidates=2, seed=1, predictor=PredictorConfig(warmup=1, train_steps=2)),
    )
    planner.reset("stack the blocks", seed=0)
    g = torch.Generator().manual_seed(0)
    frames = lambda t: torch.randint(0, 256, (t, 32, 64, 3), generator=g, dtype=torch.uint8).numpy()
    decision = planner.act(Observation(frames=frames(1)))
    assert decision.actions.shape == (8, 4) and decision.record.scores["surprisal"] is not None
    # the first chunk's frame 0 is the initial observation: its feedback is one latent frame
    record = planner.observe(Observation(frames=frames(4)), decision.actions)
    assert record.backward_error is not None and len(record.frame_errors) == 2
    assert record.frame_errors[0] < 1e-10  # the held frame, imagined as it was observed
    decision = planner.act()
    assert decision.record.phase == "post-warm"
    record = planner.observe(Observation(frames=frames(8)), decision.actions)
    assert len(record.frame_errors) == 2 and record.frame_errors[0] > 1e-6


def lingbot_robotwin_client():
    """LingBot-VA's evaluation/robotwin client package, imported from the checkout."""
    import importlib
    import sys
    import types

    name = "wcd_lingbot_robotwin_client"
    if name not in sys.modules:
        pkg = types.ModuleType(name)
        pkg.__path__ = [str(lingbot_source() / "evaluation" / "robotwin")]
        sys.modules[name] = pkg
    return importlib.import_module(f"{name}.websocket_client_policy")


def test_served_adapter_answers_lingbot_vas_messages_like_the_in_process_planner() -> None:
    """LingBot-VA's own RoboTwin client and message sequence over a socket, against the same
    planner in process (4 real frames per latent frame; actions in robot units through the
    quantile scaling). The adapter's first chunk is LingBot-VA's (its frame 0 the initial
    observation), so the session sends it as it is and the client skips its frame 0."""
    pytest.importorskip("websockets")

    import numpy as np

    from wcd.online.predictor import PredictorConfig
    from wcd.planner import Planner, PlannerConfig
    from wcd.serve import BackgroundServer, ServerConfig
    from wcd.wam.protocol import Observation

    wam = build(seed=5)
    q01 = tuple(-0.5 - 0.1 * i for i in range(6))
    q99 = tuple(0.5 + 0.2 * i for i in range(6))
    wam.config = replace(wam.config, action_q01=q01, action_q99=q99)
    pcfg = PlannerConfig(n_candidates=3, seed=2, predictor=PredictorConfig(warmup=1, train_steps=2))
    rng = np.random.default_rng(0)
    # the initial frame, then the real frames of each chunk: the first chunk's frame 0 is the
    # initial observation, so the client executes and observes one latent frame of it
    sizes = (1, 4, 8, 8)
    frames = [rng.integers(0, 256, (t, 32, 64, 3), dtype=np.uint8) for t in sizes]

    planner = Planner(wam, pcfg)
    planner.reset("stack the blocks", seed=3)
    expected, sent, decision = [], [], planner.act(Observation(frames=frames[0]))
    for m in range(1, 4):
        expected.append(decision.record.chosen)
        sent.append(wam.to_robot_actions(decision.actions))
        planner.observe(Observation(frames=frames[m]), decision.actions)
        if m < 3:
            decision = planner.act()

    key = "observation.images.cam_high"
    server_config = ServerConfig(
        port=0
    )  # the spec says the first chunk holds the observation: no padding
    with BackgroundServer(wam, server_config, pcfg) as srv:
        # LingBot-VA's own RoboTwin client (its websocket client and msgpack-numpy packer)
        client = lingbot_robotwin_client().WebsocketClientPolicy(host="127.0.0.1", port=srv.port)
        ret = client.infer({"reset": True, "prompt": "stack the blocks", "seed": 3})
        assert set(ret) == {"server_timing"}  # LingBot-VA's server answers {} (plus timing)
        chosen = []
        for m in range(1, 4):
            ret = client.infer(
                {
                    "obs": {key: frames[0][0]},
                    "prompt": "stack the blocks",
                    "save_visualization": False,
                    "video_guidance_scale": 5,
                    "action_guidance_scale": 1,
                }
            )
            action = ret["action"]  # [A, F, N] in robot units
            assert action.shape == (4, 2, 4)
            # the chunk in LingBot-VA's layout: [L, A] -> [A, F, N], robot units
            robot = action.transpose(1, 2, 0).reshape(8, 4)
            np.testing.assert_allclose(robot, sent[m - 1], rtol=1e-4, atol=1e-5)
            chosen.append(ret["chosen"])
            obs = [{key: f} for f in frames[m]]
            reply = client.infer(
                {"obs": obs, "compute_kv_cache": True, "imagine": False, "state": action}
            )
            assert len(reply["record"]["frame_errors"]) == 2
        client._ws.close()
    assert chosen == expected


def test_load_lingbot_reads_a_checkpoint_folder(tmp_path) -> None:
    from wcd.wam.lingbot import load_lingbot

    wam = build(seed=6)
    # taking over the attention's forward pass leaves LingBot-VA's parameter names alone
    assert "blocks.0.attn1.to_q.weight" in wam.transformer.state_dict()
    wam.transformer.save_pretrained(str(tmp_path / "transformer"))
    wam.vae.save_pretrained(str(tmp_path / "vae"))
    loaded = load_lingbot(
        tmp_path, wam.config, device="cpu", dtype=torch.float32, text_encoder=text_encoder
    )
    cache = episode_cache(wam, seed=6)
    cache2 = episode_cache(loaded, seed=6)
    x = torch.randn(2, *wam.spec.latent_shape)
    v = wam.video_velocity(cache, x, 0.5)
    torch.testing.assert_close(loaded.video_velocity(cache2, x, 0.5), v)
    # bfloat16 weights, as on a GPU (some modules may stay float32): runs, and stays close
    half = load_lingbot(
        tmp_path, wam.config, device="cpu", dtype=torch.bfloat16, text_encoder=text_encoder
    )
    vh = half.video_velocity(episode_cache(half, seed=6), x, 0.5)
    assert vh.dtype == x.dtype and torch.isfinite(vh).all()
    assert (vh - v).norm() / v.norm() < 0.1


def test_schedules_equal_lingbot_vas_scheduler() -> None:
    """Our shifted Euler schedules are LingBot-VA's FlowMatchScheduler (sigma_min 0, one extra
    step), and the transformer gets its timesteps, 1000 sigma."""
    from wcd.flow import FlowSchedule
    from wcd.wam.lingbot import lingbot_source
    from wcd.wam.lingbot.source import _load_file

    root = lingbot_source()
    sched = _load_file("wcd_lingbot_va_scheduler", root / "wan_va" / "utils" / "scheduler.py")
    for steps, shift in ((25, 5.0), (50, 1.0), (20, 5.0)):
        theirs = sched.FlowMatchScheduler(shift=shift, sigma_min=0.0, extra_one_step=True)
        theirs.set_timesteps(steps)
        ours = FlowSchedule(steps, shift).sigmas()
        torch.testing.assert_close(ours[:-1].float(), theirs.sigmas.float())
        assert float(ours[-1]) == 0.0  # their step() goes to sigma 0 after the last timestep
        torch.testing.assert_close((1000 * ours[:-1]).float(), theirs.timesteps.float())


def test_attention_in_head_groups_equals_all_heads_at_once() -> None:
    from wcd.wam.lingbot import shared_history_attention

    g = torch.Generator().manual_seed(0)
    q = torch.randn(6, 5, 4, 8, generator=g)  # B = 2 groups x 3 candidates
    hist = (torch.randn(2, 7, 4, 8, generator=g), torch.randn(2, 7, 4, 8, generator=g))
    local = (torch.randn(6, 5, 4, 8, generator=g), torch.randn(6, 5, 4, 8, generator=g))
    whole = shared_history_attention(q, hist, local)
    torch.testing.assert_close(shared_history_attention(q, hist, local, max_elements=1), whole)
    # and it is softmax attention over the concatenated keys
    k = torch.cat([hist[0].repeat_interleave(3, 0), local[0]], 1)
    v = torch.cat([hist[1].repeat_interleave(3, 0), local[1]], 1)
    ref = torch.nn.functional.scaled_dot_product_attention(
        q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2)
    ).transpose(1, 2)
    torch.testing.assert_close(whole, ref, rtol=1e-5, atol=1e-5)


ROBOTWIN_CAMERAS = (
    "observation.images.cam_high",
    "observation.images.cam_left_wrist",
    "observation.images.cam_right_wrist",
)


def test_robotwin_t_layout_encodes_each_camera_and_tiles_the_latents() -> None:
    """LingBot-VA's RoboTwin layout: the wrist cameras at half size side by side on top, the head
    camera below; each camera resized bilinearly and encoded on its own."""
    import numpy as np

    wam = build(seed=7, height=64, width=64, cameras=ROBOTWIN_CAMERAS, layout="robotwin_tshape")
    assert wam.spec.frame_shape == (96, 64, 3) and wam.spec.latent_shape[2:] == (6, 4)
    rng = np.random.default_rng(0)
    cams = {k: rng.integers(0, 256, (60, 80, 3), dtype=np.uint8) for k in ROBOTWIN_CAMERAS}
    canvas = wam.compose_observation(cams)

    def resized(img, size):
        x = torch.from_numpy(img).permute(2, 0, 1)[None].float()
        x = torch.nn.functional.interpolate(x, size=size, mode="bilinear", align_corners=False)
        return x[0].round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0).numpy()

    assert np.array_equal(canvas[32:, :], resized(cams[ROBOTWIN_CAMERAS[0]], (64, 64)))
    assert np.array_equal(canvas[:32, :32], resized(cams[ROBOTWIN_CAMERAS[1]], (32, 32)))
    assert np.array_equal(canvas[:32, 32:], resized(cams[ROBOTWIN_CAMERAS[2]], (32, 32)))
    z = wam.encode(canvas[None])  # [1, C, 6, 4]

    def alone(img):
        clip = torch.from_numpy(img).permute(2, 0, 1)[None, :, None].float() / 127.5 - 1.0
        mu = wam.vae.encode(clip).latent_dist.mean
        return ((mu - 0.1) / 2.0)[0, :, 0]  # the test VAE's latents_mean / latents_std

    torch.testing.assert_close(z[0, :, 2:], alone(canvas[32:]))
    torch.testing.assert_close(z[0, :, :2, :2], alone(canvas[:32, :32]))
    torch.testing.assert_close(z[0, :, :2, 2:], alone(canvas[:32, 32:]))


def test_served_robotwin_layout_takes_the_three_cameras_at_any_size() -> None:
    pytest.importorskip("websockets")
    import numpy as np

    from wcd.planner import PlannerConfig
    from wcd.serve import BackgroundServer, PolicyClient, ServerConfig, packb

    wam = build(seed=8, height=64, width=64, cameras=ROBOTWIN_CAMERAS, layout="robotwin_tshape")
    rng = np.random.default_rng(1)

    def cams(h, w):
        return {k: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for k in ROBOTWIN_CAMERAS}

    server_config = ServerConfig(
        port=0
    )  # the spec says the first chunk holds the observation: no padding
    with BackgroundServer(wam, server_config, PlannerConfig(n_candidates=2)) as srv:  # noqa: SIM117
        with PolicyClient(port=srv.port) as client:
            assert set(client.metadata["observation"]) == set(ROBOTWIN_CAMERAS)
            client.request({"reset": True, "prompt": "stack the blocks"})
            ret = client.request({"obs": cams(60, 80), "prompt": "stack the blocks"})
            assert ret["action"].shape == (4, 2, 4)
            out = client.send_raw(
                packb(
                    {
                        "obs": [cams(60, 80) for _ in range(7)],
                        "compute_kv_cache": True,
                        "state": ret["action"],
                    }
                )
            )
            assert out["error"]["code"] == "bad_request"  # 7 frames: not whole latent frames
            missing = cams(60, 80)
            del missing[ROBOTWIN_CAMERAS[2]]
            out = client.send_raw(
                packb({"obs": [missing] * 4, "compute_kv_cache": True, "state": ret["action"]})
            )
            assert out["error"]["code"] == "bad_observation"
            # the first chunk's frame 0 is the initial observation: one latent frame of feedback
            reply = client.request(
                {
                    "obs": [cams(48, 64) for _ in range(4)],
                    "compute_kv_cache": True,
                    "state": ret["action"],
                }
            )
            assert len(reply["record"]["frame_errors"]) == 2
