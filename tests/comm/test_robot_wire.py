"""The compiled robot-message writer (byte for byte what msgpack writes, and its size rule) and reader (the
decoder's answer for every payload)."""

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zenfleet.comm.messages import (
    PROTOCOL_VERSION,
    BoxSighting,
    MessageLimits,
    Rejected,
    RobotMessage,
    decode_robot_message,
)
from zenfleet.comm.robot_wire import (
    cells_within,
    encode_robot_message,
    max_cells_within,
    max_message_bytes,
    read_robot_message,
)

FAST = settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
INT64 = st.integers(-2**63, 2**63 - 1)
# within float32's range (msgpack refuses to pack a larger finite number as float32; ours would write inf)
FLOATS = st.floats(-3.4e38, 3.4e38) | st.sampled_from([float("inf"), -float("inf"), -1e-46, 2.0**-149])


def msgpack_reference(m: RobotMessage, width: int) -> bytes:
    """The message as msgpack itself writes the map (the layout robot_wire promises, in its key order)."""
    raw = np.asarray(m.cells, dtype="<u2" if width == 2 else "<u4").tobytes()
    return msgpack.packb({"v": PROTOCOL_VERSION, "t": "msg", "s": m.sender, "k": m.tick, "ts": m.time_s,
                          "p": list(m.pose), "w": width, "b": [list(b) for b in m.boxes], "i": m.intent, "c": raw,
                          "q": np.asarray(m.values, dtype=np.int8).tobytes()}, use_bin_type=True,
                         use_single_float=True)


# every boundary of msgpack's integer forms, and around them
BOUNDARIES = sorted({b + d for b in (0, 2**7, 2**8, 2**15, 2**16, 2**31, 2**32, 2**63 - 1, -32, -33, -128, -129,
                                     -2**15, -2**31, -2**63) for d in (-1, 0, 1) if -2**63 <= b + d < 2**63})


@st.composite
def messages(draw):
    n_cells = draw(st.integers(0, 400))
    wide = draw(st.booleans())
    cells = draw(st.lists(st.integers(0, 2**32 - 1 if wide else 65535), min_size=n_cells, max_size=n_cells))
    values = draw(st.lists(st.integers(-128, 127), min_size=n_cells, max_size=n_cells))
    ints = INT64 | st.sampled_from(BOUNDARIES)
    boxes = tuple(BoxSighting(draw(ints), draw(FLOATS), draw(FLOATS), draw(ints))
                  for _ in range(draw(st.integers(0, 18))))  # past 15: an array16 header
    return RobotMessage(draw(ints), draw(ints), draw(FLOATS), (draw(FLOATS), draw(FLOATS), draw(FLOATS)),
                        np.array(cells, dtype=np.uint32), np.array(values, dtype=np.int8), boxes, draw(ints))


@FAST
@given(messages())
def test_bytes_are_msgpacks_own(m):
    width = 2 if len(m.cells) == 0 or int(m.cells.max()) < 65536 else 4
    assert encode_robot_message(m) == msgpack_reference(m, width)


@pytest.mark.parametrize("v", BOUNDARIES)
def test_every_integer_form(v):
    m = RobotMessage(v, v, 0.0, (0.0, 0.0, 0.0), boxes=(BoxSighting(v, 1.0, 2.0, v),), intent=v)
    assert encode_robot_message(m) == msgpack_reference(m, 2)


def test_nan_travels_as_a_float32_nan():
    m = RobotMessage(0, 0, float("nan"), (float("nan"), 0.0, 0.0))
    d = msgpack.unpackb(encode_robot_message(m))
    assert np.isnan(d["ts"]) and np.isnan(d["p"][0])


@FAST
@given(budget=st.integers(0, 5000), head=st.integers(0, 5000), width=st.sampled_from([2, 4]))
def test_cells_within_is_the_largest_count_that_fits(budget, head, width):
    def size(n):  # a message's length with n cells: the head, two keys, two bin headers and the content
        return head + 4 + (2 if width * n < 256 else 3) + (2 if n < 256 else 3) + (width + 1) * n

    n = cells_within(head, budget, width)
    assert n == 0 or size(n) <= budget
    assert size(n + 1) > budget


def test_max_message_bytes_covers_the_largest_head():
    m = RobotMessage(2**63 - 1, 2**63 - 1, 1.0, (1.0, 1.0, 1.0), boxes=tuple(
        BoxSighting(2**63 - 1, 1.0, 1.0, 2**63 - 1) for _ in range(7)), intent=-2**63)
    n = len(encode_robot_message(m))
    assert max_message_bytes(0, 7) - 8 <= n <= max_message_bytes(0, 7)  # (the bound is within the spare bytes)
    assert max_cells_within(m, n - 1, 10_000) == 0 and max_message_bytes(n - 1, 7) >= n


# --- reading: the compiled reader answers exactly as decode_robot_message --------------------------------

LIMITS = MessageLimits(max_bytes=600, n_cells=10_000, n_robots=8, n_boxes=4)


