"""Wire messages: round trips, the robot-message byte budget, and rejections by reason (decoders never raise)."""

from __future__ import annotations

import math
from dataclasses import replace

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from zenfleet.comm import messages
from zenfleet.comm.messages import (
    REASONS,
    ActionCommand,
    BoxSighting,
    ControlMessage,
    MessageLimits,
    Rejected,
    RobotMessage,
    SensorBundle,
    decode_action,
    decode_control,
    decode_robot_message,
    decode_sensors,
    encode_action,
    encode_control,
    encode_sensors,
)
from zenfleet.comm.robot_wire import encode_robot_message, max_cells_within

FAST = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
LIMITS = MessageLimits(max_bytes=600, n_cells=10_000, n_robots=4, n_boxes=3)
BIG = MessageLimits(max_bytes=10**6, n_cells=2**24, n_robots=64, n_boxes=16)


def f32(x: float) -> float:
    return float(np.float32(x))


def valid_msg_dict(**changes) -> dict:
    """A valid robot message as the wire map (sender 1, two cells, one box), with `changes` applied."""
    d = {"v": 1, "t": "msg", "s": 1, "k": 7, "ts": 1.5, "p": [1.0, 2.0, 0.5], "w": 2,
         "c": np.array([3, 9999], "<u2").tobytes(), "q": np.array([-5, 100], np.int8).tobytes(),
         "b": [[0, 1.0, 2.0, 3]], "i": 0}
    d.update(changes)
    return d


def pack(d) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def reason(result) -> str:
    assert isinstance(result, Rejected), result
    assert result.reason in REASONS
    return result.reason


# --- strategies ------------------------------------------------------------------------------------------

finite = st.floats(min_value=-1e30, max_value=1e30, allow_nan=False, allow_infinity=False)


@st.composite
def robot_messages(draw, n_robots=BIG.n_robots, n_boxes=BIG.n_boxes, n_cells=BIG.n_cells, max_cells=60):
    k = draw(st.integers(0, max_cells))
    cells = draw(st.lists(st.integers(0, n_cells - 1), min_size=k, max_size=k))
    values = draw(st.lists(st.integers(-128, 127), min_size=k, max_size=k))
    n_sightings = draw(st.integers(0, n_boxes))
    boxes = tuple(BoxSighting(draw(st.integers(0, n_boxes - 1)), draw(finite), draw(finite),
                              draw(st.integers(0, 2**63 - 1))) for _ in range(n_sightings))
    return RobotMessage(
        sender=draw(st.integers(0, n_robots - 1)), tick=draw(st.integers(0, 2**40)), time_s=draw(finite),
        pose=(draw(finite), draw(finite), draw(finite)), cells=np.array(cells, dtype=np.uint32),
        values=np.array(values, dtype=np.int8), boxes=boxes, intent=draw(st.integers(-1, n_boxes - 1)))


def assert_same_message(got: RobotMessage, sent: RobotMessage) -> None:
    assert isinstance(got, RobotMessage), got
    assert got.sender == sent.sender and got.tick == sent.tick and got.intent == sent.intent
    assert got.time_s == f32(sent.time_s)
    assert got.pose == tuple(f32(x) for x in sent.pose)
    assert got.cells.dtype == np.uint32 and got.values.dtype == np.int8
    np.testing.assert_array_equal(got.cells, sent.cells)
    np.testing.assert_array_equal(got.values, sent.values)
    assert got.boxes == tuple(BoxSighting(b.box, f32(b.x_m), f32(b.y_m), b.age_ticks) for b in sent.boxes)


# --- 1. round trip ---------------------------------------------------------------------------------------

@FAST
@given(robot_messages())
def test_robot_message_round_trip(m):
    got = decode_robot_message(encode_robot_message(m), m.sender, BIG)
    assert_same_message(got, m)


