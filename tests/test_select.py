import pytest
import torch

from wcd.select import SELECTORS, StepScores, make_selector


def scores(**kw):
    return StepScores(n=4, **{k: torch.tensor(v, dtype=torch.float64) for k, v in kw.items()})


S = dict(
    surprisal=[3.0, 1.0, 2.0, 4.0],
    effort=[0.2, 0.9, 0.1, 0.5],
    predictor=[0.5, 0.4, 0.3, 0.1],
    hindsight=[0.7, 0.2, 0.9, 0.8],
    progress=[0.1, 0.6, 0.3, 0.2],
    magnitude=[-0.4, -0.1, -0.9, -0.3],
    demo_progress=[-0.2, -0.7, -0.1, -0.4],
    coherence=[0.3, 0.05, 0.2, 0.9],
    motion=[-0.1, -0.2, -0.05, -0.6],
    verifier=[0.4, -0.3, 0.2, 0.1],
    action_consensus=[0.2, 0.1, 0.5, 0.3],
    latent_consensus=[0.6, 0.2, 0.1, 0.9],
    lookahead_motion=[-0.3, -0.1, -0.6, -0.2],
    lookahead_progress=[-0.5, -0.4, -0.1, -0.7],
)


def g():
    return torch.Generator().manual_seed(0)


@pytest.mark.parametrize(
    ("name", "warm", "expected"),
    [
        ("action", False, 2),
        ("surprisal", False, 1),
        ("surprisal", True, 1),
        ("predictor", True, 3),
        ("oracle", False, 1),
        ("demo-progress", False, 1),
        ("demo-progress", True, 1),
        ("coherence", True, 1),
        ("motion", False, 3),
    ],
)
def test_single_signal_selectors_take_the_argmin(name, warm, expected):
    assert make_selector(name).choose(scores(**S), 0.5, warm, g()).index == expected


def test_wcd_fuses_surprisal_before_and_predictor_after_warm_up():
    wcd = make_selector("wcd")
    assert wcd.needs(False) == {"surprisal", "effort"}
    assert wcd.needs(True) == {"predictor", "effort"}  # no surprisal: no divergence replay
    # lambda = 1: the video score alone decides
    assert wcd.choose(scores(**S), 1.0, False, g()).index == 1
    assert wcd.choose(scores(**S), 1.0, True, g()).index == 3
    # lambda = 0: effort alone
    assert wcd.choose(scores(**S), 0.0, True, g()).index == 2
    # lambda = 0.5 pre-warm: z(surp) + z(effort), candidate 2 has the lowest sum
    c = wcd.choose(scores(**S), 0.5, False, g())
    assert c.index == 2 and c.video_score == "surprisal"
    assert torch.isfinite(c.fused).all()


def test_predictor_only_is_random_before_warm_up_and_random_is_seeded():
    pred = make_selector("predictor")
    assert pred.needs(False) == set() and pred.needs(True) == {"predictor"}
    picks = [
        make_selector("random")
        .choose(StepScores(n=8), 0.5, False, torch.Generator().manual_seed(s))
        .index
        for s in range(30)
    ]
    assert len(set(picks)) > 3
    again = [
        make_selector("random")
        .choose(StepScores(n=8), 0.5, False, torch.Generator().manual_seed(s))
        .index
        for s in range(30)
    ]
    assert picks == again
    assert make_selector("random").choose(StepScores(n=1), 0.5, False, g()).index == 0


def test_a_missing_score_and_an_unknown_selector_are_clear_errors():
    with pytest.raises(ValueError, match="effort"):
        make_selector("action").choose(StepScores(n=2), 0.5, False, g())
    with pytest.raises(ValueError, match="unknown selector"):
        make_selector("best")
    assert {"random", "wcd", "oracle", "oracle-progress", "magnitude", "first"} <= set(SELECTORS)
    assert {"demo-progress", "wcd-progress", "coherence", "motion", "verifier"} <= set(SELECTORS)
    assert {"consensus-action", "consensus-latent", "lookahead", "lookahead-motion"} <= set(
        SELECTORS
    )
    assert len(SELECTORS) == 18


def test_wcd_progress_adds_the_weighted_demo_progress_to_wcds_fused_score():
    from wcd.scores.normalize import zscore

    s = scores(**S)
    assert make_selector("wcd-progress").needs(False) == {"surprisal", "effort", "demo_progress"}
    assert make_selector("wcd-progress").needs(True) == {"predictor", "effort", "demo_progress"}
    for warm in (False, True):
        wcd = make_selector("wcd").choose(s, 0.5, warm, g())
        # weight 0: WCD itself; a large weight: the demonstration progress decides
        same = make_selector("wcd-progress", progress_weight=0.0).choose(s, 0.5, warm, g())
        assert same.index == wcd.index and torch.equal(same.fused, wcd.fused)
        assert make_selector("wcd-progress", 100.0).choose(s, 0.5, warm, g()).index == 1
        c = make_selector("wcd-progress").choose(s, 0.5, warm, g())  # weight 1 by default
        expected = wcd.fused + zscore(s.get("demo_progress"))
        assert torch.allclose(c.fused, expected) and c.index == int(torch.argmin(expected))
        assert c.video_score == wcd.video_score
    # the sum can pick what neither part does: surprisal alone (lambda = 1) picks 0, the
    # demonstration progress 1, their sum 2
    t = StepScores(
        n=3,
        surprisal=torch.tensor([0.0, 3.0, 1.0], dtype=torch.float64),
        effort=torch.zeros(3, dtype=torch.float64),
        demo_progress=torch.tensor([3.0, 0.0, 1.0], dtype=torch.float64),
    )
    assert make_selector("wcd").choose(t, 1.0, False, g()).index == 0
    assert make_selector("demo-progress").choose(t, 1.0, False, g()).index == 1
    assert make_selector("wcd-progress").choose(t, 1.0, False, g()).index == 2
    with pytest.raises(ValueError, match="demo_progress"):
        make_selector("wcd-progress").choose(
            scores(**{k: v for k, v in S.items() if k != "demo_progress"}), 0.5, False, g()
        )
    with pytest.raises(ValueError, match="finite"):
        make_selector("wcd-progress", float("nan"))


