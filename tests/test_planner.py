"""The planner in closed loop with the closed-form backbone and its linear world."""

import json
import time
import warnings

import numpy as np
import pytest
import torch

from tests.conftest import mixture_backbone
from wcd.online import PredictorConfig, TaskStateStore
from wcd.planner import Planner, PlannerConfig
from wcd.scores import SurprisalConfig
from wcd.testing import LinearWorld
from wcd.wam import Observation


def make(selector="wcd", n=4, steps=10, **kw):
    model = mixture_backbone(steps=steps, history_gain=0.2)
    predictor = kw.pop("predictor", PredictorConfig(warmup=6, train_steps=3))
    return model, PlannerConfig(n_candidates=n, selector=selector, predictor=predictor, **kw)


def run_episode(planner, world, task="t", seed=0, chunks=5, hindsight=None):
    planner.reset(task, seed=seed)
    decision = planner.act(Observation(frames=world.initial_frames()), hindsight=hindsight)
    records = []
    for _ in range(chunks):
        real = world.execute(torch.as_tensor(decision.actions))
        records.append(planner.observe(Observation(frames=real)))
        decision = planner.act(hindsight=hindsight)
    planner._pending = None  # the last decision is never executed
    return records


def test_same_seed_same_selections_different_seed_different_candidates():
    model, cfg = make()
    runs = []
    for _ in range(2):
        planner = Planner(model, cfg)
        runs.append(
            [run_episode(planner, LinearWorld(model, noise=0.05, seed=1), seed=s) for s in (0, 1)]
        )
    dump = lambda r: json.dumps([[x.to_dict() | {"timings": None} for x in ep] for ep in r])
    assert dump(runs[0]) == dump(runs[1])
    first, second = runs[0]
    assert [r.scores["surprisal"] for r in first] != [r.scores["surprisal"] for r in second]


def test_base_n1_is_candidate_zero_of_every_larger_n():
    model, cfg1 = make(selector="random", n=1)
    _, cfg8 = make(selector="random", n=8)
    p1, p8 = Planner(model, cfg1), Planner(model, cfg8)
    world = LinearWorld(model, seed=0)
    p1.reset("t", seed=3)
    p8.reset("t", seed=3)
    obs = Observation(frames=world.initial_frames())
    d1, d8 = p1.act(obs), p8.act(obs)
    assert np.allclose(d1.actions, d8.candidates.actions[0].numpy())


def test_warm_up_switches_the_video_score_and_turns_surprisal_off():
    model, cfg = make(predictor=PredictorConfig(warmup=4, train_steps=2))
    planner = Planner(model, cfg)
    world = LinearWorld(model, noise=0.05, seed=2)
    records = run_episode(planner, world, chunks=7)
    phases = [r.phase for r in records]
    assert phases == ["pre-warm"] * 4 + ["post-warm"] * 3
    for r in records:
        if r.phase == "pre-warm":
            assert r.scores["surprisal"] is not None and r.scores["predictor"] is None
            assert "surprisal" in r.timings
        else:
            assert r.scores["surprisal"] is None and r.scores["predictor"] is not None
            assert "surprisal" not in r.timings and "predictor_score" in r.timings


def test_cache_and_lambda_reset_per_episode_while_the_task_state_persists():
    model, cfg = make(lambda_base=0.8)
    planner = Planner(model, cfg)
    world = LinearWorld(model, noise=0.2, seed=3)
    first = run_episode(planner, world, seed=0, chunks=4)
    assert len(planner.state.buffer) == 4
    assert any(r.next_lam < 0.8 for r in first)  # lambda moved within the episode
    second = run_episode(planner, world, seed=1, chunks=2)
    assert second[0].lam == 0.8  # reset to lambda_base
    assert len(planner.state.buffer) == 6  # the buffer carried over
    assert planner.state.episodes == 2
    assert len(planner._cache.latents) == 1 + 2 * 2  # initial frame + 2 chunks of K = 2 frames