def same_answer(a, b) -> bool:
    if isinstance(a, Rejected) or isinstance(b, Rejected):
        return a == b
    return (a.sender, a.tick, a.time_s, a.pose, a.boxes, a.intent) == (b.sender, b.tick, b.time_s, b.pose, b.boxes,
                                                                      b.intent) \
        and a.cells.dtype == b.cells.dtype == np.uint32 and a.values.dtype == b.values.dtype == np.int8 \
        and np.array_equal(a.cells, b.cells) and np.array_equal(a.values, b.values)


@st.composite
def valid_payloads(draw):
    k = draw(st.integers(0, 120))
    cells = np.array(draw(st.lists(st.integers(0, LIMITS.n_cells - 1), min_size=k, max_size=k)), dtype=np.uint32)
    boxes = tuple(BoxSighting(draw(st.integers(0, 3)), draw(st.floats(-20, 20)), draw(st.floats(-20, 20)),
                              draw(st.integers(0, 2**40))) for _ in range(draw(st.integers(0, 4))))
    m = RobotMessage(draw(st.integers(0, 7)), draw(st.integers(0, 2**40)), draw(st.floats(0, 1e6)),
                     (draw(st.floats(-10, 10)), draw(st.floats(-10, 10)), draw(st.floats(-4, 4))), cells,
                     np.array(draw(st.lists(st.integers(-128, 127), min_size=k, max_size=k)), dtype=np.int8), boxes,
                     draw(st.integers(-1, 3)))
    return m, encode_robot_message(m)


@FAST
@given(valid_payloads(), st.integers(0, 7))
def test_reader_answers_as_the_decoder_for_messages_robots_write(mp, owner):
    m, payload = mp
    got = read_robot_message(payload, owner, LIMITS)
    assert same_answer(got, decode_robot_message(payload, owner, LIMITS))
    if owner == m.sender and len(payload) <= LIMITS.max_bytes:
        assert isinstance(got, RobotMessage)


@settings(max_examples=600, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(valid_payloads(), st.data())
def test_reader_answers_as_the_decoder_for_damaged_messages(mp, data):
    """Bytes flipped, set, cut or added: whatever the decoder says (a message, or its reason), the reader says."""
    m, payload = mp
    raw = bytearray(payload)
    for _ in range(data.draw(st.integers(1, 3))):
        how = data.draw(st.sampled_from(["flip", "set", "cut", "add"]))
        at = data.draw(st.integers(0, max(len(raw) - 1, 0)))
        if how == "flip" and raw:
            raw[at] ^= 1 << data.draw(st.integers(0, 7))
        elif how == "set" and raw:
            raw[at] = data.draw(st.sampled_from([0x00, 0x7F, 0x80, 0x8B, 0xA1, 0xC0, 0xC3, 0xC4, 0xCA, 0xCB, 0xCC,
                                                 0xCF, 0xD0, 0xD3, 0xDC, 0xFF]))
        elif how == "cut":
            del raw[at:]
        else:
            raw[at:at] = bytes(data.draw(st.lists(st.integers(0, 255), min_size=1, max_size=4)))
    assert same_answer(read_robot_message(bytes(raw), m.sender, LIMITS),
                       decode_robot_message(bytes(raw), m.sender, LIMITS))


def _packed(**change) -> bytes:
    d = {"v": PROTOCOL_VERSION, "t": "msg", "s": 1, "k": 5, "ts": 0.5, "p": [1.0, 2.0, 0.5], "w": 2, "b": [[0, 1.0,
         2.0, 3]], "i": 0, "c": np.array([3, 9], "<u2").tobytes(), "q": np.array([-5, 100], np.int8).tobytes()}
    return msgpack.packb(d | change, use_bin_type=True)


@pytest.mark.parametrize("payload", [
    _packed(), _packed(ts=1), _packed(p=[1, 2, 3]), _packed(b=[[0, 1, 2, 3]]), _packed(s=True), _packed(k=-1),
    _packed(k=2**40 + 1), _packed(k=2**64 - 1), _packed(i=4), _packed(i=-2), _packed(w=3), _packed(w=4),
    _packed(c=np.array([3, 10_000], "<u2").tobytes()), _packed(q=b"\x01"), _packed(ts=float("nan")),
    _packed(p=[1.0, float("inf"), 0.0]), _packed(b=[[0, 1.0, 2.0, -1]]), _packed(b=[[4, 1.0, 2.0, 1]]),
    _packed(b=[[0, 1.0, 2.0, 1]] * 5), _packed(v=2), _packed(t="sensors"), _packed(extra=1), _packed(s=2),
    msgpack.packb(dict(reversed(list(msgpack.unpackb(_packed()).items()))), use_bin_type=True),
    _packed() + b"\x00", b"", b"\x8b", bytearray(_packed()), memoryview(_packed()), b"x" * 601,
], ids=lambda p: str(len(p)))
def test_reader_answers_as_the_decoder_for_other_layouts(payload):
    """Any msgpack writer's messages, and wrong ones: the decoder's answer, whichever path gives it."""
    assert same_answer(read_robot_message(payload, 1, LIMITS), decode_robot_message(payload, 1, LIMITS))
