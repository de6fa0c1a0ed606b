"""The receive path (fault hook, validation, ledger, energy) and the local transport built on it."""

from __future__ import annotations

from collections import Counter

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zenfleet.comm import local, receive
from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.local import LocalTransport
from zenfleet.comm.messages import MessageLimits, Rejected, RobotMessage, decode_robot_message
from zenfleet.comm.receive import ReceivePath, deliver_all
from zenfleet.comm.robot_wire import encode_robot_message, read_robot_message

FAST = settings(max_examples=120, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
N = 5
LIMITS = MessageLimits(max_bytes=600, n_cells=1000, n_robots=N, n_boxes=2)
E = 0.25


def valid(sender: int, tick: int = 0) -> bytes:
    return encode_robot_message(RobotMessage(sender, tick, 0.5 * tick, (1.0, 2.0, 0.0),
                                             np.array([sender, 999], np.uint32), np.array([1, -1], np.int8)))


# invalid payloads by the reason they must be rejected with (sender is the robot that puts it on its key)
INVALID = {
    "malformed": lambda s: b"\xc1garbage",
    "spoofed": lambda s: valid((s + 1) % N),
    "out_of_range": lambda s: encode_robot_message(RobotMessage(s, 0, 0.0, (0.0, 0.0, 0.0),
                                                                np.array([1000], np.uint32), np.array([0], np.int8))),
    "non_finite": lambda s: msgpack.packb({**msgpack.unpackb(valid(s)), "p": [float("nan"), 0.0, 0.0]},
                                          use_bin_type=True),
    "too_large": lambda s: b"\x00" * 601,
    "version": lambda s: msgpack.packb({**msgpack.unpackb(valid(s)), "v": 2}, use_bin_type=True),
}


def test_invalid_fixtures_are_rejected_for_their_reason():
    for why, make in INVALID.items():
        assert decode_robot_message(make(2), 2, LIMITS).reason == why
    assert isinstance(decode_robot_message(valid(2), 2, LIMITS), RobotMessage)


def _path(link_filter=deliver_all):
    return ReceivePath(MessageLedger(N), LIMITS, E, link_filter)


# --- 6. receive path + ledger ----------------------------------------------------------------------------

def _drops(sender: int, receiver: int, tick: int) -> bool:
    return (sender + 2 * receiver + tick) % 3 == 0


events = st.lists(st.tuples(st.integers(0, N - 1), st.integers(0, N - 1), st.integers(0, 50),
                            st.sampled_from(["valid", *INVALID])), max_size=80)


@FAST
@given(events)
def test_ledger_accounts_for_every_message(evs):
    path = _path(lambda s, r, t: not _drops(s, r, t))
    sent, delivered, fault, invalid = (np.zeros((N, N), np.int64) for _ in range(4))
    bytes_sent, bytes_delivered = np.zeros((N, N), np.int64), np.zeros((N, N), np.int64)
    rejected = [Counter() for _ in range(N)]
    for s, r, t, kind in evs:
        payload = valid(s, t) if kind == "valid" else INVALID[kind](s)
        path.sent(s, [r], len(payload))
        sent[s, r] += 1
        bytes_sent[s, r] += len(payload)
        got = path.arrive(s, r, payload)
        if kind != "valid":  # invalid payloads cannot name their tick: counted as invalid, never as faults
            invalid[s, r] += 1
            rejected[r][kind] += 1
            assert got is None
        elif _drops(s, r, t):  # the link faults see the message's own tick
            fault[s, r] += 1
            assert got is None
        else:
            delivered[s, r] += 1
            bytes_delivered[s, r] += len(payload)
            assert isinstance(got, RobotMessage) and got.sender == s and got.tick == t
    led = path.ledger
    assert led.check() and led.violations() == []
    np.testing.assert_array_equal(led.sent, sent)
    np.testing.assert_array_equal(led.delivered, delivered)
    np.testing.assert_array_equal(led.dropped_fault, fault)
    np.testing.assert_array_equal(led.dropped_invalid, invalid)
    np.testing.assert_array_equal(led.bytes_sent, bytes_sent)
    np.testing.assert_array_equal(led.bytes_delivered, bytes_delivered)
    np.testing.assert_array_equal(led.sent, led.delivered + led.dropped_fault + led.dropped_invalid)
    assert path.rejected == rejected
    assert path.rejected_totals() == dict(sum(rejected, Counter()))
    np.testing.assert_array_equal(led.received_by(), delivered.sum(axis=0))
    np.testing.assert_allclose(path.energy_j, E * delivered.sum(axis=0), rtol=0, atol=1e-12)
    assert led.totals() == {"sent": len(evs), "delivered": int(delivered.sum()), "dropped_fault": int(fault.sum()),
                            "dropped_invalid": int(invalid.sum()), "lost_in_flight": 0,
                            "bytes_sent": int(bytes_sent.sum()), "bytes_delivered": int(bytes_delivered.sum())}
    rows = {(row["sender"], row["receiver"]): row for row in led.per_link()}
    assert set(rows) == {(int(j), int(i)) for j, i in zip(*np.nonzero(sent), strict=True)}
    for (j, i), row in rows.items():
        assert (row["sent"], row["delivered"], row["dropped_fault"], row["dropped_invalid"]) == (
            sent[j, i], delivered[j, i], fault[j, i], invalid[j, i])


def test_concrete_link_counts_and_energy():
    path = _path(lambda s, r, t: not (s == 0 and r == 2))  # link 0 -> 2 is down
    script = [(0, 1, valid(0)), (0, 1, valid(0)), (0, 2, valid(0)), (0, 2, b"\xc1"), (1, 2, valid(1)),
              (1, 2, valid(0)), (3, 2, b"\xc1"), (3, 1, INVALID["out_of_range"](3)), (4, 1, valid(4))]
    for s, r, payload in script:
        path.sent(s, [r], len(payload))
        path.arrive(s, r, payload)
    led = path.ledger
    assert led.check()
    assert led.sent[0, 1] == 2 and led.delivered[0, 1] == 2
    assert led.sent[0, 2] == 2 and led.dropped_fault[0, 2] == 1 and led.dropped_invalid[0, 2] == 1
    assert led.delivered[1, 2] == 1 and led.dropped_invalid[1, 2] == 1
    assert led.dropped_invalid[3, 2] == 1 and led.dropped_invalid[3, 1] == 1 and led.delivered[4, 1] == 1
    assert led.received_by().tolist() == [0, 3, 1, 0, 0]
    assert path.energy_j.tolist() == [0.0, 0.75, 0.25, 0.0, 0.0]
    assert path.rejected[2] == Counter({"spoofed": 1, "malformed": 2})
    assert path.rejected[1] == Counter({"out_of_range": 1})
    assert path.rejected_totals() == {"spoofed": 1, "malformed": 2, "out_of_range": 1}
    assert led.bytes_delivered[0, 1] == 2 * len(valid(0))


def test_ledger_detects_an_unaccounted_message():
    path = _path()
    path.sent(1, [3], 10)
    assert not path.ledger.check() and path.ledger.violations() == [(1, 3)]
    path.arrive(1, 3, valid(1))
    assert path.ledger.check()
    path.ledger.delivered[2, 0] += 1  # delivered without being sent
    assert path.ledger.violations() == [(2, 0)]


def test_faults_see_the_message_tick_and_invalid_payloads_never_reach_them():
    seen = []
    path = _path(lambda s, r, t: seen.append((s, r, t)) or False)
    for payload in (b"\xc1 not msgpack", valid(1, 17), valid(1, 18)):
        path.sent(1, [2], len(payload))
        assert path.arrive(1, 2, payload) is None
    assert seen == [(1, 2, 17), (1, 2, 18)]  # decided by the message's own tick, whatever the arrival time
    led = path.ledger
    assert led.dropped_fault[1, 2] == 2 and led.dropped_invalid[1, 2] == 1 and led.delivered.sum() == 0
    assert led.check() and path.rejected_totals() == {"malformed": 1} and path.energy_j.sum() == 0.0
    path.sent(1, [2], 5)
    path.lost_in_flight(1, 2)  # still delayed when the run ended
    assert led.dropped_fault[1, 2] == 3 and led.check()


def test_delivered_payload_is_decoded_with_the_sender_as_owner(monkeypatch):
    calls = []

    def counting(payload, owner, limits):
        calls.append((owner, limits))
        return read_robot_message(payload, owner, limits)

    monkeypatch.setattr(receive, "read_robot_message", counting)
    path = _path()
    path.sent(3, [0], 1)
    assert path.arrive(3, 0, valid(3)).sender == 3
    assert calls == [(3, LIMITS)]


def test_supplied_decode_result_is_used():
    path = _path()
    msg = RobotMessage(2, 5, 0.0, (0.0, 0.0, 0.0))
    path.sent(2, [4], 3)
    assert path.arrive(2, 4, b"\xc1\xc1\xc1", decoded=msg) is msg  # payload itself not decoded
    assert path.ledger.delivered[2, 4] == 1 and path.ledger.bytes_delivered[2, 4] == 3
    path.sent(2, [4], 3)
    assert path.arrive(2, 4, valid(2), decoded=Rejected("shape")) is None
    assert path.rejected[4] == Counter({"shape": 1}) and path.energy_j[4] == E


# --- 7. local transport ----------------------------------------------------------------------------------

@st.composite
def topologies(draw):
    n = draw(st.integers(2, 7))
    a = np.array(draw(st.lists(st.booleans(), min_size=n * n, max_size=n * n)), bool).reshape(n, n)
    np.fill_diagonal(a, False)
    alive = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool)
    return a, alive