def test_robot_message_round_trip_concrete_values_travel_as_float32():
    m = RobotMessage(2, 123, 0.1, (1.1, -2.2, math.pi), np.array([0, 70_000, 5], np.uint32),
                     np.array([-128, 127, 0], np.int8), (BoxSighting(1, 0.3, -0.7, 9),), intent=1)
    payload = encode_robot_message(m)
    assert msgpack.unpackb(payload)["w"] == 4  # an index >= 65536 forces 4-byte indices
    got = decode_robot_message(payload, 2, BIG)
    assert got.time_s == 0.10000000149011612 and got.time_s != 0.1
    assert got.pose[2] == 3.1415927410125732
    assert got.cells.tolist() == [0, 70_000, 5] and got.values.tolist() == [-128, 127, 0]
    assert got.boxes == (BoxSighting(1, f32(0.3), f32(-0.7), 9),)


def test_robot_message_defaults_and_two_byte_indices():
    m = RobotMessage(0, 0, 0.0, (0.0, 0.0, 0.0))
    d = msgpack.unpackb(encode_robot_message(m))
    assert d == {"v": 1, "t": "msg", "s": 0, "k": 0, "ts": 0.0, "p": [0.0, 0.0, 0.0], "w": 2, "c": b"",
                 "q": b"", "b": [], "i": -1}
    got = decode_robot_message(encode_robot_message(m), 0, LIMITS)
    assert got.cells.size == 0 and got.values.size == 0 and got.boxes == () and got.intent == -1
    m2 = replace(m, cells=np.array([65535], np.uint32), values=np.array([1], np.int8))
    assert msgpack.unpackb(encode_robot_message(m2))["w"] == 2


@pytest.mark.parametrize("wrap", [bytes, bytearray, memoryview])
def test_decode_accepts_bytes_like(wrap):
    got = decode_robot_message(wrap(pack(valid_msg_dict())), 1, LIMITS)
    assert isinstance(got, RobotMessage) and got.cells.tolist() == [3, 9999] and got.values.tolist() == [-5, 100]


def test_decoded_arrays_do_not_alias_the_payload():
    got = decode_robot_message(pack(valid_msg_dict()), 1, LIMITS)
    got.values[0] = 1  # writable copy
    assert got.values.tolist() == [1, 100]


# --- 2. size budget --------------------------------------------------------------------------------------

def _with_cells(m: RobotMessage, n: int, n_cells: int, rng) -> RobotMessage:
    # distinct cells where the map has enough (max_cells_within counts what fits, not what the map holds)
    cells = rng.choice(n_cells, size=n, replace=n > n_cells).astype(np.uint32)
    if n and n_cells > 65536:
        cells[0] = n_cells - 1  # 4-byte indices, as max_cells_within assumes for this map
    return replace(m, cells=cells, values=rng.integers(-128, 128, size=n).astype(np.int8))


def _check_budget(m: RobotMessage, budget: int, n_cells: int, rng) -> int:
    n = max_cells_within(m, budget, n_cells)
    full = _with_cells(m, n, n_cells, rng)
    payload = encode_robot_message(full)
    assert len(payload) <= budget, (n, len(payload), budget)
    assert isinstance(decode_robot_message(payload, m.sender, MessageLimits(budget, n_cells, 64, 16)),
                      RobotMessage)
    if n + 1 <= n_cells:  # one more distinct cell would not fit
        assert len(encode_robot_message(_with_cells(m, n + 1, n_cells, rng))) > budget, (n, budget)
    return n


@FAST
@given(m=robot_messages(max_cells=0), budget=st.integers(128, 2000), wide=st.booleans(), data=st.data())
def test_max_cells_within_is_the_largest_count_that_fits(m, budget, wide, data):
    n_cells = data.draw(st.integers(65537, 2**24) if wide else st.integers(1, 65536))
    assume(len(encode_robot_message(m)) <= budget)
    _check_budget(m, budget, n_cells, np.random.default_rng(budget))


@pytest.mark.parametrize("n_cells", [65536, 2**20])
def test_max_cells_within_every_budget_128_to_2000(n_cells):
    m = RobotMessage(3, 2**33, 1234.5, (1.0, -2.0, 3.0), boxes=(BoxSighting(2, 1.0, 1.0, 1000),), intent=2)
    rng = np.random.default_rng(0)
    counts = [_check_budget(m, budget, n_cells, rng) for budget in range(128, 2001)]
    assert counts == sorted(counts)  # monotone in the budget
    width = 2 if n_cells <= 65536 else 4
    # both bin-header steps (content past 255 bytes) are crossed in this range
    assert counts[-1] > 255 and any(width * c > 255 for c in counts) and counts[0] > 0


