"""The robot message's bytes, written and read by compiled code: the one encoder, and the fast decoder.

A robot message is a msgpack map of 11 entries, in this order: v (version), t ("msg"), s (sender), k (tick),
ts (time, float32), p (pose, 3 float32), w (cell index width, 2 or 4), b (box sightings: [box, x, y, age],
x and y float32), i (intent), c (cell indices, little-endian, w bytes each) and q (int8 values). Numbers take
msgpack's shortest form, exactly as msgpack.packb(..., use_single_float=True) writes them (the tests hold it
to that; integers are int64, and a finite float beyond float32's range is written as inf, which receivers
reject, where msgpack would raise), so any msgpack reader decodes them. read_robot_message reads that layout
and hands anything else to messages.decode_robot_message, which defines what is valid and why not. Kept apart
from messages.py so that processes that never see a robot message (the world, the router, the operator's
CLI) never import numba."""

from __future__ import annotations

import threading

import numpy as np
from numba import njit

from zenfleet.comm.messages import (
    CELL_DTYPES,
    MAX_TICK,
    PROTOCOL_VERSION,
    BoxSighting,
    MessageLimits,
    Rejected,
    RobotMessage,
    decode_robot_message,
)

# Compiled code does not check bounds, so buffers are sized by these (every integer at its longest: 9 bytes)
FIXED_HEAD_MAX_BYTES = 80  # the head without its sightings: a map header, 9 keys, the version (< 128, one byte),
# "msg", sender, tick and intent at 9 bytes, the width, 4 floats: at most 77
SIGHTING_MAX_BYTES = 29  # [box, x, y, age]: an array header, two ints of up to 9 bytes and two floats of 5


def max_message_bytes(budget_bytes: int, n_boxes: int) -> int:
    """The most bytes a message can take for this budget and task (its head alone may exceed the budget)."""
    return max(budget_bytes, FIXED_HEAD_MAX_BYTES + SIGHTING_MAX_BYTES * n_boxes + 8)


@njit(cache=True, nogil=True, inline="always")
def _put_int(buf, n, v):
    """msgpack's shortest encoding of the integer v at buf[n]; returns the new length."""
    if v < -32:
        if v < -32768:
            if v < -2147483648:
                buf[n] = 0xD3
                return _put_be(buf, n + 1, v, 8)
            buf[n] = 0xD2
            return _put_be(buf, n + 1, v, 4)
        if v < -128:
            buf[n] = 0xD1
            return _put_be(buf, n + 1, v, 2)
        buf[n] = 0xD0
        return _put_be(buf, n + 1, v, 1)
    if v < 128:
        buf[n] = v & 0xFF  # positive fixint, or negative fixint (0xe0 | v & 0x1f)
        return n + 1
    if v < 65536:
        if v < 256:
            buf[n] = 0xCC
            return _put_be(buf, n + 1, v, 1)
        buf[n] = 0xCD
        return _put_be(buf, n + 1, v, 2)
    if v < 4294967296:
        buf[n] = 0xCE
        return _put_be(buf, n + 1, v, 4)
    buf[n] = 0xCF
    return _put_be(buf, n + 1, v, 8)


@njit(cache=True, nogil=True, inline="always")
def _put_be(buf, n, v, size):
    """The low `size` bytes of v (two's complement), big-endian."""
    for j in range(size):
        buf[n + j] = (v >> (8 * (size - 1 - j))) & 0xFF
    return n + size


@njit(cache=True, nogil=True, inline="always")
def _put_f32(buf, n, x, f32):
    """0xca and x rounded to float32, big-endian (`f32`: a 1-element float32 scratch array)."""
    f32[0] = x
    bits = f32.view(np.uint32)[0]
    buf[n] = 0xCA
    return _put_be(buf, n + 1, np.int64(bits), 4)


@njit(cache=True, nogil=True, inline="always")
def _put_key(buf, n, a, b):
    """A key of one letter (b == 0) or two: a fixstr."""
    if b == 0:
        buf[n], buf[n + 1] = 0xA1, a
        return n + 2
    buf[n], buf[n + 1], buf[n + 2] = 0xA2, a, b
    return n + 3


