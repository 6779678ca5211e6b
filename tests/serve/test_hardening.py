"""Hostile and extreme inputs: the decoder's limits, values that overflow after conversion,
non-finite planner output, frame caps, several cameras, and the smaller refusals (long names in
error texts, extension types, false array markers, seeds, numbers sent as text).

Every refusal is a `WireError` or a `ProtocolError` with a code, and a refused message leaves
the session where it was: a refused feedback can be resent, a refused infer leaves no pending
chunk."""

from __future__ import annotations

import time
import tracemalloc
from typing import Any

import msgpack
import numpy as np
import pytest
import torch

from tests.serve.conftest import TASK, observation, planner_config, session
from tests.serve.test_capabilities import Delegate
from wcd.serve import BackgroundServer, PolicyClient, ServerConfig
from wcd.serve.config import SessionConfig
from wcd.serve.errors import ERROR_CODES, MAX_MESSAGE_CHARS
from wcd.serve.session import ProtocolError, Session
from wcd.serve.wire import DecodeLimits, WireError, packb, unpackb
from wcd.wam.protocol import WorldActionModel


def refused(s: Session, msg: dict[str, Any], code: str) -> ProtocolError:
    with pytest.raises(ProtocolError) as err:
        s.handle(msg)
    assert err.value.code == code, err.value.message
    return err.value


def first_infer(dialect: str) -> dict[str, Any]:
    """An episode's first infer, with `observation()`, in `dialect`'s messages."""
    obs = observation()
    return {
        "wcd": {"type": "infer", "observation": obs},
        "lingbot": {"obs": {"observation.images.cam_high": obs["image"], "state": obs["state"]}},
        "openpi": {"observation/image": obs["image"], "observation/state": obs["state"]},
    }[dialect]


def position(s: Session) -> dict[str, Any]:
    """Where the session's episode and the task's state stand."""
    st = s.handle({"type": "status"})
    return {k: st[k] for k in ("step", "pending", "buffer", "updates", "predictor_checksum")}


# -- the decoder's limits --------------------------------------------------------------------


def grouped(item: bytes, groups: int, per_group: int) -> bytes:
    """A list of `groups` lists of `per_group` copies of one encoded `item`: no single container
    is long, and each element costs its few bytes on the wire."""
    group = b"\xdd" + per_group.to_bytes(4, "big") + item * per_group
    return b"\xdd" + groups.to_bytes(4, "big") + group * groups