def test_max_cells_within_600_byte_budget_concrete():
    m = RobotMessage(0, 0, 0.0, (0.0, 0.0, 0.0))
    base = len(encode_robot_message(m))
    assert base == 59
    # (width + 1) bytes per cell, plus one header byte once the index bin passes 255 bytes (the value bin
    # stays under 256 here): 59 + 3 * 180 + 1 = 600 and 59 + 5 * 108 + 1 = 600
    assert max_cells_within(m, 600, 10_000) == 180
    assert max_cells_within(m, 600, 100_000) == 108
    assert max_cells_within(m, 599, 100_000) == 107


def test_max_cells_within_header_alone_over_budget_is_zero():
    m = RobotMessage(0, 0, 0.0, (0.0, 0.0, 0.0))
    assert max_cells_within(m, len(encode_robot_message(m)) - 1, 1000) == 0
    assert max_cells_within(m, len(encode_robot_message(m)), 1000) == 0
    assert max_cells_within(m, len(encode_robot_message(m)) + 3, 1000) == 1


# --- 3. rejections ---------------------------------------------------------------------------------------

NAN, INF = float("nan"), float("inf")


def test_valid_dict_is_accepted():
    got = decode_robot_message(pack(valid_msg_dict()), 1, LIMITS)
    assert isinstance(got, RobotMessage)
    assert (got.sender, got.tick, got.time_s, got.pose, got.intent) == (1, 7, 1.5, (1.0, 2.0, 0.5), 0)
    assert got.boxes == (BoxSighting(0, 1.0, 2.0, 3),)


def _without(key):
    d = valid_msg_dict()
    del d[key]
    return d


@pytest.mark.parametrize("d, expected", [
    (valid_msg_dict(v=2), "version"),
    (valid_msg_dict(v=0), "version"),
    (valid_msg_dict(v="1"), "version"),
    (_without("v"), "version"),
    (valid_msg_dict(t="action"), "kind"),
    (valid_msg_dict(t=b"msg"), "kind"),
    (_without("t"), "kind"),
    (_without("i"), "missing_field"),
    (_without("c"), "missing_field"),
    (valid_msg_dict(zz=1), "unknown_field"),
    (valid_msg_dict(s="1"), "type"),
    (valid_msg_dict(s=True), "type"),
    (valid_msg_dict(s=1.0), "type"),
    (valid_msg_dict(k=7.0), "type"),
    (valid_msg_dict(ts="now"), "type"),
    (valid_msg_dict(ts=None), "type"),
    (valid_msg_dict(p=[1.0, "2", 0.0]), "type"),
    (valid_msg_dict(p=[1.0, True, 0.0]), "type"),
    (valid_msg_dict(c=[3, 9999]), "type"),
    (valid_msg_dict(q="ab"), "type"),
    (valid_msg_dict(b="none"), "type"),
    (valid_msg_dict(b=[[0, "x", 2.0, 3]]), "type"),
    (valid_msg_dict(i=None), "type"),
    (valid_msg_dict(p=[NAN, 0.0, 0.0]), "non_finite"),
    (valid_msg_dict(p=[0.0, INF, 0.0]), "non_finite"),
    (valid_msg_dict(p=[0.0, 0.0, -INF]), "non_finite"),
    (valid_msg_dict(ts=NAN), "non_finite"),
    (valid_msg_dict(ts=INF), "non_finite"),
    (valid_msg_dict(b=[[0, NAN, 2.0, 3]]), "non_finite"),
    (valid_msg_dict(b=[[0, 1.0, INF, 3]]), "non_finite"),
    (valid_msg_dict(c=np.array([3, 10_000], "<u2").tobytes()), "out_of_range"),
    (valid_msg_dict(w=4, c=np.array([3, 2**20], "<u4").tobytes()), "out_of_range"),
    (valid_msg_dict(w=3, c=b"abcdef"), "out_of_range"),
    (valid_msg_dict(w=1), "out_of_range"),
    (valid_msg_dict(s=4, ), "out_of_range"),
    (valid_msg_dict(s=-1), "out_of_range"),
    (valid_msg_dict(k=-1), "out_of_range"),
    (valid_msg_dict(k=2**40 + 1), "out_of_range"),
    (valid_msg_dict(i=3), "out_of_range"),
    (valid_msg_dict(i=-2), "out_of_range"),
    (valid_msg_dict(b=[[3, 1.0, 2.0, 3]]), "out_of_range"),
    (valid_msg_dict(b=[[-1, 1.0, 2.0, 3]]), "out_of_range"),
    (valid_msg_dict(b=[[0, 1.0, 2.0, -1]]), "out_of_range"),
    (valid_msg_dict(b=[[0.0, 1.0, 2.0, 3]]), "out_of_range"),
    (valid_msg_dict(q=np.array([1], np.int8).tobytes()), "shape"),
    (valid_msg_dict(q=np.array([1, 2, 3], np.int8).tobytes()), "shape"),
    (valid_msg_dict(c=b"\x01\x00\x02"), "shape"),
    (valid_msg_dict(w=4), "shape"),  # 4 bytes of cells read as one 4-byte index, but two values
    (valid_msg_dict(p=[1.0, 2.0]), "shape"),
    (valid_msg_dict(p=[1.0, 2.0, 3.0, 4.0]), "shape"),
    (valid_msg_dict(p=1.0), "shape"),
    (valid_msg_dict(b=[[0, 1.0, 2.0, 3]] * 4), "shape"),
    (valid_msg_dict(b=[[0, 1.0, 2.0]]), "shape"),
    (valid_msg_dict(b=[5]), "shape"),
])
def test_robot_message_rejections(d, expected):
    assert reason(decode_robot_message(pack(d), 1, LIMITS)) == expected