def test_exploration_sometimes_overrides_the_choice_and_is_recorded():
    model, cfg = make(selector="action", exploration=0.5, n=6)
    explored = [
        r
        for s in range(3)
        for r in run_episode(Planner(model, cfg), LinearWorld(model, seed=s), seed=s, chunks=6)
    ]
    assert 0 < sum(r.explored for r in explored) < len(explored)
    model, cfg = make(selector="action", exploration=0.0, n=6)
    plain = run_episode(Planner(model, cfg), LinearWorld(model, seed=0), chunks=6)
    assert not any(r.explored for r in plain)
    assert all(r.chosen == int(np.argmin(r.scores["effort"])) for r in plain)


def test_oracle_uses_the_hindsight_hook_and_records_it():
    model, cfg = make(selector="oracle", n=5)
    world = LinearWorld(model, seed=0)

    def hindsight(candidates):
        # privileged: execute every candidate in the (deterministic) world and compare
        real = model.actions_to_latents(candidates.actions)
        return (candidates.video - real).pow(2).flatten(1).mean(1)

    records = run_episode(Planner(model, cfg), world, chunks=4, hindsight=hindsight)
    for r in records:
        assert r.chosen == int(np.argmin(r.scores["hindsight"]))
        # the audited error of the chosen candidate is its hindsight error (a noiseless world)
        assert r.backward_error == pytest.approx(r.scores["hindsight"][r.chosen], rel=1e-6)
    with pytest.raises(ValueError, match="hindsight"):
        run_episode(Planner(model, cfg), world, chunks=1)


def test_restart_restores_predictor_and_buffer(tmp_path):
    model, cfg = make(predictor=PredictorConfig(warmup=3, train_steps=2))
    store = TaskStateStore(cfg.predictor, Planner(model, cfg).dims, directory=tmp_path)
    planner = Planner(model, cfg, store=store)
    run_episode(planner, LinearWorld(model, seed=0), chunks=4)
    planner.save_state()
    before = run_episode(planner, LinearWorld(model, seed=9), seed=5, chunks=3)
    # a new process: a fresh store reading the same folder, then the same episode
    restored = Planner(
        model, cfg, store=TaskStateStore(cfg.predictor, planner.dims, directory=tmp_path)
    )
    after = run_episode(restored, LinearWorld(model, seed=9), seed=5, chunks=3)
    assert [r.chosen for r in before] == [r.chosen for r in after]
    assert [r.scores["predictor"] for r in before] == [r.scores["predictor"] for r in after]
    assert after[0].phase == "post-warm"


def test_records_are_complete_and_json_ready():
    model, cfg = make(score_all=True)
    r = run_episode(Planner(model, cfg), LinearWorld(model, seed=0), chunks=1)[0]
    d = json.loads(json.dumps(r.to_dict()))
    assert d["n"] == 4 and d["selector"] == "wcd" and 0 <= d["chosen"] < 4
    assert (
        len(d["scores"]["surprisal"])
        == len(d["scores"]["effort"])
        == len(d["scores"]["fused"])
        == 4
    )
    assert len(d["frame_errors"]) == 2 and len(d["all_frame_errors"]) == 4
    assert d["backward_error"] == pytest.approx(np.mean(d["frame_errors"]))
    assert {
        "sampling",
        "surprisal",
        "effort",
        "features",
        "total",
        "audit",
        "predictor_train",
    } <= set(d["timings"])


def test_surprisal_modes_choose_identically():
    chosen = {}
    for mode in ("fused", "replay"):
        model, cfg = make(selector="surprisal", surprisal=SurprisalConfig(mode=mode, probes=2))
        chosen[mode] = [
            (r.chosen, r.scores["surprisal"])
            for r in run_episode(Planner(model, cfg), LinearWorld(model, seed=0), chunks=3)
        ]
    assert [c for c, _ in chosen["fused"]] == [c for c, _ in chosen["replay"]]
    assert np.allclose([s for _, s in chosen["fused"]], [s for _, s in chosen["replay"]], atol=1e-6)


class NaNCandidate:
    """Wraps a backbone so that candidate 1's video velocity is NaN (a broken sample)."""

    def __init__(self, model):
        self.model = model
        self.spec = model.spec

    def __getattr__(self, name):
        return getattr(self.model, name)

    def video_velocity(self, cache, x, sigma):
        v = self.model.video_velocity(cache, x, sigma)
        mask = torch.zeros_like(v)
        mask[1] = float("nan")
        return v + mask