def test_oracle_ignores_non_finite_hindsight():
    s = scores(hindsight=[float("nan"), 0.5, 0.1, float("inf")])
    assert make_selector("oracle").choose(s, 0.5, False, g()).index == 2


def test_the_progress_oracle_takes_the_most_progress_and_ignores_non_finite_values():
    s = scores(progress=[0.2, float("nan"), 1.3, float("inf")])
    choice = make_selector("oracle-progress").choose(s, 0.5, False, g())
    assert choice.index == 2  # the largest finite progress, not the NaN or inf
    assert make_selector("oracle-progress").needs(True) == {"progress"}
    with pytest.raises(ValueError, match="progress"):
        make_selector("oracle-progress").choose(StepScores(n=2), 0.5, False, g())


def test_magnitude_takes_the_candidate_that_acts_most():
    from wcd.scores.magnitude import action_magnitude

    actions = torch.zeros(3, 8, 4)
    actions[1] = 0.9  # the largest mean absolute action
    actions[2, :, 0] = -1.0
    m = action_magnitude(actions)
    assert m.tolist() == pytest.approx([0.0, -0.9, -0.25])
    s = StepScores(n=3, magnitude=m)
    assert make_selector("magnitude").choose(s, 0.5, False, g()).index == 1
    assert make_selector("magnitude").needs(False) == {"magnitude"}


def test_motion_takes_the_candidate_that_imagines_most_change():
    from wcd.scores.motion import imagined_motion

    last = torch.zeros(1, 2, 2)
    video = torch.zeros(3, 2, 1, 2, 2)
    video[0] = 1.0  # jumps by 1 at the first frame, then stays: mean (1 + 0) / 2
    video[1, 1] = 2.0  # still at first, then a jump by 2: mean (0 + 4) / 2
    video[2, 0], video[2, 1] = 0.5, 1.0  # steady steps of 0.5: mean 0.25
    m = imagined_motion(video, last)
    assert m.tolist() == pytest.approx([-0.5, -2.0, -0.25])
    s = StepScores(n=3, motion=m)
    assert make_selector("motion").choose(s, 0.5, False, g()).index == 1
    assert make_selector("motion").needs(True) == {"motion"}
    with pytest.raises(ValueError, match="last real frame"):
        imagined_motion(video, torch.zeros(2, 2))


def test_the_registry_is_the_evaluations_variants():
    from typing import get_args

    from wcd.eval.config import BASE, VARIANT_LABELS, VARIANTS
    from wcd.select import SelectorName

    # every selector but First is a variant and every variant but Base a selector, in order
    runs = [name for name, cls in SELECTORS.items() if cls.variant]
    assert runs == [n for n in SELECTORS if n != "first"]
    assert list(VARIANTS) == [BASE, *runs]
    assert VARIANTS[BASE] == ("random", True)
    assert all(VARIANTS[name] == (name, False) for name in runs)
    assert all(selector in SELECTORS for selector, _ in VARIANTS.values())
    assert list(VARIANT_LABELS) == list(VARIANTS)
    assert all(VARIANT_LABELS[name] == SELECTORS[name].label for name in runs)
    assert set(get_args(SelectorName)) == set(SELECTORS)
    assert [name for name, cls in SELECTORS.items() if cls.privileged] == [
        "oracle",
        "oracle-progress",
    ]
    assert all(make_selector(name).name == name for name in SELECTORS)


def test_uniform_marks_the_picks_that_ignore_every_score():
    for name in SELECTORS:
        for warm in (False, True):
            sel = make_selector(name)
            if sel.uniform(warm):
                assert sel.needs(warm) == set()  # a uniform pick needs no score
                # and draws from the generator: a different seed, a different pick somewhere
                picks = {
                    sel.choose(StepScores(n=8), 0.5, warm, torch.Generator().manual_seed(s)).index
                    for s in range(20)
                }
                assert len(picks) > 1
            else:
                assert (
                    sel.choose(scores(**S), 0.5, warm, g()).index
                    == sel.choose(scores(**S), 0.5, warm, torch.Generator().manual_seed(99)).index
                )
    assert [n for n in SELECTORS if make_selector(n).uniform(False)] == ["random", "predictor"]
    assert [n for n in SELECTORS if make_selector(n).uniform(True)] == ["random"]
    # at an episode's first step Coherence has no previous chunk to continue
    assert [n for n in SELECTORS if make_selector(n).uniform(True, first=True)] == [
        "random",
        "coherence",
    ]


def test_finite_choice_keeps_a_finite_pick_and_replaces_a_non_finite_one() -> None:
    from wcd.select import Choice, finite_choice

    actions = torch.zeros(4, 2, 3)
    actions[1, 0, 0] = float("nan")
    actions[3, 1, 2] = float("inf")
    fused = torch.tensor([0.5, -2.0, 0.1, -3.0])
    assert finite_choice(Choice(index=2, fused=fused), actions).index == 2
    # the pick (1) has NaN: the best-ranked finite candidate (2: 0.1 < 0.5) instead
    assert finite_choice(Choice(index=1, fused=fused), actions).index == 2
    assert finite_choice(Choice(index=3), actions).index == 0  # no ranking: the lowest index
    with pytest.raises(ValueError, match="NaN or inf"):
        finite_choice(Choice(index=0), torch.full((2, 2, 3), float("nan")))