@pytest.mark.parametrize(
    "item",
    [b"\x80", b"\x90", b"\xa2ab", b"\xd1\x80\x00", b"\xc0", b"\x81\x00\x80"],
    ids=["empty-maps", "empty-lists", "short-strings", "int16", "nils", "maps-of-maps"],
)
def test_a_payload_of_many_small_elements_is_refused_without_blowing_up(item: bytes) -> None:
    payload = grouped(item, 2**20 // len(item) // 4096, 4096)  # about 1 MiB
    tracemalloc.start()
    try:
        with pytest.raises(WireError) as err:
            unpackb(payload, max_bytes=64 * 2**20)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert err.value.code == "payload_too_large" and "exceeds the limit" in str(err.value)
    # the documented bound: about 4 times the payload, plus a fixed allowance
    assert peak < 4 * len(payload) + 2**20, peak / len(payload)


def lists_of(item: bytes, count: int, per_group: int = 4096) -> bytes:
    """A list of lists holding `count` copies of one encoded `item`, `per_group` per list."""
    groups = [min(per_group, count - i) for i in range(0, count, per_group)]
    body = b"".join(b"\xdd" + n.to_bytes(4, "big") + item * n for n in groups)
    return b"\xdd" + len(groups).to_bytes(4, "big") + body


@pytest.mark.parametrize(
    "item,bytes_per_item,per_budget",
    [(b"\xa2ab", 3, 16), (b"\x80", 1, 64), (b"\x81\xa1a\xc0", 4, 64)],
    ids=["short-strings", "empty-maps", "small-maps"],
)
def test_the_largest_accepted_messages_stay_within_the_documented_bound(
    item: bytes, bytes_per_item: int, per_budget: int
) -> None:
    """Next to 1 MiB of array bytes, as many costly elements as the budgets let through
    allocate at most 5 times the payload plus 1 MiB (docs/serving.md)."""
    filler = 2**20
    base = 4096 if per_budget == 16 else 1024
    count = int(0.98 * (base + filler / per_budget) / (1 - bytes_per_item / per_budget))
    payload = b"\x92\xc6" + filler.to_bytes(4, "big") + b"\0" * filler + lists_of(item, count)
    tracemalloc.start()
    try:
        out = unpackb(payload, max_bytes=64 * 2**20)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert sum(len(group) for group in out[1]) == count
    assert peak < 5 * len(payload) + 2**20, peak / len(payload)
    with pytest.raises(WireError, match="exceeds the limit"):  # and twice as many are refused
        unpackb(payload[: -len(lists_of(item, count))] + lists_of(item, 2 * count))


def test_one_huge_container_header_is_refused_before_anything_is_built() -> None:
    header = b"\xdd" + (2**31).to_bytes(4, "big") + b"\xc0" * 1000  # claims 2^31 items
    t0 = time.perf_counter()
    with pytest.raises(WireError, match="exceeds the limit") as err:
        unpackb(header, max_bytes=64 * 2**20)
    assert err.value.code == "payload_too_large" and time.perf_counter() - t0 < 1.0
    big_map = b"\xdf" + (2**20).to_bytes(4, "big") + b"\x00\x00" * 2**19
    with pytest.raises(WireError, match="exceeds the limit"):
        unpackb(big_map)


def test_element_budgets_scale_with_the_payload_and_are_configurable() -> None:
    limits = DecodeLimits()
    msg = packb({"x": [0.5] * 4000})  # a list of floats, 9 bytes each: within the budget
    assert len(unpackb(msg, limits=limits)["x"]) == 4000
    tight = DecodeLimits(base_elements=16, bytes_per_element=1024)
    with pytest.raises(WireError, match="exceeds the limit"):
        unpackb(msg, limits=tight)
    with pytest.raises(WireError, match="deeper"):
        unpackb(packb([[[1]]]), limits=DecodeLimits(max_depth=2))
    assert unpackb(packb([[[1]]]), limits=DecodeLimits(max_depth=3)) == [[[1]]]
    with pytest.raises(WireError, match="exceeds the limit"):
        unpackb(packb({"task": "x" * 100}), limits=DecodeLimits(max_str_bytes=64))
    with pytest.raises(ValueError):
        DecodeLimits(bytes_per_element=0)


def test_nesting_is_counted_in_containers_and_refused_while_decoding() -> None:
    def nested(levels: int, leaf: Any) -> Any:
        for _ in range(levels):
            leaf = [leaf]
        return leaf

    assert unpackb(packb(nested(16, 1))) == nested(16, 1)
    for too_deep in (nested(17, 1), nested(16, []), nested(16, {})):  # an empty one counts too
        with pytest.raises(WireError, match="deeper than 16") as err:
            unpackb(packb(too_deep))
        assert err.value.code == "malformed_message"
    # maps count as levels like lists; an array map is one level (its shape list is no deeper)
    arr = np.zeros(2, np.float32)
    deep_map: Any = {"a": arr}
    for _ in range(15):
        deep_map = {"a": deep_map}
    assert unpackb(packb(deep_map)) is not None
    with pytest.raises(WireError, match="deeper"):
        unpackb(packb({"a": deep_map}))


def test_extension_types_are_refused_timestamps_too() -> None:
    for data in (
        msgpack.packb(msgpack.Timestamp(1, 0)),
        msgpack.packb({"t": msgpack.Timestamp(10**10, 5)}, datetime=False),
        msgpack.packb(msgpack.ExtType(3, b"xx")),
        b"\xc7\x00\x05",  # an empty extension
    ):
        with pytest.raises(WireError, match="extension") as err:
            unpackb(data)
        assert err.value.code == "malformed_message"


@pytest.mark.parametrize("marker", [False, 0, None, "yes", b"", 1])
def test_an_array_map_needs_its_marker_set_to_true(marker: Any) -> None:
    raw = {b"__ndarray__": marker, b"data": b"\0" * 4, b"dtype": "<f4", b"shape": [1]}
    with pytest.raises(WireError, match="must be true"):
        unpackb(msgpack.packb({"x": raw}))
    scalar = {"__npgeneric__": marker, "data": 1.0, "dtype": "<f4"}
    with pytest.raises(WireError, match="must be true"):
        unpackb(msgpack.packb({"x": scalar}))


def test_wire_error_texts_are_short_whatever_the_payload_holds() -> None:
    raw = {b"__ndarray__": True, b"data": b"", b"dtype": "x" * 500_000, b"shape": [0]}
    with pytest.raises(WireError) as err:
        unpackb(msgpack.packb({"x": raw}))
    assert len(str(err.value)) <= MAX_MESSAGE_CHARS and err.value.code == "malformed_message"


def test_valid_messages_decode_as_before_and_fast() -> None:
    frames = np.random.default_rng(0).integers(0, 256, (8, 64, 64, 3), dtype=np.uint8)
    msg = {
        "type": "feedback",
        "observation": {"image": frames, "state": np.zeros((8, 4), np.float32)},
        "executed_actions": np.zeros((8, 4), np.float32),
    }
    data = packb(msg)
    out = unpackb(data, max_bytes=64 * 2**20)
    assert np.array_equal(out["observation"]["image"], frames)
    assert out["executed_actions"].dtype == np.float32 and out["type"] == "feedback"
    # a LingBot-VA feedback: a list of key-frame maps of three cameras
    cams = [
        {f"cam{i}": frames[0] for i in range(3)} | {"state": np.zeros(4, np.float32)}
        for _ in range(32)
    ]
    out = unpackb(packb({"obs": cams, "compute_kv_cache": True}), max_bytes=64 * 2**20)
    assert len(out["obs"]) == 32 and out["obs"][5]["cam2"].shape == (64, 64, 3)


def test_a_decoder_refusal_gets_an_error_reply_over_the_socket(wam) -> None:
    cfg = ServerConfig(port=0, max_message_bytes=4 * 2**20)
    with BackgroundServer(wam, cfg, planner_config(2)) as srv:
        with PolicyClient(port=srv.port) as client:
            for data, code in [
                (grouped(b"\x80", 256, 4096), "payload_too_large"),
                (msgpack.packb({"t": msgpack.Timestamp(1, 0)}), "malformed_message"),
            ]:
                out = client.send_raw(data)
                assert out["error"]["code"] == code, out
            assert client.metadata["server"] == "wcd"  # still serving this connection
        assert srv.server.crashes == 0


# -- values that overflow after conversion, and non-finite planner output --------------------


@pytest.mark.parametrize(
    "state",
    [
        np.full(4, 3e38, np.float32),
        np.full(4, -3e38, np.float32),
        np.full(4, np.iinfo(np.int64).max, np.int64),
        np.full(4, 1e300, np.float64),
        np.full(4, 2e6, np.float32),  # finite, above the documented bound
    ],
    ids=["f4-max", "f4-min", "i8-max", "f8-huge", "above-bound"],
)
@pytest.mark.integration
def test_a_state_beyond_the_bound_is_refused_and_leaves_no_pending_chunk(
    wam, state: np.ndarray
) -> None:
    s = session(Delegate(wam))
    s.handle({"type": "reset", "task": TASK, "seed": 3})
    obs = observation()
    err = refused(
        s,
        {"type": "infer", "observation": {"image": obs["image"], "state": state}},
        "bad_observation",
    )
    assert "state" in err.message
    assert position(s)["pending"] is False and position(s)["step"] == 0
    reply = s.handle({"type": "infer", "observation": obs})  # the episode goes on
    expected = session(Delegate(wam))
    expected.handle({"type": "reset", "task": TASK, "seed": 3})
    want = expected.handle({"type": "infer", "observation": obs})
    assert np.isfinite(reply["actions"]).all() and reply["chosen"] == want["chosen"]
    np.testing.assert_array_equal(reply["actions"], want["actions"])


@pytest.mark.parametrize(
    "executed",
    [
        np.full((8, 4), 1e300, np.float64),
        np.full((8, 4), 3e38, np.float32),
        np.full((8, 4), np.iinfo(np.int64).max, np.int64),
        [["0.1"] * 4] * 8,  # numbers sent as text
        [[0.1, 0.2, 0.3, None]] * 8,
    ],
    ids=["f8-huge", "f4-max", "i8-max", "strings", "none"],
)
@pytest.mark.integration
def test_a_refused_feedback_can_be_resent_correctly(wam, executed: Any) -> None:
    s = session(Delegate(wam))
    s.handle({"type": "reset", "task": TASK, "seed": 3})
    reply = s.handle({"type": "infer", "observation": observation()})
    before = position(s)
    fb = {"type": "feedback", "observation": observation(1, 2)}
    refused(s, {**fb, "executed_actions": executed}, "bad_request")
    assert position(s) == before
    record = s.handle({**fb, "executed_actions": reply["actions"]})["record"]
    assert record["step"] == 0 and position(s)["step"] == 1
    assert np.isfinite(s.handle({"type": "infer"})["actions"]).all()


def test_numbers_sent_as_text_are_refused_where_a_number_is_expected(wam) -> None:
    s = session(Delegate(wam))
    refused(s, {"type": "reset", "task": TASK, "seed": "3"}, "bad_request")
    refused(s, {"reset": True, "prompt": TASK, "seed": "3"}, "bad_request")
    s.handle({"type": "reset", "task": TASK, "seed": 3})
    obs = observation()
    refused(
        s,
        {"type": "infer", "observation": {"image": obs["image"], "state": ["0.5"] * 4}},
        "bad_observation",
    )
    refused(s, {"type": "infer", "observation": obs, "return_candidates": "true"}, "bad_request")
    assert position(s)["pending"] is False
    assert np.isfinite(s.handle({"type": "infer", "observation": obs})["actions"]).all()


class Blowup(Delegate):
    """Imagines non-finite actions or video while `broken` is set."""

    def __init__(self, inner: WorldActionModel) -> None:
        super().__init__(inner)
        self.broken: str | None = None

    def action_velocity(self, condition: Any, x: torch.Tensor, sigma: float) -> torch.Tensor:
        v = self.inner.action_velocity(condition, x, sigma)
        return v * float("nan") if self.broken == "actions" else v

    def video_velocity(self, cache: Any, x: torch.Tensor, sigma: float) -> torch.Tensor:
        v = self.inner.video_velocity(cache, x, sigma)
        return v * float("inf") if self.broken == "video" else v


@pytest.mark.integration
@pytest.mark.filterwarnings("ignore:.*non-finite scores")
@pytest.mark.parametrize("broken", ["actions", "video"])
@pytest.mark.parametrize("dialect", ["wcd", "lingbot", "openpi"])
def test_non_finite_planner_output_is_never_sent_and_changes_nothing(
    wam, broken: str, dialect: str
) -> None:
    infer = first_infer(dialect)
    model = Blowup(wam)
    s = session(model)
    s.handle({"type": "reset", "task": TASK, "seed": 3})
    for step in range(2):
        model.broken = broken
        err = refused(s, infer if step == 0 else {"type": "infer"}, "bad_request")
        assert "not finite" in err.message
        assert position(s)["pending"] is False and position(s)["step"] == step
        model.broken = None
        reply = s.handle(infer if step == 0 else {"type": "infer"})
        actions = reply.get("actions", reply.get("action"))
        assert np.isfinite(actions).all()
        if step == 0:  # the refused infer left no trace: the same chunk as a fresh session's
            fresh = session(Delegate(wam))
            fresh.handle({"type": "reset", "task": TASK, "seed": 3})
            want = fresh.handle(infer)
            assert reply["chosen"] == want["chosen"]
            np.testing.assert_array_equal(actions, want.get("actions", want.get("action")))
        s.handle({"type": "feedback", "observation": observation(step + 1, 2)})


@pytest.mark.filterwarnings("ignore:.*non-finite scores")
def test_candidates_are_checked_too(wam) -> None:
    clean = session(Delegate(wam))
    clean.handle({"type": "reset", "task": TASK, "seed": 3})
    chosen = clean.handle({"type": "infer", "observation": observation()})["chosen"]

    class OtherCandidatesBad(Delegate):
        """Every candidate but the one a clean run chooses imagines NaN actions."""

        def action_velocity(self, condition: Any, x: torch.Tensor, sigma: float) -> torch.Tensor:
            v = self.inner.action_velocity(condition, x, sigma).clone()
            v[torch.arange(v.shape[0]) != chosen] = float("nan")
            return v

    s = session(OtherCandidatesBad(wam))
    s.handle({"type": "reset", "task": TASK, "seed": 3})
    err = refused(
        s, {"type": "infer", "observation": observation(), "return_candidates": True}, "bad_request"
    )
    assert "candidate actions" in err.message and position(s)["pending"] is False
    # the chosen chunk itself is finite (the others rank last): without candidates it is sent
    reply = s.handle({"type": "infer", "observation": observation()})
    assert reply["chosen"] == chosen and np.isfinite(reply["actions"]).all()


# -- frame caps ------------------------------------------------------------------------------


def test_the_first_infer_is_capped_like_a_feedback(wam) -> None:
    s = session(Delegate(wam))
    s.handle({"type": "reset", "task": TASK, "seed": 3})
    k = wam.spec.frames_per_chunk * wam.spec.frames_per_latent
    err = refused(s, {"type": "infer", "observation": observation(0, k + 1)}, "bad_observation")
    assert f"at most {k}" in err.message
    refused(
        s,
        {"obs": {"observation.images.cam_high": observation(0, k + 1)["image"]}},
        "bad_observation",
    )
    assert position(s)["pending"] is False
    s.handle({"type": "infer", "observation": observation(0, k)})  # k frames are fine
    s.handle({"type": "feedback", "observation": observation(1, k)})


def test_a_lingbot_feedback_list_is_capped_before_its_frames_are_read(wam) -> None:
    s = session(Delegate(wam))
    s.handle({"reset": True, "prompt": TASK, "seed": 3})
    ret = s.handle({"obs": {"observation.images.cam_high": observation()["image"]}})
    frame = {"observation.images.cam_high": observation(1)["image"]}
    cap = 4 * wam.spec.frames_per_chunk  # LingBot-VA's clients send 4 frames per latent frame
    err = refused(
        s,
        {"compute_kv_cache": True, "obs": [frame] * (cap + 1), "state": ret["action"]},
        "bad_observation",
    )
    assert f"at most {cap}" in err.message
    out = s.handle({"compute_kv_cache": True, "obs": [frame] * cap, "state": ret["action"]})
    assert out["record"]["step"] == 0


# -- several cameras -------------------------------------------------------------------------


def test_several_image_keys_are_advertised_and_validated_per_camera(wam) -> None:
    cfg = SessionConfig(image_keys=("image", "wrist"))
    s = session(Delegate(wam), cfg)
    meta = s.metadata()["observation"]
    assert meta["image"] == meta["wrist"] == {"shape": [64, 32, 3], "dtype": "|u1"}
    obs = observation()
    s.handle({"type": "reset", "task": TASK, "seed": 3})
    left, right = obs["image"][:, :32], obs["image"][:, 32:]
    for bad, what in [
        ({"image": left, "wrist": right[:60]}, "'wrist'"),
        ({"image": obs["image"], "wrist": obs["image"]}, "'image'"),
        ({"image": left[None], "wrist": np.stack([right, right])}, "frames"),
        ({"image": left, "wrist": right[..., :2]}, "'wrist'"),
    ]:
        err = refused(s, {"type": "infer", "observation": bad}, "bad_observation")
        assert what in err.message, err.message
    # what the metadata advertises is accepted, and equals the one-camera frame
    shapes = {k: tuple(v["shape"]) for k, v in meta.items()}
    assert left.shape == shapes["image"] and right.shape == shapes["wrist"]
    got = s.handle({"type": "infer", "observation": {"image": left, "wrist": right}})
    plain = session(Delegate(wam))
    plain.handle({"type": "reset", "task": TASK, "seed": 3})
    want = plain.handle({"type": "infer", "observation": {"image": obs["image"]}})
    np.testing.assert_array_equal(got["actions"], want["actions"])


def test_image_keys_that_cannot_split_the_frame_are_refused_at_construction(wam) -> None:
    from wcd.serve.server import PolicyServer

    bad = SessionConfig(image_keys=("a", "b", "c"))  # 64 is not 3 * w
    with pytest.raises(ValueError, match="width"):
        session(Delegate(wam), bad)
    # by the server too, before it listens: not by each connection, closed without a reply
    with pytest.raises(ValueError, match="width"):
        PolicyServer(wam, ServerConfig(port=0, session=bad), planner_config(3))
    PolicyServer(wam, ServerConfig(port=0, session=SessionConfig(image_keys=("a", "b"))))


# -- smaller refusals ------------------------------------------------------------------------


def test_error_texts_never_echo_a_long_name(wam) -> None:
    s = session(Delegate(wam))
    name = "n" * 2_000_000
    for msg, code in [
        ({"type": "reset", "task": name}, "bad_request"),
        ({"reset": True, "prompt": name}, "bad_request"),
        ({"type": "status", "task": name}, "bad_request"),
        ({"type": name}, "unknown_message"),
        ({name: 1, "x" + name: 2}, "unknown_message"),
        ({"type": "reset", "task": TASK, "seed": [1] * 100_000}, "bad_request"),
    ]:
        err = refused(s, msg, code)
        assert len(err.message) <= MAX_MESSAGE_CHARS
    assert len(ProtocolError("bad_request", "x" * 10_000).message) <= MAX_MESSAGE_CHARS


@pytest.mark.parametrize("seed", [2**63, 2**64 - 1, -1, True, 1.0, "1", np.uint64(2**63)])
def test_both_dialects_apply_one_seed_rule(wam, seed: Any) -> None:
    s = session(Delegate(wam))
    for msg in (
        {"type": "reset", "task": TASK, "seed": seed},
        {"reset": True, "prompt": TASK, "seed": seed},
    ):
        err = refused(s, msg, "bad_request")
        assert "[0, 2^63)" in err.message
    for ok in (0, 2**63 - 1, np.int64(5)):
        assert s.handle({"type": "reset", "task": TASK, "seed": ok})["seed"] == int(ok)
        assert s.handle({"reset": True, "prompt": TASK, "seed": ok}) == {}
        assert s.core.seed == int(ok)


def test_every_code_is_declared() -> None:
    assert {"malformed_message", "payload_too_large", "bad_request"} <= set(ERROR_CODES)


@pytest.mark.parametrize("executed", [1, 3, 5, 6])
def test_a_lingbot_feedback_cut_short_audits_the_key_frames_the_loop_would(
    wam, executed: int
) -> None:
    """An episode that ends `executed` actions into a chunk: the client captured a frame every
    `lingbot_capture_every` actions, and the server audits the key frames of the latent frames
    reached (the episode loop's `key_frame_indices`), never another latent frame's capture."""
    from wcd_client.keyframes import key_frame_indices, lingbot_capture_every

    k, per = wam.spec.frames_per_chunk, wam.spec.chunk_length // wam.spec.frames_per_chunk
    every = lingbot_capture_every(per)
    s = session(Delegate(wam))
    s.handle({"reset": True, "prompt": TASK, "seed": 3})
    ret = s.handle({"obs": {"observation.images.cam_high": observation()["image"]}})
    audited: list[list[int]] = []
    observe = s.core.observe

    def spy(obs: Any, executed_actions: Any, trailing: bool = False) -> Any:
        audited.append(np.asarray(obs.frames)[:, 0, 0, 0].tolist())
        return observe(obs, executed_actions, trailing)

    s.core.observe = spy  # type: ignore[method-assign]
    captures = executed // every  # frame i tagged with the value i
    frames = [
        {"observation.images.cam_high": np.full((64, 64, 3), i, np.uint8)} for i in range(captures)
    ]
    s.handle({"compute_kv_cache": True, "obs": frames, "state": ret["action"]})
    want = key_frame_indices(captures, per // every, k) if captures > k else list(range(captures))
    assert audited == [want]


def test_an_openpi_seed_takes_effect_or_is_refused_never_dropped(wam) -> None:
    s = session(Delegate(wam))
    obs = observation(0)
    flat = {"observation/image": obs["image"], "observation/state": obs["state"]}
    refused(s, {"reset": True, "seed": "abc"}, "bad_request")
    assert s.handle({"reset": True, "seed": 123}) == {}
    s.handle({**flat, "prompt": TASK})
    assert s.core.seed == 123  # the bare reset's seed is the next episode's
    s.handle({**flat, "seed": 123})  # the running episode's own seed: fine
    before = position(s)
    err = refused(s, {**flat, "seed": 77}, "bad_request")
    assert "seed 123" in err.message and position(s) == before
    s.handle({"reset": True, "seed": 5})
    s.handle({**flat, "prompt": TASK, "seed": 9})  # the first observation's own seed wins
    assert s.core.seed == 9
    s.handle({"reset": True})
    s.handle({**flat, "prompt": TASK})
    assert s.core.seed not in (5, 9)  # no seed left over from an earlier reset


@pytest.mark.parametrize("dialect", ["wcd", "lingbot", "openpi"])
def test_actions_sent_are_clipped_to_the_robots_limit_where_one_is_set(wam, dialect) -> None:
    infer = first_infer(dialect)

    def first_chunk(config: SessionConfig) -> tuple[np.ndarray, dict[str, Any]]:
        s = session(Delegate(wam), config)
        s.handle({"type": "reset", "task": TASK, "seed": 3})
        reply = s.handle(infer)
        return np.asarray(reply.get("actions", reply.get("action"))), s.metadata()

    free, meta = first_chunk(SessionConfig())
    limit = float(np.quantile(np.abs(free), 0.5))  # half the components lie beyond it
    clipped, clipped_meta = first_chunk(SessionConfig(action_limit=limit))
    assert meta["action_limit"] is None and clipped_meta["action_limit"] == limit
    assert np.abs(free).max() > limit >= np.abs(clipped).max()
    np.testing.assert_array_equal(clipped, np.clip(free, -limit, limit))
    with pytest.raises(ValueError, match="action_limit"):
        SessionConfig(action_limit=0.0)