@FAST
@given(topologies(), st.integers(0, 1000))
def test_local_transport_delivers_along_adjacency_to_the_living(topo, tick):
    a, alive = topo
    n = len(a)
    limits = MessageLimits(600, 1000, n, 2)
    path = ReceivePath(MessageLedger(n), limits, E)
    t = LocalTransport(path, a)
    for j in reversed(range(n)):  # publish order does not matter: inboxes come out by sender id
        t.publish(j, encode_robot_message(RobotMessage(j, tick, 0.0, (float(j), 0.0, 0.0))), alive)
    inbox = t.deliver(tick + 1, alive)
    assert len(inbox) == n
    for i in range(n):
        expected = [j for j in range(n) if a[i, j] and alive[i] and alive[j]]
        assert [m.sender for m in inbox[i]] == expected
        assert all(m.tick == tick and m.pose[0] == m.sender for m in inbox[i])
    expect = a.T & alive[:, None] & alive[None, :]  # [sender, receiver]
    np.testing.assert_array_equal(path.ledger.sent, expect.astype(np.int64))
    np.testing.assert_array_equal(path.ledger.delivered, expect.astype(np.int64))
    assert path.ledger.check()
    np.testing.assert_allclose(path.energy_j, E * expect.sum(axis=0))
    assert t.deliver(tick + 2, alive) == [[] for _ in range(n)]  # the outbox was emptied