def test_boundaries_are_accepted():
    d = valid_msg_dict(c=np.array([0, 9999], "<u2").tobytes(), s=3, i=2, k=2**40,
                       b=[[2, 0.0, 0.0, 0]] * 3)
    got = decode_robot_message(pack(d), 3, LIMITS)
    assert isinstance(got, RobotMessage) and got.cells.tolist() == [0, 9999] and len(got.boxes) == 3
    assert isinstance(decode_robot_message(pack(valid_msg_dict(w=4, c=np.array([1, 9999], "<u4").tobytes())),
                                           1, LIMITS), RobotMessage)


def test_unknown_field_names_the_field_and_missing_field_is_checked_first():
    r = decode_robot_message(pack(valid_msg_dict(zz=1)), 1, LIMITS)
    assert r == Rejected("unknown_field", "zz")
    d = _without("q") | {"zz": 1}
    assert decode_robot_message(pack(d), 1, LIMITS) == Rejected("missing_field", "q")


def test_too_large():
    m = RobotMessage(1, 0, 0.0, (0.0, 0.0, 0.0), np.arange(200, dtype=np.uint32), np.zeros(200, np.int8))
    payload = encode_robot_message(m)
    at = replace(LIMITS, max_bytes=len(payload))
    assert isinstance(decode_robot_message(payload, 1, at), RobotMessage)
    assert reason(decode_robot_message(payload, 1, replace(at, max_bytes=len(payload) - 1))) == "too_large"
    assert reason(decode_robot_message(b"\x00" * 601, 1, LIMITS)) == "too_large"  # size before parsing


@pytest.mark.parametrize("payload", [
    b"", b"\xc1", b"\x81", b"\xff\xff\xff", pack(valid_msg_dict())[:-1], pack(valid_msg_dict()) + b"\x00",
    pack([1, "msg"]), pack(1), pack(None), msgpack.packb({1: 1, "v": 1}),
    b"\xa2\xff\xfe", b"\x81\xa2\xff\xfe\x01",  # invalid UTF-8 string / map key
])
def test_malformed(payload):
    assert reason(decode_robot_message(payload, 1, LIMITS)) == "malformed"


