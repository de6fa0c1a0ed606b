"""Wire messages, defined once: msgpack maps with a version key, validated after decoding.

Decoders never raise into the caller: a bad payload yields a `Rejected(reason)` that the receiver counts.
Keys are short because the robot-to-robot message lives under a ~600-byte budget (SPEC, Communication). The
robot message is written by compiled code (robot_wire.py: its layout, the fields in order), which also reads
that layout; what is valid, and why a payload is not, is decided here (decode_robot_message)."""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from typing import NamedTuple

import msgpack
import numpy as np

from zenfleet.robot_io.actions import N_ACTIONS

PROTOCOL_VERSION = 1
MAX_TICK = 2**40  # the largest tick any message may carry
CELL_DTYPES = {2: np.dtype("<u2"), 4: np.dtype("<u4")}  # cell index bytes on the wire ("w")

# Rejection reasons (the counters' keys).
REASONS = ("too_large", "malformed", "version", "kind", "missing_field", "unknown_field", "type", "shape",
           "non_finite", "out_of_range", "spoofed", "tick_window", "queue_overflow")


@dataclass(frozen=True)
class Rejected:
    reason: str
    detail: str = ""


class _Invalid(Exception):
    def __init__(self, reason: str, detail: str = ""):
        super().__init__(detail)
        self.reason, self.detail = reason, detail


# --- robot -> neighbours ---------------------------------------------------------------------------------

class BoxSighting(NamedTuple):
    """What a robot believes about a box: its position (shared arena frame) and how old that belief is (a
    named tuple: messages carry a few of these every tick, and tuples are cheap to build)."""

    box: int
    x_m: float
    y_m: float
    age_ticks: int


@dataclass(frozen=True)
class RobotMessage:
    """Sent by every robot to its neighbours each control step: who, when, where it thinks it is, what it
    learned (a bounded occupancy-map delta: flat cell indices and quantised log-odds), the boxes it knows
    of, and the box it is working on (-1: none)."""

    sender: int
    tick: int
    time_s: float
    pose: tuple[float, float, float]
    cells: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint32))
    values: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    boxes: tuple[BoxSighting, ...] = ()
    intent: int = -1


@dataclass(frozen=True)
class MessageLimits:
    """What a receiver accepts: the byte budget, the map size and the task size of this run."""

    max_bytes: int
    n_cells: int
    n_robots: int
    n_boxes: int

    @classmethod
    def of_run(cls, cfg) -> MessageLimits:
        """The limits of a run's config (a zenfleet.config.Config)."""
        from zenfleet.grid import arena_grid

        grid = arena_grid(cfg.world)
        return cls(cfg.comm.budget_bytes, grid.nx * grid.ny, cfg.world.n_robots, len(cfg.world.goal_zones))

    @property
    def max_message_bytes(self) -> int:
        """Zenoh's maximum message size for the run's router and clients: twice its largest valid message (a
        report: maps dwarf sensors, actions and robot messages), at least 1 MiB. Anything larger is dropped at
        the router and never reaches a process's memory."""
        return max(1 << 20, 2 * max(report_max_bytes(self.n_robots, self.n_cells), self.max_bytes))


def decode_robot_message(payload: bytes, owner: int, limits: MessageLimits) -> RobotMessage | Rejected:
    """A validated RobotMessage, or Rejected. `owner` is the robot whose key the payload arrived on: a
    message claiming another sender is a spoof."""
    try:
        d = _unpack(payload, limits.max_bytes, "msg", _MSG_KEYS)
        sender = _int(d, "s", 0, limits.n_robots - 1)
        tick = _int(d, "k", 0, MAX_TICK)
        time_s = _float(d, "ts")
        pose = _floats(d, "p", 3)
        width = _int(d, "w", 2, 4)
        if width == 3:
            raise _Invalid("out_of_range", "w must be 2 or 4")
        raw_cells, raw_values = _bytes(d, "c"), _bytes(d, "q")
        if len(raw_cells) != width * len(raw_values):
            raise _Invalid("shape", "cell indices and values differ in count")
        cells = np.frombuffer(raw_cells, dtype=CELL_DTYPES[width]).astype(np.uint32)
        if raw_values and np.maximum.reduce(cells) >= limits.n_cells:  # (ndarray.max's wrapper costs a third more)
            raise _Invalid("out_of_range", "cell index outside the map")
        values = np.frombuffer(raw_values, dtype=np.int8).copy()
        boxes = _boxes(d, limits.n_boxes)
        intent = _int(d, "i", -1, limits.n_boxes - 1)
    except _Invalid as exc:
        return Rejected(exc.reason, exc.detail)
    if sender != owner:
        return Rejected("spoofed", f"sender {sender} on robot {owner}'s key")
    return RobotMessage(sender, tick, time_s, pose, cells, values, boxes, intent)