@njit(cache=True, nogil=True, inline="always")
def _put_bin_header(buf, n, size):
    """msgpack's header of a bin of `size` bytes (size < 65536)."""
    if size < 256:
        buf[n], buf[n + 1] = 0xC4, size
        return n + 2
    buf[n], buf[n + 1], buf[n + 2] = 0xC5, size >> 8, size & 0xFF
    return n + 3


@njit(cache=True, nogil=True)
def write_head(buf, version, sender, tick, time_s, pose, box_ids, box_x, box_y, box_age, n_boxes, intent, width,
               f32):
    """Every field before the map cells (the first 9 of 11) into buf from 0; returns its length. The sightings
    are box_*[:n_boxes]. (The version is an argument: a constant would be frozen into numba's cache.)"""
    buf[0] = 0x80 | 11  # fixmap of 11 entries
    n = _put_key(buf, 1, 118, 0)  # "v"
    n = _put_int(buf, n, version)
    n = _put_key(buf, n, 116, 0)  # "t": "msg"
    buf[n], buf[n + 1], buf[n + 2], buf[n + 3] = 0xA3, 109, 115, 103
    n = _put_key(buf, n + 4, 115, 0)  # "s"
    n = _put_int(buf, n, sender)
    n = _put_key(buf, n, 107, 0)  # "k"
    n = _put_int(buf, n, tick)
    n = _put_key(buf, n, 116, 115)  # "ts"
    n = _put_f32(buf, n, time_s, f32)
    n = _put_key(buf, n, 112, 0)  # "p"
    buf[n] = 0x93
    n += 1
    for j in range(3):
        n = _put_f32(buf, n, pose[j], f32)
    n = _put_key(buf, n, 119, 0)  # "w"
    n = _put_int(buf, n, width)
    n = _put_key(buf, n, 98, 0)  # "b"
    if n_boxes < 16:
        buf[n] = 0x90 | n_boxes
        n += 1
    else:
        buf[n] = 0xDC
        n = _put_be(buf, n + 1, n_boxes, 2)
    for j in range(n_boxes):
        buf[n] = 0x94
        n = _put_int(buf, n + 1, box_ids[j])
        n = _put_f32(buf, n, box_x[j], f32)
        n = _put_f32(buf, n, box_y[j], f32)
        n = _put_int(buf, n, box_age[j])
    n = _put_key(buf, n, 105, 0)  # "i"
    return _put_int(buf, n, intent)


@njit(cache=True, nogil=True)
def write_cells(buf, n, cells, values, count, width):
    """The last two fields after a head of n bytes: cells[:count] (width bytes each, little-endian) and
    values[:count] (int8); returns the message's length."""
    n = _put_key(buf, n, 99, 0)  # "c"
    n = _put_bin_header(buf, n, width * count)
    for j in range(count):
        c = cells[j]
        for b in range(width):
            buf[n + b] = (c >> (8 * b)) & 0xFF
        n += width
    n = _put_key(buf, n, 113, 0)  # "q"
    n = _put_bin_header(buf, n, count)
    for j in range(count):
        buf[n + j] = values[j] & 0xFF
    return n + count


@njit(cache=True, nogil=True)
def write_heads(rows, version, ids, ticks, dt_s, odom, intents, seen_tick, box_xy, width, budget_bytes, out, lengths,
                max_cells):
    """The head of the message of each robot row rows[k] this tick into out[k]: its id, tick and time, odometry
    pose and intent (of row r), and the boxes it knows of with the age of each belief (a negative seen tick:
    unknown). lengths[k]: the head's length; max_cells[k]: how many cells fit after it within the budget."""
    n_boxes = seen_tick.shape[1]
    box_ids = np.empty(n_boxes, dtype=np.int64)
    box_x, box_y = np.empty(n_boxes), np.empty(n_boxes)
    box_age = np.empty(n_boxes, dtype=np.int64)
    f32 = np.zeros(1, dtype=np.float32)
    for k in range(len(rows)):
        r = rows[k]
        t = ticks[r]
        m = 0
        for b in range(n_boxes):
            if seen_tick[r, b] >= 0:
                box_ids[m], box_x[m], box_y[m], box_age[m] = b, box_xy[r, b, 0], box_xy[r, b, 1], t - seen_tick[r, b]
                m += 1
        lengths[k] = write_head(out[k], version, ids[r], t, t * dt_s, odom[r], box_ids, box_x, box_y, box_age, m,
                                intents[r], width, f32)
        max_cells[k] = cells_within(lengths[k], budget_bytes, width)


