import pytest
import torch

from wcd.wam import candidate_noise, propose
from wcd.wam.protocol import WorldActionModel


def test_candidate_noise_is_seeded_and_prefix_stable():
    a = candidate_noise(7, 3, 8, (2, 4, 1, 1), "video")
    b = candidate_noise(7, 3, 8, (2, 4, 1, 1), "video")
    one = candidate_noise(7, 3, 1, (2, 4, 1, 1), "video")
    assert torch.equal(a, b)
    assert torch.equal(one[0], a[0])  # N = 1 is candidate 0 of N = 8
    assert not torch.equal(a[0], a[1])
    assert not torch.equal(a, candidate_noise(7, 4, 8, (2, 4, 1, 1), "video"))
    assert not torch.equal(a, candidate_noise(7, 3, 8, (2, 4, 1, 1), "action"))


def test_propose_shapes_and_that_the_mixture_backbone_is_a_protocol_instance(mixture):
    assert isinstance(mixture, WorldActionModel)
    spec = mixture.spec
    cache = mixture.reset("t")
    c = propose(
        mixture,
        cache,
        candidate_noise(0, 0, 5, spec.latent_shape, "v"),
        candidate_noise(0, 0, 5, spec.action_shape, "a"),
    )
    assert c.video.shape == (5, *spec.latent_shape)
    assert c.actions.shape == (5, *spec.action_shape)
    assert c.video_trace.states.shape == (spec.video_schedule.steps + 1, 5, *spec.latent_shape)
    assert c.action_trace.states.shape == (spec.action_schedule.steps + 1, 5, *spec.action_shape)
    sub = c.select([4, 1])
    assert torch.equal(sub.video[0], c.video[4]) and torch.equal(sub.actions[1], c.actions[1])


def test_a_batch_equals_candidates_sampled_one_by_one(mixture):
    spec = mixture.spec
    cache = mixture.reset("t")
    vn = candidate_noise(1, 0, 4, spec.latent_shape, "v")
    an = candidate_noise(1, 0, 4, spec.action_shape, "a")
    batch = propose(mixture, cache, vn, an)
    for i in range(4):
        single = propose(mixture, cache, vn[i : i + 1], an[i : i + 1])
        assert torch.allclose(single.video[0], batch.video[i], atol=1e-10)
        assert torch.allclose(single.actions[0], batch.actions[i], atol=1e-10)


@pytest.mark.parametrize(
    ("video_shape", "action_shape", "message"),
    [
        ((3, 2, 4, 1, 1), (3, 4, 2), None),
        ((3, 2, 4, 1), (3, 4, 2), "video_noise must have shape"),
        ((3, 2, 4, 1, 1), (3, 4, 3), "action_noise must have shape"),
        ((3, 2, 4, 1, 1), (2, 4, 2), "disagree on N"),
        ((0, 2, 4, 1, 1), (0, 4, 2), "N >= 1"),
    ],
)
def test_propose_rejects_bad_shapes(mixture, video_shape, action_shape, message):
    cache = mixture.reset("t")
    call = lambda: propose(mixture, cache, torch.randn(video_shape), torch.randn(action_shape))
    if message is None:
        assert call().n == 3
    else:
        with pytest.raises(ValueError, match=message):
            call()


def test_propose_rejects_non_finite_noise(mixture):
    spec = mixture.spec
    vn = torch.randn(2, *spec.latent_shape)
    vn[1, 0, 0, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="non-finite"):
        propose(mixture, mixture.reset("t"), vn, torch.randn(2, *spec.action_shape))


def test_candidate_noise_rejects_n_below_one():
    with pytest.raises(ValueError, match=">= 1"):
        candidate_noise(0, 0, 0, (2,), "v")


def test_propose_hands_the_video_evaluator_to_the_video_flow_only(mixture):
    spec = mixture.spec
    cache = mixture.reset("t")
    vn = candidate_noise(2, 0, 3, spec.latent_shape, "v")
    an = candidate_noise(2, 0, 3, spec.action_shape, "a")
    steps = []

    def evaluate(velocity, r, x, s):
        steps.append(r)
        return velocity(x, s)

    got = propose(mixture, cache, vn, an, video_evaluate=evaluate)
    want = propose(mixture, cache, vn, an)
    assert steps == list(range(spec.video_schedule.steps))  # not the action flow's steps
    assert torch.equal(got.video, want.video) and torch.equal(got.actions, want.actions)