@pytest.mark.parametrize("payload", ["a string", None, 42, [1, 2]])
def test_non_bytes_payload_is_a_type_rejection(payload):
    assert reason(decode_robot_message(payload, 1, LIMITS)) == "type"


def test_spoofed_sender():
    payload = pack(valid_msg_dict(s=2))
    assert isinstance(decode_robot_message(payload, 2, LIMITS), RobotMessage)
    r = decode_robot_message(payload, 1, LIMITS)
    assert reason(r) == "spoofed" and "2" in r.detail and "1" in r.detail
    # an invalid payload is rejected for its own fault first, not as a spoof
    assert reason(decode_robot_message(pack(valid_msg_dict(s=2, ts=NAN)), 1, LIMITS)) == "non_finite"


def test_encoder_output_for_out_of_map_cell_is_rejected():
    m = RobotMessage(0, 0, 0.0, (0.0, 0.0, 0.0), np.array([10_000], np.uint32), np.array([1], np.int8))
    assert reason(decode_robot_message(encode_robot_message(m), 0, LIMITS)) == "out_of_range"


@pytest.mark.parametrize("decode, d", [
    (lambda p: decode_robot_message(p, 1, LIMITS), valid_msg_dict()),
    (lambda p: decode_action(p, 0, 4), {"v": 1, "t": "action", "r": 0, "k": 0, "a": 0}),
    (decode_control, {"v": 1, "t": "control", "n": 0, "c": "stop", "a": {}}),
])
def test_mixed_str_and_bytes_unknown_keys_are_rejected_not_raised(decode, d):
    payload = pack(d | {"zz": 1, b"yy": 2})
    assert reason(decode(payload)) == "type"  # map keys must be strings


@pytest.mark.parametrize("v", [True, 1.0])
def test_version_must_be_the_integer_1(v):
    assert reason(decode_robot_message(pack(valid_msg_dict(v=v)), 1, LIMITS)) == "version"


# --- 4. decoders never raise -----------------------------------------------------------------------------

def _sensor_bundle(robot=0, n_beams=8, n_boxes=3, fill=0.5) -> SensorBundle:
    return SensorBundle(robot, 5, 1.25, np.full(n_beams, fill), np.array([1.0, 2.0, 0.1]), np.array([0.01, 0.0]),
                        0.2, np.array([0.0, -0.1]), np.array([True, False, True][:n_boxes]),
                        np.arange(n_boxes, dtype=float), -np.arange(n_boxes, dtype=float))


def _decoders():
    return [
        (lambda p: decode_robot_message(p, 1, LIMITS), RobotMessage),
        (lambda p: decode_action(p, 0, 4), ActionCommand),
        (lambda p: decode_sensors(p, 0, 8, 3), SensorBundle),
        (decode_control, ControlMessage),
    ]


VALID_PAYLOADS = [
    pack(valid_msg_dict()),
    encode_action(ActionCommand(0, 3, 2)),
    encode_sensors(_sensor_bundle()),
    encode_control(ControlMessage(4, "set_speed", {"v": 0.5, "names": ["a", 1, 2.5, True]})),
]


def _assert_total(payload):
    for decode, kind in _decoders():
        result = decode(payload)
        assert isinstance(result, kind | Rejected), result
        if isinstance(result, Rejected):
            assert result.reason in REASONS


def test_valid_payloads_decode():
    for payload, (decode, kind) in zip(VALID_PAYLOADS, _decoders(), strict=True):
        assert isinstance(decode(payload), kind)


@FAST
@given(st.binary(max_size=700))
def test_arbitrary_bytes_never_raise(payload):
    _assert_total(payload)


@FAST
@given(base=st.sampled_from(VALID_PAYLOADS), data=st.data())
def test_byte_mutations_never_raise(base, data):
    b = bytearray(base)
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "insert", "delete", "truncate"]))
        if not b:
            break
        i = data.draw(st.integers(0, len(b) - 1))
        if op == "flip":
            b[i] = data.draw(st.integers(0, 255))
        elif op == "insert":
            b[i:i] = data.draw(st.binary(min_size=1, max_size=4))
        elif op == "delete":
            del b[i]
        else:
            del b[i:]
    _assert_total(bytes(b))