def test_local_transport_concrete_direction_and_latency():
    a = np.zeros((3, 3), bool)
    a[1, 0] = True  # robot 1 hears robot 0
    a[2, 0] = True
    a[0, 2] = True  # robot 0 hears robot 2
    filt_calls = []
    path = ReceivePath(MessageLedger(3), MessageLimits(600, 1000, 3, 2), E,
                       lambda s, r, k: filt_calls.append((s, r, k)) or True)
    t = LocalTransport(path, a)
    everyone = np.array([True, True, True])
    t.publish(0, valid(0, 4), everyone)
    t.publish(2, valid(2, 4), everyone)
    t.publish(1, valid(1, 4), everyone)  # nobody hears robot 1
    assert t.deliver(4, everyone) == [[], [], []]  # one tick of latency
    inbox = t.deliver(5, everyone)
    assert [[m.sender for m in box] for box in inbox] == [[2], [0], [0]]
    assert sorted(filt_calls) == [(0, 1, 4), (0, 2, 4), (2, 0, 4)]  # the faults see the message tick
    assert path.ledger.sent[1].sum() == 0
    t.publish(0, valid(0, 5), np.array([True, False, True]))  # robot 1 died
    inbox = t.deliver(6, np.array([True, False, True]))
    assert [[m.sender for m in box] for box in inbox] == [[], [], [0]]
    assert path.ledger.sent[0, 1] == 1 and path.ledger.sent[0, 2] == 2
    t.set_adjacency(np.zeros((3, 3), bool))
    t.publish(0, valid(0, 6), everyone)
    assert t.deliver(7, everyone) == [[], [], []]
    assert path.ledger.totals()["sent"] == 4 and path.ledger.check()