def _boxes(d: dict, n_boxes: int) -> tuple[BoxSighting, ...]:
    raw = _field(d, "b", list)
    if not raw:
        return ()
    if len(raw) > n_boxes:
        raise _Invalid("shape", "more box sightings than boxes")
    out = []
    for entry in raw:  # type() checks: msgpack yields exact ints and floats (and bools, which are not numbers here)
        if type(entry) is not list or len(entry) != 4:
            raise _Invalid("shape", "a box sighting is [box, x, y, age]")
        box, x, y, age = entry
        if type(box) is not int or not 0 <= box < n_boxes or type(age) is not int or age < 0:
            raise _Invalid("out_of_range", "box id or age")
        if type(x) not in _NUMBERS or type(y) not in _NUMBERS:
            raise _Invalid("type", "box position")
        if not (math.isfinite(x) and math.isfinite(y)):
            raise _Invalid("non_finite", "box position")
        out.append(BoxSighting(box, float(x), float(y), age))
    return tuple(out)


_NUMBERS = (int, float)


# --- world <-> robot and operator ------------------------------------------------------------------------

@dataclass(frozen=True)
class ActionCommand:
    robot: int
    tick: int
    action: int


def encode_action(a: ActionCommand) -> bytes:
    return msgpack.packb({"v": PROTOCOL_VERSION, "t": "action", "r": a.robot, "k": a.tick, "a": a.action})


def decode_action(payload: bytes, owner: int, n_robots: int) -> ActionCommand | Rejected:
    try:
        d = _unpack(payload, 256, "action", _ACTION_KEYS)
        robot = _int(d, "r", 0, n_robots - 1)
        cmd = ActionCommand(robot, _int(d, "k", 0, MAX_TICK), _int(d, "a", 0, N_ACTIONS - 1))
    except _Invalid as exc:
        return Rejected(exc.reason, exc.detail)
    return cmd if robot == owner else Rejected("spoofed", f"robot {robot} on robot {owner}'s key")


SENSOR_ARRAYS = {  # name -> per-robot shape suffix ("beams" / "boxes" filled at decode)
    "lidar_m": ("beams",), "odom_pose": (3,), "odom_delta": (2,), "accel_mps2": (2,), "box_range_m": ("boxes",),
    "box_bearing_rad": ("boxes",),
}


@dataclass(frozen=True)
class SensorBundle:
    """One robot's sensor readings for one tick (float64 on the wire, so both transports see the same bits)."""

    robot: int
    tick: int
    time_s: float
    lidar_m: np.ndarray
    odom_pose: np.ndarray
    odom_delta: np.ndarray
    gyro_radps: float
    accel_mps2: np.ndarray
    box_visible: np.ndarray
    box_range_m: np.ndarray
    box_bearing_rad: np.ndarray
    final: bool = False  # the episode is over: merge, sense, report; no action
    acted: tuple[int, ...] = ()  # robots whose action the world used at the previous tick (they sent then)


def encode_sensors(s: SensorBundle) -> bytes:
    d = {"v": PROTOCOL_VERSION, "t": "sensors", "r": s.robot, "k": s.tick, "ts": s.time_s, "g": s.gyro_radps,
         "bv": np.asarray(s.box_visible, dtype=np.uint8).tobytes(), "f": bool(s.final),
         "a": [int(r) for r in s.acted]}
    d |= {name: np.asarray(getattr(s, name), dtype="<f8").tobytes() for name in SENSOR_ARRAYS}
    return msgpack.packb(d, use_bin_type=True)