wire_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text(max_size=8)
    | st.binary(max_size=16),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=3), inner, max_size=3),
    max_leaves=8)


@FAST
@given(base=st.sampled_from(VALID_PAYLOADS), data=st.data())
def test_field_mutations_never_raise(base, data):
    d = msgpack.unpackb(base)
    for _ in range(data.draw(st.integers(1, 3))):
        op = data.draw(st.sampled_from(["replace", "delete", "add"]))
        if op == "add" or not d:
            d[data.draw(st.text(max_size=3))] = data.draw(wire_values)
        else:
            key = data.draw(st.sampled_from(sorted(d)))
            if op == "delete":
                del d[key]
            else:
                d[key] = data.draw(wire_values)
    _assert_total(pack(d))


# --- 5. action, sensors, control -------------------------------------------------------------------------

@FAST
@given(n_robots=st.integers(1, 100), data=st.data())
def test_action_round_trip(n_robots, data):
    a = ActionCommand(data.draw(st.integers(0, n_robots - 1)), data.draw(st.integers(0, 2**40)),
                      data.draw(st.integers(0, 4)))
    assert decode_action(encode_action(a), a.robot, n_robots) == a


@pytest.mark.parametrize("cmd, owner, expected", [
    (ActionCommand(1, 0, 5), 1, "out_of_range"),
    (ActionCommand(1, 0, -1), 1, "out_of_range"),
    (ActionCommand(4, 0, 0), 4, "out_of_range"),  # robot id >= n_robots
    (ActionCommand(1, -1, 0), 1, "out_of_range"),
    (ActionCommand(1, 0, True), 1, "type"),
    (ActionCommand(1, 0, 2.0), 1, "type"),
    (ActionCommand(2, 0, 0), 1, "spoofed"),
])
def test_action_rejections(cmd, owner, expected):
    assert reason(decode_action(encode_action(cmd), owner, 4)) == expected


def test_action_other_rejections():
    good = {"v": 1, "t": "action", "r": 0, "k": 0, "a": 0}
    assert decode_action(pack(good), 0, 1) == ActionCommand(0, 0, 0)
    assert reason(decode_action(pack(good | {"t": "msg"}), 0, 1)) == "kind"
    assert reason(decode_action(pack(good | {"v": 9}), 0, 1)) == "version"
    assert reason(decode_action(pack(good | {"x": 0}), 0, 1)) == "unknown_field"
    assert reason(decode_action(pack({k: v for k, v in good.items() if k != "a"}), 0, 1)) == "missing_field"
    assert reason(decode_action(pack(good | {"pad": "x" * 300}), 0, 1)) == "too_large"


def _bundle_equal(a: SensorBundle, b: SensorBundle) -> None:
    assert (a.robot, a.tick, a.time_s, a.gyro_radps) == (b.robot, b.tick, b.time_s, b.gyro_radps)
    for name in ("lidar_m", "odom_pose", "odom_delta", "accel_mps2", "box_range_m", "box_bearing_rad"):
        x, y = getattr(a, name), np.asarray(getattr(b, name), dtype=np.float64)
        assert x.dtype == np.float64 and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name  # bit-exact, -0.0 included
    assert a.box_visible.dtype == bool
    np.testing.assert_array_equal(a.box_visible, b.box_visible)


any_finite = st.floats(allow_nan=False, allow_infinity=False)


@FAST
@given(n_beams=st.integers(0, 64), n_boxes=st.integers(0, 8), data=st.data())
def test_sensor_round_trip_float64(n_beams, n_boxes, data):
    def arr(n):
        return np.array(data.draw(st.lists(any_finite, min_size=n, max_size=n)), dtype=np.float64).reshape(n)

    s = SensorBundle(data.draw(st.integers(0, 2**31)), data.draw(st.integers(0, 2**40)), data.draw(any_finite),
                     arr(n_beams), arr(3), arr(2), data.draw(any_finite), arr(2),
                     np.array(data.draw(st.lists(st.booleans(), min_size=n_boxes, max_size=n_boxes)), bool)
                     .reshape(n_boxes), arr(n_boxes), arr(n_boxes))
    got = decode_sensors(encode_sensors(s), s.robot, n_beams, n_boxes)
    assert isinstance(got, SensorBundle), got
    _bundle_equal(got, s)