def test_local_transport_delays_and_loses_in_flight_at_the_end():
    a = np.zeros((2, 2), bool)
    a[1, 0] = True
    path = ReceivePath(MessageLedger(2), MessageLimits(600, 1000, 2, 2), E)
    t = LocalTransport(path, a, due=lambda s, r, k: k + 1 + (2 if k % 2 else 0))
    both = np.ones(2, bool)
    for k in range(4):
        t.publish(0, valid(0, k), both)
    assert [m.tick for m in t.deliver(1, both)[1]] == [0]
    assert [m.tick for m in t.deliver(3, both)[1]] == [2]  # tick 1 is due at 4, tick 2 at 3
    assert [m.tick for m in t.deliver(4, both)[1]] == [1]
    t.flush()  # tick 3's message was due at 6: lost in flight
    assert path.ledger.delivered[0, 1] == 3 and path.ledger.dropped_fault[0, 1] == 1 and path.ledger.check()


def test_dead_sender_publishes_nothing():
    a = ~np.eye(3, dtype=bool)
    path = ReceivePath(MessageLedger(3), MessageLimits(600, 1000, 3, 2), E)
    t = LocalTransport(path, a)
    alive = np.array([True, True, False])
    for j in range(3):
        t.publish(j, valid(j), alive)
    inbox = t.deliver(1, alive)
    assert [[m.sender for m in box] for box in inbox] == [[1], [0], []]
    assert path.ledger.sent[2].sum() == 0 and path.ledger.sent[:, 2].sum() == 0


@pytest.fixture
def decode_counter(monkeypatch):
    calls = []

    def counting(payload, owner, limits):
        calls.append(owner)
        return read_robot_message(payload, owner, limits)

    def not_this_one(*args):
        raise AssertionError("the local transport must hand its own decode to the receive path")

    monkeypatch.setattr(local, "read_robot_message", counting)
    monkeypatch.setattr(receive, "read_robot_message", not_this_one)
    return calls


def test_payload_is_decoded_once_per_sender(decode_counter):
    n = 6
    path = ReceivePath(MessageLedger(n), MessageLimits(600, 1000, n, 2), E)
    t = LocalTransport(path, ~np.eye(n, dtype=bool))
    for j in range(n):
        t.publish(j, valid(j), np.ones(n, bool))
    inbox = t.deliver(1, np.ones(n, bool))
    assert sorted(decode_counter) == list(range(n))  # 6 decodes for 30 deliveries
    assert [len(box) for box in inbox] == [n - 1] * n
    assert path.ledger.delivered.sum() == n * (n - 1)
    # every receiver gets the one decoded object
    assert inbox[1][0] is inbox[2][0]


def test_invalid_payload_decoded_once_and_rejected_at_every_receiver(decode_counter):
    n = 4
    path = ReceivePath(MessageLedger(n), MessageLimits(600, 1000, n, 2), E)
    t = LocalTransport(path, ~np.eye(n, dtype=bool))
    t.publish(0, valid(3), np.ones(n, bool))  # robot 0 claims to be robot 3
    t.publish(1, b"\xc1", np.ones(n, bool))
    inbox = t.deliver(1, np.ones(n, bool))
    assert inbox == [[], [], [], []]
    assert decode_counter == [0, 1]
    assert [dict(c) for c in path.rejected] == [{"malformed": 1}, {"spoofed": 1}, {"spoofed": 1, "malformed": 1},
                                                 {"spoofed": 1, "malformed": 1}]
    assert path.ledger.dropped_invalid.sum() == 6 and path.ledger.check() and path.energy_j.sum() == 0.0


def test_every_link_down_drops_valid_messages_as_faults_and_invalid_ones_as_invalid(decode_counter):
    n = 4
    path = ReceivePath(MessageLedger(n), MessageLimits(600, 1000, n, 2), E, lambda s, r, k: False)
    t = LocalTransport(path, ~np.eye(n, dtype=bool))
    t.publish(0, b"\xc1", np.ones(n, bool))
    t.publish(1, valid(1), np.ones(n, bool))
    assert t.deliver(1, np.ones(n, bool)) == [[], [], [], []]
    assert decode_counter == [0, 1]  # decoded once each, to learn their ticks
    assert path.ledger.dropped_fault.sum() == 3 and path.ledger.dropped_invalid.sum() == 3
    assert path.ledger.check()


def test_two_payloads_from_one_sender_are_decoded_separately(decode_counter):
    path = ReceivePath(MessageLedger(2), MessageLimits(600, 1000, 2, 2), E)
    t = LocalTransport(path, np.array([[False, False], [True, False]]))
    t.publish(0, valid(0, 1), np.ones(2, bool))
    t.publish(0, valid(0, 2), np.ones(2, bool))
    inbox = t.deliver(3, np.ones(2, bool))
    assert [m.tick for m in inbox[1]] == [1, 2] and decode_counter == [0, 0]