def test_a_nan_candidate_is_never_chosen():
    model, cfg = make(selector="surprisal", n=3)
    planner = Planner(NaNCandidate(model), cfg)
    planner.reset("t", seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d = planner.act(Observation(frames=LinearWorld(model).initial_frames()))
    assert d.record.chosen != 1
    assert np.isfinite(d.actions).all()
    assert any("non-finite" in str(w.message) for w in caught)


def test_bad_use_raises_clear_errors():
    model, cfg = make()
    planner = Planner(model, cfg)
    world = LinearWorld(model)
    with pytest.raises(RuntimeError, match="reset"):
        planner.act()
    planner.reset("t")
    with pytest.raises(RuntimeError, match="act"):
        planner.observe(Observation(frames=world.initial_frames()))
    with pytest.raises(ValueError, match="initial observation"):
        planner.act()
    with pytest.raises(ValueError, match=r"frames must be \[T >= 1, 4\], got \(1, 3\)"):
        planner.act(Observation(frames=np.zeros((1, 3))))
    with pytest.raises(ValueError, match="non-finite"):
        planner.act(Observation(frames=np.full((1, 4), np.nan)))
    d = planner.act(Observation(frames=world.initial_frames()))
    with pytest.raises(RuntimeError, match="observe"):
        planner.act()
    with pytest.raises(ValueError, match="executed_actions"):
        planner.observe(
            Observation(frames=world.execute(torch.as_tensor(d.actions))),
            executed_actions=np.zeros((9, 2)),
        )
    with pytest.raises(ValueError, match="non-finite"):
        planner.observe(Observation(frames=np.full((2, 4), np.nan)))
    # the failed calls lost nothing: the decision can still be observed
    rec = planner.observe(
        Observation(frames=world.execute(torch.as_tensor(d.actions))[:1]),
        executed_actions=d.actions[:3],
    )
    assert len(rec.frame_errors) == 2 and np.isnan(rec.frame_errors[1])
    with pytest.raises(ValueError, match="only the first"):
        planner.act(Observation(frames=world.initial_frames()))
    with pytest.raises(ValueError, match="n_candidates"):
        PlannerConfig(n_candidates=0)
    with pytest.raises(ValueError, match="unknown selector"):
        PlannerConfig(selector="nope")
    with pytest.raises(ValueError, match="task"):
        planner.reset("")


def test_a_withdrawn_act_leaves_the_episode_as_if_it_never_ran():
    # random selection draws from the episode's stream: a withdrawn act must give its draws back
    model, cfg = make(selector="random", exploration=0.5)

    def episode(withdraw_at: set[int]):
        world = LinearWorld(model, noise=0.05, seed=1)
        first = Observation(frames=world.initial_frames())
        planner = Planner(model, cfg)
        planner.reset("t", seed=3)
        chosen = []
        for m in range(4):
            obs = first if m == 0 else None
            if m in withdraw_at:
                before = planner.position()
                planner.act(obs)
                planner.withdraw(before)
            decision = planner.act(obs)
            chosen.append(decision.record.chosen)
            planner.observe(Observation(frames=world.execute(torch.as_tensor(decision.actions))))
        return chosen

    assert episode({0, 2}) == episode(set())
    world = LinearWorld(model, noise=0.05, seed=1)
    first = Observation(frames=world.initial_frames())
    planner = Planner(model, cfg)
    planner.reset("t", seed=3)
    before = planner.position()
    d = planner.act(first)
    planner.observe(Observation(frames=world.execute(torch.as_tensor(d.actions))))
    with pytest.raises(RuntimeError, match="withdraw"):
        planner.withdraw(before)


def _slow_training(monkeypatch) -> None:
    """Trainings slowed down, so that a decision which did not wait for one would read a stale
    predictor and choose differently."""
    from wcd.online.predictor import OnlinePredictor

    train = OnlinePredictor.train

    def slow_train(self, buffer, steps=None):
        time.sleep(0.02)
        return train(self, buffer, steps)

    monkeypatch.setattr(OnlinePredictor, "train", slow_train)


def test_an_error_in_background_training_is_raised_by_the_next_reader(monkeypatch):
    from wcd.online.predictor import OnlinePredictor

    def broken(self, buffer, steps=None):
        raise RuntimeError("training failed")

    monkeypatch.setattr(OnlinePredictor, "train", broken)
    model, cfg = make(predictor_update="deferred")
    planner = Planner(model, cfg)
    world = LinearWorld(model, seed=0)
    planner.reset("t", seed=0)
    decision = planner.act(Observation(frames=world.initial_frames()))
    record = planner.observe(Observation(frames=world.execute(torch.as_tensor(decision.actions))))
    planner.act()  # releases the owed training, which fails in its thread
    with pytest.raises(RuntimeError, match="training failed"):
        planner.settle()
    planner.settle()  # raised once; the planner goes on
    assert record.train_loss is None


def test_a_deferred_update_trains_after_the_next_decision_has_scored():
    model, cfg = make(predictor_update="deferred")
    steps = cfg.predictor.train_steps
    planner = Planner(model, cfg)
    world = LinearWorld(model, noise=0.05, seed=1)
    planner.reset("t", seed=0)
    decision = planner.act(Observation(frames=world.initial_frames()))
    for t in range(4):
        record = planner.observe(
            Observation(frames=world.execute(torch.as_tensor(decision.actions)))
        )
        # the label is in the buffer, its training owed: the predictor is t labels in
        assert planner._updater.owed == 1 and len(planner.state.buffer) == t + 1
        assert planner.state.predictor.updates == t * steps and record.train_loss is None
        decision = planner.act()
        planner.settle()
        assert planner._updater.owed == 0 and planner.state.predictor.updates == (t + 1) * steps
        assert isinstance(record.train_loss, float) and record.timings["predictor_train"] > 0
        assert planner.trained() == [record] and planner.trained() == []  # each reported once
    planner._pending = None
    planner.finish_episode()


def test_deferred_updates_in_a_thread_give_the_records_of_running_them_in_place(monkeypatch):
    """Slowed-down trainings in a thread against the same trainings run in place (the order of
    a deferred update, done synchronously): the same choices, scores and losses."""
    from wcd.online.updater import PredictorUpdater

    _slow_training(monkeypatch)
    runs = []
    for threaded in (True, False):
        if not threaded:  # each release runs its trainings at once, in the planner's thread
            monkeypatch.setattr(PredictorUpdater, "release", PredictorUpdater.flush)
        model, cfg = make(predictor_update="deferred")
        planner = Planner(model, cfg)
        world = LinearWorld(model, noise=0.05, seed=1)
        episodes = []
        for s in (0, 1, 2):
            episodes.append(run_episode(planner, world, seed=s))
            planner.finish_episode()
        runs.append(json.dumps([[r.to_dict() | {"timings": None} for r in ep] for ep in episodes]))
    assert runs[0] == runs[1]
    records = [r for ep in json.loads(runs[0]) for r in ep]
    assert any(r["phase"] == "post-warm" for r in records)
    assert all(isinstance(r["train_loss"], float) for r in records)


def test_a_deferred_update_scores_one_label_behind_inline(monkeypatch):
    """The same episodes inline and deferred: the first post-warm decision of deferred scores
    with a predictor that has one training fewer, so some predictor score differs, while the
    pre-warm decisions are the same."""
    runs = {}
    for mode in ("inline", "deferred"):
        model, cfg = make(predictor_update=mode)
        planner = Planner(model, cfg)
        world = LinearWorld(model, noise=0.05, seed=1)
        runs[mode] = [run_episode(planner, world, seed=s) for s in (0, 1)]
        planner.finish_episode()
    inline = [r for ep in runs["inline"] for r in ep]
    deferred = [r for ep in runs["deferred"] for r in ep]
    warm = [i for i, r in enumerate(inline) if r.phase == "post-warm"]
    assert warm and [r.phase for r in inline] == [r.phase for r in deferred]
    assert [r.scores["surprisal"] for r in inline[: warm[0]]] == [
        r.scores["surprisal"] for r in deferred[: warm[0]]
    ]
    assert any(inline[i].scores["predictor"] != deferred[i].scores["predictor"] for i in warm)


def test_a_selector_that_reads_demo_progress_needs_a_head_that_fits(tmp_path):
    from wcd.scores.demo_progress import ProgressHead, ProgressHeadConfig, save_progress_head

    for selector in ("demo-progress", "wcd-progress"):
        model, cfg = make(selector)
        with pytest.raises(ValueError, match=f"{selector}' needs a demonstration-progress head"):
            Planner(model, cfg)
    model, cfg = make("demo-progress")
    with pytest.raises(ValueError, match=r"shape \(4, 2, 2\); the backbone"):
        Planner(model, cfg, progress_head=ProgressHead((4, 2, 2), ("t",)))
    with pytest.raises(FileNotFoundError, match="no progress head"):
        Planner(model, make("demo-progress", progress_head=str(tmp_path / "h.safetensors"))[1])
    path = tmp_path / "h.safetensors"
    save_progress_head(ProgressHead((4, 1, 1), ("t",)), path, ProgressHeadConfig())
    planner = Planner(model, make("demo-progress", progress_head=str(path))[1])
    with pytest.raises(ValueError, match="not on 'other'"):
        planner.reset("other")  # a task the head was not trained on
    assert planner.task is None


def test_demo_progress_picks_the_candidate_the_head_rates_furthest_along():
    from wcd.scores.demo_progress import ProgressHead

    torch.manual_seed(3)
    head = ProgressHead((4, 1, 1), ("t",), hidden=8)
    model, cfg = make("demo-progress", n=6)
    planner, world = Planner(model, cfg, progress_head=head), LinearWorld(model, seed=1)
    planner.reset("t", seed=0)
    decision = planner.act(Observation(frames=world.initial_frames()))
    for _ in range(3):
        video = decision.candidates.video
        last, first = head.score(video[:, -1], "t"), head.score(video[:, 0], "t")
        assert decision.record.chosen == int(torch.argmax(last))
        assert decision.record.scores["demo_progress"] == pytest.approx((-last).tolist())
        assert not torch.allclose(last, first)  # the last imagined frame, not the first
        planner.observe(Observation(frames=world.execute(torch.as_tensor(decision.actions))))
        decision = planner.act()


def test_coherence_continues_the_last_executed_action_and_is_random_at_first():
    model, cfg = make("coherence", n=6, coherence_actions=3)
    world = LinearWorld(model, seed=1)
    firsts = set()
    for seed in range(8):
        planner = Planner(model, cfg)
        planner.reset("t", seed=seed)
        d = planner.act(Observation(frames=world.initial_frames()))
        assert d.record.scores["coherence"] == [0.0] * 6 and planner.last_action is None
        firsts.add(d.record.chosen)
        for _ in range(2):
            executed = d.actions[:5]  # the chunk was cut short: its fifth action came last
            planner.observe(Observation(frames=world.execute(torch.as_tensor(d.actions))), executed)
            assert torch.equal(planner.last_action, torch.as_tensor(executed[-1]))
            d = planner.act()
            a = d.candidates.actions.to(torch.float64)
            expected = (a[:, :3] - torch.as_tensor(executed[-1], dtype=torch.float64)).pow(2)
            expected = expected.flatten(1).mean(1)
            assert d.record.scores["coherence"] == pytest.approx(expected.tolist())
            assert d.record.chosen == int(torch.argmin(expected))
    assert len(firsts) > 1  # the first step's pick is a draw, not candidate 0 of equal scores


def test_motion_picks_the_candidate_that_imagines_the_scene_moving_most():
    model, cfg = make("motion", n=6)
    planner, world = Planner(model, cfg), LinearWorld(model, seed=1)
    planner.reset("t", seed=0)
    decision = planner.act(Observation(frames=world.initial_frames()))
    for _ in range(3):
        last_real = planner.last_real
        assert last_real is not None
        video = decision.candidates.video.to(torch.float64)
        frames = torch.cat([last_real.to(torch.float64).expand_as(video[:, :1]), video], dim=1)
        moved = (frames[:, 1:] - frames[:, :-1]).pow(2).flatten(1).mean(1)
        assert decision.record.scores["motion"] == pytest.approx((-moved).tolist())
        assert decision.record.chosen == int(torch.argmax(moved))
        planner.observe(Observation(frames=world.execute(torch.as_tensor(decision.actions))))
        decision = planner.act()


def test_the_verifier_picks_the_candidate_it_predicts_most_progress_for(tmp_path):
    from wcd.scores.verifier import Shapes, Verifier, VerifierConfig, save_verifier

    model, cfg = make("verifier", n=6)
    with pytest.raises(ValueError, match="'verifier' needs a verifier"):
        Planner(model, cfg)
    spec = model.spec
    shapes = Shapes(tuple(spec.latent_shape[1:]), spec.latent_shape[0], tuple(spec.action_shape), 4)
    torch.manual_seed(3)
    config = VerifierConfig(groups=("imagined", "actions"), hidden=8)
    verifier = Verifier(shapes, ("t",), config).eval()
    path = tmp_path / "v.safetensors"
    save_verifier(verifier, path, config, {})
    planner = Planner(model, make("verifier", n=6, verifier=str(path))[1])
    world = LinearWorld(model, seed=1)
    planner.reset("t", seed=0)
    decision = planner.act(Observation(frames=world.initial_frames()))
    chosen = set()
    for _ in range(4):
        c = decision.candidates
        with torch.no_grad():
            predicted = verifier(
                c.video[None].float(),
                c.actions[None].float(),
                planner.last_real[None].float(),
                torch.zeros(1, 4),
                torch.zeros(1, dtype=torch.long),
            )[0]
        assert decision.record.chosen == int(torch.argmax(predicted))
        assert decision.record.scores["verifier"] == pytest.approx((-predicted).tolist(), rel=1e-5)
        chosen.add(decision.record.chosen)
        planner.observe(Observation(frames=world.execute(torch.as_tensor(decision.actions))))
        decision = planner.act()
    assert len(chosen) > 1  # not candidate 0 of equal scores
    with pytest.raises(ValueError, match="not on 'other'"):
        planner.reset("other")
    # one that reads the context needs the proprioception, which these observations lack
    reads_context = VerifierConfig(hidden=8)
    save_verifier(Verifier(shapes, ("t",), reads_context), path, reads_context, {})
    planner = Planner(model, make("verifier", n=6, verifier=str(path))[1])
    planner.reset("t", seed=0)
    with pytest.raises(ValueError, match="proprioception"):
        planner.act(Observation(frames=world.initial_frames()))


def test_a_predictor_aimed_at_progress_learns_minus_the_heads_gain_on_the_real_frames(tmp_path):
    from wcd.scores.demo_progress import ProgressHead

    torch.manual_seed(3)
    head = ProgressHead((4, 1, 1), ("t",), hidden=8)
    aimed = PredictorConfig(warmup=2, train_steps=3, target="demo-progress")
    model, cfg = make("predictor", n=4, predictor=aimed)
    with pytest.raises(ValueError, match="target demo-progress labels the predictor"):
        Planner(model, cfg)  # no head to label with
    planner, world = Planner(model, cfg, progress_head=head), LinearWorld(model, seed=1)
    planner.reset("t", seed=0)
    decision = planner.act(Observation(frames=world.initial_frames()))
    for step in range(4):
        start = head.score(planner.last_real.unsqueeze(0), "t")[0]
        real = world.execute(torch.as_tensor(decision.actions))
        record = planner.observe(Observation(frames=real))
        # the label is minus the gain of each real frame over the last real frame before them
        labels = planner.state.buffer.targets[step]
        progress = head.score(model.encode(real), "t")
        assert labels.tolist() == pytest.approx((start - progress).tolist())
        assert labels.tolist() != pytest.approx(record.frame_errors)  # not the mismatch
        decision = planner.act()
        if decision.record.phase == "post-warm":  # the predictor's lowest: the most progress
            predicted = decision.record.scores["predictor"]
            assert decision.record.chosen == int(torch.tensor(predicted).argmin())
    assert decision.record.phase == "post-warm"
    # a store whose predictors learn the mismatch cannot serve it, nor its saved states
    with pytest.raises(ValueError, match="target 'mismatch' -> 'demo-progress'"):
        Planner(
            model, cfg, progress_head=head, store=TaskStateStore(PredictorConfig(), planner.dims)
        )
    mismatch = TaskStateStore(PredictorConfig(), planner.dims, directory=tmp_path)
    mismatch.get("t")
    mismatch.save()
    with pytest.raises(ValueError, match="trained towards mismatch"):
        TaskStateStore(aimed, planner.dims, directory=tmp_path).get("t")
    with pytest.raises(ValueError, match="label_all_candidates"):
        PredictorConfig(target="demo-progress", label_all_candidates=True)


def _nan_candidates(monkeypatch, wam, which):
    """TinyWAM whose action velocity is NaN for the candidates `which` (a patched method: the
    trained model gives no NaN on demand)."""
    velocity = type(wam).action_velocity

    def broken(self, *args, **kwargs):
        v = velocity(self, *args, **kwargs).clone()
        v[list(which)] = float("nan")
        return v

    monkeypatch.setattr(type(wam), "action_velocity", broken)


@pytest.mark.parametrize("selector", ["first", "random", "wcd", "action"])
def test_a_chunk_with_nan_is_never_returned_a_finite_candidate_is(monkeypatch, selector) -> None:
    import dataclasses

    from tests.serve.conftest import TASK, planner_config, tiny_wam

    wam = tiny_wam()
    frame = np.random.default_rng(0).integers(0, 256, (1, *wam.spec.frame_shape), dtype=np.uint8)
    _nan_candidates(monkeypatch, wam, [0, 1])
    cfg = dataclasses.replace(planner_config(4), selector=selector)
    planner = Planner(wam, cfg)
    planner.reset(TASK, seed=0)
    decision = planner.act(Observation(frames=frame))
    assert np.isfinite(decision.actions).all()
    assert decision.record.chosen in (2, 3)
    np.testing.assert_array_equal(
        decision.actions, decision.candidates.actions[decision.record.chosen].float().numpy()
    )


def test_an_act_with_no_finite_chunk_raises_and_is_withdrawn(monkeypatch) -> None:
    import dataclasses

    from tests.serve.conftest import TASK, planner_config, tiny_wam

    wam = tiny_wam()
    frame = np.random.default_rng(0).integers(0, 256, (1, *wam.spec.frame_shape), dtype=np.uint8)
    cfg = dataclasses.replace(planner_config(3), selector="random")
    clean = Planner(wam, cfg)
    clean.reset(TASK, seed=5)
    want = clean.act(Observation(frames=frame))
    with monkeypatch.context() as patched:
        _nan_candidates(patched, wam, [0, 1, 2])
        planner = Planner(wam, cfg)
        planner.reset(TASK, seed=5)
        with pytest.raises(ValueError, match="NaN or inf"):
            planner.act(Observation(frames=frame))
        assert planner.step == 0 and not planner.pending and planner.last_real is None
    # the retry sees the episode as it was: the first observation committed once
    again = planner.act(Observation(frames=frame))
    assert again.record.chosen == want.record.chosen
    np.testing.assert_array_equal(again.actions, want.actions)
    assert len(planner.cache.latents) == len(clean.cache.latents)


@pytest.mark.parametrize(
    "field, value",
    [
        ("z_eps", 0.0),
        ("z_eps", -1.0),
        ("backward_eps", float("nan")),
        ("effort_eps", float("inf")),
        ("effort_eps", 0.0),
        ("progress_weight", -5.0),
        ("progress_weight", float("nan")),
    ],
)
def test_an_eps_that_could_flip_a_ranking_or_divide_by_zero_is_refused(field, value) -> None:
    with pytest.raises(ValueError, match=field):
        PlannerConfig(**{field: value})
    PlannerConfig(z_eps=1e-3, backward_eps=1e-6, effort_eps=1e-6, progress_weight=0.0)


def test_a_refused_observation_sent_again_counts_its_label_and_its_error_once():
    model, cfg = make(predictor=PredictorConfig(warmup=2, train_steps=1))
    planners = [Planner(model, cfg), Planner(model, cfg)]
    records = []
    for i, planner in enumerate(planners):
        world = LinearWorld(model, seed=3)
        planner.reset("t", seed=1)
        decision = planner.act(Observation(frames=world.initial_frames()))
        real = world.execute(torch.as_tensor(decision.actions))
        if i == 1:  # proprioception for fewer frames than it sent: refused
            with pytest.raises(ValueError, match="states"):
                planner.observe(Observation(frames=real, state=np.zeros((len(real) - 1, 4))))
        records.append(planner.observe(Observation(frames=real)))
    assert planners[1].state is not None and planners[0].state is not None
    assert len(planners[1].state.buffer) == len(planners[0].state.buffer) == 1
    assert records[1].next_lam == records[0].next_lam