def decode_sensors(payload: bytes, owner: int, n_beams: int, n_boxes: int) -> SensorBundle | Rejected:
    try:
        d = _unpack(payload, 64 + 8 * (n_beams + 8 + 3 * n_boxes) + 64 * len(SENSOR_ARRAYS), "sensors", _SENSOR_KEYS)
        if not isinstance(d["f"], bool):
            raise _Invalid("type", "f")
        acted = d["a"]
        if not isinstance(acted, list) or len(acted) > 4096 or not all(_is_int(x) and x >= 0 for x in acted):
            raise _Invalid("type", "a")
        robot = _int(d, "r", 0, 2**31)
        sizes = {"beams": n_beams, "boxes": n_boxes}
        raws, bad = [], None
        for name, shape in SENSOR_ARRAYS.items():
            try:
                raw = _bytes(d, name)
                if len(raw) != 8 * sizes.get(shape[0], shape[0]):
                    raise _Invalid("shape", name)
            except _Invalid as exc:
                bad = exc  # reported after any non-finite reading before it: checked array by array, in order
                break
            raws.append(raw)
        # one array for all of them (one copy, one finiteness check), then a view per reading
        flat = np.frombuffer(b"".join(raws), dtype="<f8").copy()
        bounds = list(itertools.accumulate((len(raw) // 8 for raw in raws), initial=0))
        if not np.isfinite(flat).all():
            first = int(np.flatnonzero(~np.isfinite(flat))[0])
            raise _Invalid("non_finite", next(name for name, stop in zip(SENSOR_ARRAYS, bounds[1:], strict=False)
                                              if first < stop))
        if bad is not None:
            raise bad
        arrays = {name: flat[start:stop] for name, start, stop in zip(SENSOR_ARRAYS, bounds, bounds[1:],
                                                                      strict=False)}
        visible = np.frombuffer(_bytes(d, "bv"), dtype=np.uint8)
        if len(visible) != n_boxes or visible.max(initial=0) > 1:
            raise _Invalid("shape", "bv")
        bundle = SensorBundle(robot, _int(d, "k", 0, MAX_TICK), _float(d, "ts"), arrays["lidar_m"],
                              arrays["odom_pose"], arrays["odom_delta"], _float(d, "g"), arrays["accel_mps2"],
                              visible.astype(bool), arrays["box_range_m"], arrays["box_bearing_rad"], d["f"],
                              tuple(acted))
    except _Invalid as exc:
        return Rejected(exc.reason, exc.detail)
    return bundle if robot == owner else Rejected("spoofed", f"robot {robot} on robot {owner}'s key")


@dataclass(frozen=True)
class RobotReport:
    """Robot -> world at the end of a run: its map (log-odds, float32) and its side of the ledger: per sender
    what arrived (delivered, dropped by fault, dropped as invalid, bytes) and per receiver what it sent."""

    robot: int
    tick: int
    logodds: np.ndarray  # (cells,) float32
    received: np.ndarray  # (N, 4) int64 per sender: delivered, dropped_fault, dropped_invalid, bytes_delivered
    sent: np.ndarray  # (N, 2) int64 per receiver: messages, bytes
    rejected: dict = field(default_factory=dict)  # reason -> count


def encode_report(r: RobotReport) -> bytes:
    return msgpack.packb(
        {"v": PROTOCOL_VERSION, "t": "report", "r": r.robot, "k": r.tick,
         "m": np.asarray(r.logodds, dtype="<f4").tobytes(), "rc": np.asarray(r.received, dtype="<i8").tobytes(),
         "sn": np.asarray(r.sent, dtype="<i8").tobytes(), "rj": {str(k): int(v) for k, v in r.rejected.items()}},
        use_bin_type=True,
    )


def report_max_bytes(n_robots: int, n_cells: int) -> int:
    """The largest valid report: the largest message of a run (maps dwarf sensors, actions and robot messages)."""
    return 256 + 4 * n_cells + 48 * n_robots + 64 * len(REASONS)


def decode_report(payload: bytes, owner: int, n_robots: int, n_cells: int) -> RobotReport | Rejected:
    try:
        d = _unpack(payload, report_max_bytes(n_robots, n_cells), "report", _REPORT_KEYS)
        robot = _int(d, "r", 0, n_robots - 1)
        tick = _int(d, "k", 0, MAX_TICK)
        raw_map, raw_rc, raw_sn = _bytes(d, "m"), _bytes(d, "rc"), _bytes(d, "sn")
        if len(raw_map) != 4 * n_cells or len(raw_rc) != 32 * n_robots or len(raw_sn) != 16 * n_robots:
            raise _Invalid("shape", "report arrays")
        logodds = np.frombuffer(raw_map, dtype="<f4").astype(np.float32)
        if not np.isfinite(logodds).all():
            raise _Invalid("non_finite", "m")
        received = np.frombuffer(raw_rc, dtype="<i8").reshape(n_robots, 4).copy()
        sent = np.frombuffer(raw_sn, dtype="<i8").reshape(n_robots, 2).copy()
        if (received < 0).any() or (sent < 0).any():
            raise _Invalid("out_of_range", "negative counts")
        rejected = _field(d, "rj", dict)
        if not all(k in REASONS and _is_int(v) and v >= 0 for k, v in rejected.items()):
            raise _Invalid("out_of_range", "rj")
    except _Invalid as exc:
        return Rejected(exc.reason, exc.detail)
    if robot != owner:
        return Rejected("spoofed", f"robot {robot} on robot {owner}'s key")
    return RobotReport(robot, tick, logodds, received, sent, dict(rejected))


_COMMAND = re.compile(r"^[a-z][a-z0-9_]{0,31}$")


@dataclass(frozen=True)
class ControlMessage:
    """Operator or launcher to the fleet: a command word and flat arguments (numbers, strings, lists)."""

    seq: int
    command: str
    args: dict = field(default_factory=dict)


def encode_control(c: ControlMessage) -> bytes:
    return msgpack.packb({"v": PROTOCOL_VERSION, "t": "control", "n": c.seq, "c": c.command, "a": c.args},
                         use_bin_type=True)


def decode_control(payload: bytes) -> ControlMessage | Rejected:
    try:
        d = _unpack(payload, 4096, "control", _CONTROL_KEYS)
        seq = _int(d, "n", 0, 2**62)
        command = _field(d, "c", str)
        if not _COMMAND.fullmatch(command):
            raise _Invalid("out_of_range", "command must be a lower-case word")
        args = _field(d, "a", dict)
        if len(args) > 16:
            raise _Invalid("shape", "at most 16 arguments")
        for key, value in args.items():
            if not isinstance(key, str) or not _COMMAND.fullmatch(key):
                raise _Invalid("type", "argument names are lower-case words")
            _check_arg(value)
    except _Invalid as exc:
        return Rejected(exc.reason, exc.detail)
    return ControlMessage(seq, command, args)


def _check_arg(value, depth: int = 0) -> None:
    if isinstance(value, bool) or _is_int(value) or isinstance(value, str) and len(value) <= 256:
        return
    if _is_num(value):
        if not math.isfinite(value):
            raise _Invalid("non_finite", "argument")
        return
    if isinstance(value, list) and depth == 0 and len(value) <= 256:
        for v in value:
            _check_arg(v, depth + 1)
        return
    raise _Invalid("type", "arguments are numbers, short strings or flat lists of them")


# --- decoding helpers ------------------------------------------------------------------------------------

_MSG_KEYS = frozenset({"v", "t", "s", "k", "ts", "p", "w", "c", "q", "b", "i"})
_ACTION_KEYS = frozenset({"v", "t", "r", "k", "a"})
_SENSOR_KEYS = frozenset({"v", "t", "r", "k", "ts", "g", "bv", "f", "a", *SENSOR_ARRAYS})
_REPORT_KEYS = frozenset({"v", "t", "r", "k", "m", "rc", "sn", "rj"})
_CONTROL_KEYS = frozenset({"v", "t", "n", "c", "a"})


def _unpack(payload: bytes, max_bytes: int, kind: str, allowed: frozenset[str]) -> dict:
    """The payload's map, checked for size, form, version, kind and exactly the `allowed` keys (in that order:
    the first problem names the reason)."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise _Invalid("type", "payload is not bytes")
    if len(payload) > max_bytes:
        raise _Invalid("too_large", f"{len(payload)} > {max_bytes} bytes")
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises many types (ExtraData, FormatError, ValueError, ...)
        raise _Invalid("malformed", type(exc).__name__) from None
    if not isinstance(d, dict):
        raise _Invalid("malformed", "not a map")
    same_keys = d.keys() == allowed  # then every key is a string (the common case: one set comparison)
    if not same_keys and not all(isinstance(k, str) for k in d):
        raise _Invalid("type", "map keys must be strings")
    if not _is_int(d.get("v")) or d.get("v") != PROTOCOL_VERSION:
        raise _Invalid("version", f"version {d.get('v')!r}, expected {PROTOCOL_VERSION}")
    if d.get("t") != kind:
        raise _Invalid("kind", f"kind {d.get('t')!r}, expected {kind!r}")
    if not same_keys:
        missing = allowed - d.keys()
        if missing:
            raise _Invalid("missing_field", sorted(missing)[0])
        raise _Invalid("unknown_field", sorted(d.keys() - allowed)[0])
    return d


def _field(d: dict, key: str, kind: type):
    value = d[key]
    if not isinstance(value, kind):
        raise _Invalid("type", key)
    return value


# Exact type checks: msgpack yields plain ints and floats (and bools, which are not numbers here), never
# subclasses, and `type(v) is int` costs a third of the isinstance pair.
def _is_int(v) -> bool:
    return type(v) is int


def _is_num(v) -> bool:
    return type(v) in _NUMBERS


def _int(d: dict, key: str, lo: int, hi: int) -> int:
    v = d[key]
    if not _is_int(v):
        raise _Invalid("type", key)
    if not lo <= v <= hi:
        raise _Invalid("out_of_range", key)
    return v


def _float(d: dict, key: str) -> float:
    v = d[key]
    if not _is_num(v):
        raise _Invalid("type", key)
    if not math.isfinite(v):
        raise _Invalid("non_finite", key)
    return float(v)


def _floats(d: dict, key: str, n: int) -> tuple[float, ...]:
    v = d[key]
    if type(v) is not list or len(v) != n:
        raise _Invalid("shape", key)
    for x in v:
        if type(x) not in _NUMBERS:
            raise _Invalid("type", key)
    out = tuple(float(x) for x in v)
    for x in out:
        if not math.isfinite(x):
            raise _Invalid("non_finite", key)
    return out


def _bytes(d: dict, key: str) -> bytes:
    v = d[key]
    if not isinstance(v, bytes):
        raise _Invalid("type", key)
    return v