@njit(cache=True, nogil=True)
def write_all_cells(out, lengths, cells, values, counts, width):
    """write_cells of row k's cells[k, :counts[k]] and values after its head (out[k], lengths[k] long); lengths
    become the messages' lengths."""
    for k in range(len(counts)):
        lengths[k] = write_cells(out[k], lengths[k], cells[k], values[k], counts[k], width)


@njit(cache=True, nogil=True)
def cells_within(head_bytes, budget_bytes, width):
    """How many cells a message whose head (write_head) has `head_bytes` can carry within the budget."""
    base = head_bytes + 8  # two one-letter keys and two empty bins, 2 bytes each
    n = max(0, (budget_bytes - base) // (width + 1))
    while n > 0 and _size(base, n, width) > budget_bytes:
        n -= 1
    return n


@njit(cache=True, nogil=True, inline="always")
def _size(base, n, width):
    """A message's length with n cells: each bin header grows from 2 to 3 bytes past 255 bytes of content."""
    return base + (width + 1) * n + (1 if width * n > 255 else 0) + (1 if n > 255 else 0)


def cell_width(n_cells: int) -> int:
    """Bytes per cell index on the wire for a map of n_cells."""
    return 2 if n_cells <= 65536 else 4


def encode_robot_message(m: RobotMessage) -> bytes:
    """A message's bytes (2-byte cell indices unless one needs 4)."""
    width = 2 if (len(m.cells) == 0 or int(m.cells.max()) < 65536) else 4
    return _encode(m, m.cells, m.values, width)


def max_cells_within(m: RobotMessage, budget_bytes: int, n_cells: int) -> int:
    """How many map cells fit in `m` (its other fields as they are) within `budget_bytes`, for a map of
    `n_cells` cells (2-byte indices up to 65536 cells, else 4)."""
    width = cell_width(n_cells)
    head = len(_encode(m, np.zeros(0), np.zeros(0), width)) - 8  # less the two empty bins and their keys
    return cells_within(head, budget_bytes, width)


def _encode(m: RobotMessage, cells: np.ndarray, values: np.ndarray, width: int) -> bytes:
    n_boxes = len(m.boxes)
    buf = np.zeros(max_message_bytes(0, n_boxes) + (width + 1) * len(cells) + 2, dtype=np.uint8)
    n = write_head(buf, PROTOCOL_VERSION, m.sender, m.tick, float(m.time_s), np.asarray(m.pose, dtype=np.float64),
                   np.array([b.box for b in m.boxes], dtype=np.int64),
                   np.array([b.x_m for b in m.boxes], dtype=np.float64),
                   np.array([b.y_m for b in m.boxes], dtype=np.float64),
                   np.array([b.age_ticks for b in m.boxes], dtype=np.int64), n_boxes, m.intent, width,
                   np.zeros(1, dtype=np.float32))
    n = write_cells(buf, n, np.asarray(cells, dtype=np.int64), np.asarray(values, dtype=np.int64), len(cells), width)
    return buf[:n].tobytes()


# --- reading ---------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True, inline="always")
def _get_be(buf, n, size):
    """The unsigned big-endian integer of buf[n:n + size]."""
    v = 0
    for j in range(size):
        v = (v << 8) | np.int64(buf[n + j])
    return v


@njit(cache=True, nogil=True, inline="always")
def _get_int(buf, n, end):
    """(next offset, value) of the msgpack integer at buf[n], or (-1, 0) if there is none there or it is too
    large for int64 (decode_robot_message then decides: out of range, or a box age it accepts)."""
    if n >= end:
        return -1, 0
    tag = np.int64(buf[n])
    if tag < 0x80:
        return n + 1, tag
    if tag >= 0xE0:
        return n + 1, tag - 256
    sizes = (1, 2, 4, 8)
    if 0xCC <= tag <= 0xCF:  # unsigned
        size = sizes[tag - 0xCC]
        if n + 1 + size > end or (size == 8 and buf[n + 1] >= 0x80):
            return -1, 0
        return n + 1 + size, _get_be(buf, n + 1, size)
    if 0xD0 <= tag <= 0xD3:  # signed
        size = sizes[tag - 0xD0]
        if n + 1 + size > end:
            return -1, 0
        v = _get_be(buf, n + 1, size)
        if size < 8 and v >= (1 << (8 * size - 1)):
            v -= 1 << (8 * size)
        return n + 1 + size, v
    return -1, 0


@njit(cache=True, nogil=True, inline="always")
def _get_float(buf, n, end, f32, f64):
    """(next offset, value) of the msgpack float (32 or 64 bits) at buf[n], or (-1, 0.0) if none is there."""
    if n + 5 <= end and buf[n] == 0xCA:
        f32.view(np.uint32)[0] = np.uint32(_get_be(buf, n + 1, 4))
        return n + 5, np.float64(f32[0])
    if n + 9 <= end and buf[n] == 0xCB:
        f64.view(np.uint64)[0] = np.uint64(_get_be(buf, n + 1, 8))
        return n + 9, f64[0]
    return -1, 0.0


@njit(cache=True, nogil=True, inline="always")
def _get_key(buf, n, end, a, b):
    """The offset after the key of one letter (b == 0) or two at buf[n], or -1 if another is there."""
    if b == 0:
        return n + 2 if n + 2 <= end and buf[n] == 0xA1 and buf[n + 1] == a else -1
    return n + 3 if n + 3 <= end and buf[n] == 0xA2 and buf[n + 1] == a and buf[n + 2] == b else -1


@njit(cache=True, nogil=True, inline="always")
def _get_bin(buf, n, end):
    """(offset of the content, its length) of the bin at buf[n], or (-1, 0)."""
    if n + 2 <= end and buf[n] == 0xC4:
        size = np.int64(buf[n + 1])
        return (n + 2, size) if n + 2 + size <= end else (-1, 0)
    if n + 3 <= end and buf[n] == 0xC5:
        size = _get_be(buf, n + 1, 2)
        return (n + 3, size) if n + 3 + size <= end else (-1, 0)
    if n + 5 <= end and buf[n] == 0xC6:
        size = _get_be(buf, n + 1, 4)
        return (n + 5, size) if n + 5 + size <= end else (-1, 0)
    return -1, 0


@njit(cache=True, nogil=True)
def read_message(buf, version, max_tick, n_robots, n_boxes, n_cells, ints, floats):
    """Read a robot message written in this module's layout (the keys in order), checking each rule that
    messages.decode_robot_message checks. True: it is one, valid (the sender is not compared with the key
    here) and its fields are in ints[:8] (sender, tick, width, cells offset, cell count, values offset,
    sightings, intent) and floats[:4] (time, pose), then per sighting k ints[8 + 2k:] (box, age) and
    floats[4 + 2k:] (x, y). False: let decode_robot_message decide (another layout, or something wrong: it
    names the reason). (Two output arrays: each argument costs the call a little.)"""
    end = len(buf)
    f32, f64 = np.zeros(1, dtype=np.float32), np.zeros(1, dtype=np.float64)
    if end < 1 or buf[0] != 0x8B:
        return False
    n = _get_key(buf, 1, end, 118, 0)  # "v"
    if n < 0:
        return False
    n, v = _get_int(buf, n, end)
    if n < 0 or v != version:
        return False
    n = _get_key(buf, n, end, 116, 0)  # "t": "msg"
    if n < 0 or n + 4 > end or buf[n] != 0xA3 or buf[n + 1] != 109 or buf[n + 2] != 115 or buf[n + 3] != 103:
        return False
    n = _get_key(buf, n + 4, end, 115, 0)  # "s"
    if n < 0:
        return False
    n, sender = _get_int(buf, n, end)
    if n < 0 or not 0 <= sender < n_robots:
        return False
    n = _get_key(buf, n, end, 107, 0)  # "k"
    if n < 0:
        return False
    n, tick = _get_int(buf, n, end)
    if n < 0 or not 0 <= tick <= max_tick:
        return False
    n = _get_key(buf, n, end, 116, 115)  # "ts"
    if n < 0:
        return False
    n, floats[0] = _get_float(buf, n, end, f32, f64)
    if n < 0 or not np.isfinite(floats[0]):
        return False
    n = _get_key(buf, n, end, 112, 0)  # "p"
    if n < 0 or n >= end or buf[n] != 0x93:
        return False
    n += 1
    for j in range(3):
        n, floats[1 + j] = _get_float(buf, n, end, f32, f64)
        if n < 0 or not np.isfinite(floats[1 + j]):
            return False
    n = _get_key(buf, n, end, 119, 0)  # "w"
    if n < 0:
        return False
    n, width = _get_int(buf, n, end)
    if n < 0 or (width != 2 and width != 4):
        return False
    n = _get_key(buf, n, end, 98, 0)  # "b"
    if n < 0 or n >= end:
        return False
    if 0x90 <= buf[n] <= 0x9F:
        count = np.int64(buf[n]) - 0x90
        n += 1
    elif buf[n] == 0xDC and n + 3 <= end:
        count = _get_be(buf, n + 1, 2)
        n += 3
    else:
        return False
    if count > n_boxes:
        return False
    for j in range(count):
        if n >= end or buf[n] != 0x94:
            return False
        n, box = _get_int(buf, n + 1, end)
        if n < 0 or not 0 <= box < n_boxes:
            return False
        n, floats[4 + 2 * j] = _get_float(buf, n, end, f32, f64)
        if n < 0 or not np.isfinite(floats[4 + 2 * j]):
            return False
        n, floats[5 + 2 * j] = _get_float(buf, n, end, f32, f64)
        if n < 0 or not np.isfinite(floats[5 + 2 * j]):
            return False
        n, age = _get_int(buf, n, end)
        if n < 0 or age < 0:
            return False
        ints[8 + 2 * j], ints[9 + 2 * j] = box, age
    n = _get_key(buf, n, end, 105, 0)  # "i"
    if n < 0:
        return False
    n, intent = _get_int(buf, n, end)
    if n < 0 or not -1 <= intent < n_boxes:
        return False
    n = _get_key(buf, n, end, 99, 0)  # "c"
    if n < 0:
        return False
    cells_at, cells_len = _get_bin(buf, n, end)
    if cells_at < 0:
        return False
    n = _get_key(buf, cells_at + cells_len, end, 113, 0)  # "q"
    if n < 0:
        return False
    values_at, n_values = _get_bin(buf, n, end)
    if values_at < 0 or values_at + n_values != end or cells_len != width * n_values:
        return False
    for j in range(n_values):
        cell = 0
        for b in range(width):  # little-endian
            cell |= np.int64(buf[cells_at + width * j + b]) << (8 * b)
        if cell >= n_cells:
            return False
    ints[0], ints[1], ints[2], ints[3], ints[4], ints[5], ints[6], ints[7] = (
        sender, tick, width, cells_at, n_values, values_at, count, intent)
    return True


_scratch = threading.local()  # read_message's outputs, one pair per thread


def read_robot_message(payload: bytes, owner: int, limits: MessageLimits) -> RobotMessage | Rejected:
    """decode_robot_message's answer for a payload: read by compiled code where it is in this module's layout
    and valid (every message robots write), by decode_robot_message itself otherwise (it names the reason)."""
    # (bytes as Zenoh hands them over, or a bytearray: a memoryview's len() may count other items than bytes)
    if type(payload) in (bytes, bytearray) and len(payload) <= limits.max_bytes:
        out = getattr(_scratch, "arrays", None)
        if out is None or len(out[0]) < 8 + 2 * limits.n_boxes:
            n = 8 + 2 * max(limits.n_boxes, 16)
            out = _scratch.arrays = (np.zeros(n, dtype=np.int64), np.zeros(n))
        ints, floats = out
        if read_message(np.frombuffer(payload, dtype=np.uint8), PROTOCOL_VERSION, MAX_TICK, limits.n_robots,
                        limits.n_boxes, limits.n_cells, ints, floats):
            sender, tick, width, cells_at, count, values_at, n_boxes, intent = ints[:8].tolist()
            if sender == owner:  # (a spoof: decode_robot_message words the rejection)
                f = floats[:4 + 2 * n_boxes].tolist()
                ids_ages = ints[8:8 + 2 * n_boxes].tolist()
                boxes = tuple([BoxSighting(ids_ages[k], f[4 + k], f[5 + k], ids_ages[k + 1])
                               for k in range(0, 2 * n_boxes, 2)])  # (a list first: a generator costs more)
                return RobotMessage(sender, tick, f[0], (f[1], f[2], f[3]),
                                    np.frombuffer(payload, CELL_DTYPES[width], count, cells_at).astype(np.uint32),
                                    np.frombuffer(payload, np.int8, count, values_at).copy(), boxes, intent)
    return decode_robot_message(payload, owner, limits)