def test_sensor_round_trip_keeps_float64_bits():
    s = _sensor_bundle(fill=0.1)
    got = decode_sensors(encode_sensors(s), 0, 8, 3)
    assert got.lidar_m[0] == 0.1  # not float32-rounded
    assert got.box_visible.tolist() == [True, False, True]
    assert got.time_s == 1.25 and got.gyro_radps == 0.2
    _bundle_equal(got, s)


@pytest.mark.parametrize("bundle, owner, n_beams, expected", [
    (_sensor_bundle(n_beams=7), 0, 8, "shape"),
    (_sensor_bundle(n_beams=9), 0, 8, "shape"),
    (_sensor_bundle(fill=float("nan")), 0, 8, "non_finite"),
    (_sensor_bundle(fill=float("inf")), 0, 8, "non_finite"),
    (_sensor_bundle(robot=1), 0, 8, "spoofed"),
    (replace(_sensor_bundle(), box_range_m=np.zeros(2)), 0, 8, "shape"),
    (replace(_sensor_bundle(), box_visible=np.array([1, 2, 0], np.uint8)), 0, 8, "shape"),
    (replace(_sensor_bundle(), box_visible=np.array([True, False])), 0, 8, "shape"),
    (replace(_sensor_bundle(), odom_pose=np.array([0.0, 0.0, float("nan")])), 0, 8, "non_finite"),
    (replace(_sensor_bundle(), time_s=float("inf")), 0, 8, "non_finite"),
    (replace(_sensor_bundle(), gyro_radps=float("nan")), 0, 8, "non_finite"),
    (replace(_sensor_bundle(), tick=-1), 0, 8, "out_of_range"),
])
def test_sensor_rejections(bundle, owner, n_beams, expected):
    assert reason(decode_sensors(encode_sensors(bundle), owner, n_beams, 3)) == expected


def test_sensor_rejections_name_the_first_bad_reading_in_order():
    d = msgpack.unpackb(encode_sensors(_sensor_bundle()))
    nan_lidar = np.full(8, float("nan")).tobytes()
    assert decode_sensors(pack(d | {"lidar_m": nan_lidar, "box_range_m": b"x"}), 0, 8, 3).detail == "lidar_m"
    assert decode_sensors(pack(d | {"odom_pose": b"x", "accel_mps2": nan_lidar[:16]}), 0, 8, 3).detail == "odom_pose"
    got = decode_sensors(pack(d | {"accel_mps2": np.array([0.0, float("inf")]).tobytes()}), 0, 8, 3)
    assert (got.reason, got.detail) == ("non_finite", "accel_mps2")


def test_sensor_rejections_type_and_size():
    d = msgpack.unpackb(encode_sensors(_sensor_bundle()))
    assert reason(decode_sensors(pack(d | {"g": "x"}), 0, 8, 3)) == "type"
    assert reason(decode_sensors(pack(d | {"lidar_m": [0.5] * 8}), 0, 8, 3)) == "type"
    assert reason(decode_sensors(pack(d | {"t": "msg"}), 0, 8, 3)) == "kind"
    big = _sensor_bundle(n_beams=400)
    assert isinstance(decode_sensors(encode_sensors(big), 0, 400, 3), SensorBundle)
    assert reason(decode_sensors(encode_sensors(big), 0, 8, 3)) == "too_large"


arg_names = st.from_regex(r"[a-z][a-z0-9_]{0,31}", fullmatch=True)
scalars = st.booleans() | st.integers(-2**63, 2**63 - 1) | any_finite | st.text(max_size=16)
arg_values = scalars | st.lists(scalars, max_size=6)


@FAST
@given(seq=st.integers(0, 2**62), command=arg_names,
       args=st.dictionaries(arg_names, arg_values, max_size=16))
def test_control_round_trip(seq, command, args):
    c = ControlMessage(seq, command, args)
    payload = encode_control(c)
    assume(len(payload) <= 4096)
    got = decode_control(payload)
    assert got == c
    assert {k: type(v) for k, v in got.args.items()} == {k: type(v) for k, v in args.items()}


def test_control_boundaries_accepted():
    args = {f"a{i}": i for i in range(16)}
    assert decode_control(encode_control(ControlMessage(0, "a" * 32, args))) == ControlMessage(0, "a" * 32, args)
    c = ControlMessage(2**62, "x", {"s": "y" * 256, "l": [0] * 256})
    assert decode_control(encode_control(c)) == c


@pytest.mark.parametrize("c, expected", [
    (ControlMessage(0, "Stop"), "out_of_range"),
    (ControlMessage(0, ""), "out_of_range"),
    (ControlMessage(0, "1go"), "out_of_range"),
    (ControlMessage(0, "_go"), "out_of_range"),
    (ControlMessage(0, "go-now"), "out_of_range"),
    (ControlMessage(0, "go now"), "out_of_range"),
    (ControlMessage(0, "a" * 33), "out_of_range"),
    (ControlMessage(-1, "go"), "out_of_range"),
    (ControlMessage(2**62 + 1, "go"), "out_of_range"),
    (ControlMessage(True, "go"), "type"),
    (ControlMessage(0, b"go"), "type"),
    (ControlMessage(0, "go", {f"a{i}": i for i in range(17)}), "shape"),
    (ControlMessage(0, "go", {"l": [1, [2]]}), "type"),
    (ControlMessage(0, "go", {"l": [[]]}), "type"),
    (ControlMessage(0, "go", {"d": {"x": 1}}), "type"),
    (ControlMessage(0, "go", {"l": [{"x": 1}]}), "type"),
    (ControlMessage(0, "go", {"n": None}), "type"),
    (ControlMessage(0, "go", {"b": b"raw"}), "type"),
    (ControlMessage(0, "go", {"s": "y" * 257}), "type"),
    (ControlMessage(0, "go", {"l": [0] * 257}), "type"),
    (ControlMessage(0, "go", {"Bad": 1}), "type"),
    (ControlMessage(0, "go", {"x": float("nan")}), "non_finite"),
    (ControlMessage(0, "go", {"x": [1.0, float("-inf")]}), "non_finite"),
    (ControlMessage(0, "go", {"x": "z" * 2000, "y": "z" * 2100}), "too_large"),
    (ControlMessage(0, "go", []), "type"),
])
def test_control_rejections(c, expected):
    assert reason(decode_control(encode_control(c))) == expected


def test_control_other_rejections():
    good = {"v": 1, "t": "control", "n": 0, "c": "go", "a": {}}
    assert decode_control(pack(good)) == ControlMessage(0, "go", {})
    assert reason(decode_control(pack(good | {"t": "action"}))) == "kind"
    assert reason(decode_control(pack(good | {"v": 2}))) == "version"
    assert reason(decode_control(pack({k: v for k, v in good.items() if k != "a"}))) == "missing_field"
    assert reason(decode_control(pack(good | {"extra": 1}))) == "unknown_field"
    assert reason(decode_control(pack(good | {"a": {b"key": 1}}))) == "type"  # bytes argument name


@pytest.mark.parametrize("c", [ControlMessage(0, "stop\n"), ControlMessage(0, "stop", {"x\n": 1})])
def test_control_word_with_trailing_newline_is_rejected(c):
    assert isinstance(decode_control(encode_control(c)), Rejected)


def test_reasons_are_the_documented_set():
    assert set(REASONS) == {"too_large", "malformed", "version", "kind", "missing_field", "unknown_field", "type",
                            "shape", "non_finite", "out_of_range", "spoofed", "tick_window", "queue_overflow"}
    assert messages.PROTOCOL_VERSION == 1 and messages.N_ACTIONS == 5
