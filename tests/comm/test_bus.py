"""Bus over a real router on loopback: bounded per-key queues (a flood costs its key only), the router's
maximum message size, and the link's going and coming back as messages."""

from __future__ import annotations

import threading
import time

import pytest

from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.zenoh_session import Bus, client_config, close_within, open_router, router_config
from zenfleet.proc import free_port


@pytest.fixture
def endpoint():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(router_config(ep, max_message_bytes=1 << 20))
    yield ep
    router.close()


def _linked(rx: Bus, tx: Bus, *keys: str) -> None:
    """Until a probe on each key reaches rx (the readiness signal of a subscription), then an empty inbox."""
    for key in keys:
        deadline = time.monotonic() + 10
        while not any(m.key == key for m in _drain(rx, lambda g: False, timeout_s=0.02)):
            assert time.monotonic() < deadline, f"{key} never linked"
            tx.put(key, b"probe")
    _drain(rx, lambda g: False, timeout_s=0.2)
    rx.take_overflow()


def _until(predicate, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def _drain(bus: Bus, until, timeout_s: float = 10.0) -> list:
    got, deadline = [], time.monotonic() + timeout_s
    while not until(got) and time.monotonic() < deadline:
        m = bus.get(0.05)
        if m is not None:
            got.append(m)
    return got


def test_a_flood_on_one_key_is_dropped_and_counted_there_only(endpoint):
    with Bus(client_config(endpoint), depth=8) as rx, Bus(client_config(endpoint)) as tx:
        rx.subscribe("t/flood")
        rx.subscribe("t/calm")
        _linked(rx, tx, "t/flood", "t/calm")
        for k in range(500):  # nobody reads rx meanwhile: its queue for t/flood fills up
            tx.put("t/flood", f"{k}".encode())
        tx.put("t/calm", b"still here")
        _until(lambda: rx.overflow["t/flood"] >= 500 - 8)  # read nothing until the flood is in
        got = _drain(rx, lambda g: any(m.key == "t/calm" for m in g))
        flood = [m for m in got if m.key == "t/flood"]
        assert [m.payload for m in got if m.key == "t/calm"] == [b"still here"]
        assert 1 <= len(flood) <= 8  # the first ones, in order; the rest were dropped
        assert [m.payload for m in flood] == [f"{k}".encode() for k in range(len(flood))]
        assert len(flood) + rx.take_overflow()["t/flood"] == 500
        assert rx.take_overflow() == {}  # taken: reset


def test_drain_handles_at_most_its_limit_and_leaves_the_rest_queued(endpoint):
    with Bus(client_config(endpoint)) as rx, Bus(client_config(endpoint)) as tx:
        rx.subscribe("t/many")
        _linked(rx, tx, "t/many")
        for k in range(10):
            tx.put("t/many", bytes([k]))
        _until(lambda: rx.inbox.qsize() >= 10)
        handled: list = []
        rx.drain(1.0, handled.append, limit=3)
        assert [m.payload for m in handled] == [b"\x00", b"\x01", b"\x02"]
        rx.drain(1.0, handled.append)
        assert len(handled) == 10


def test_a_key_queue_is_bounded_in_bytes_too(endpoint):
    with Bus(client_config(endpoint), depth=1000, max_bytes=10_000) as rx, Bus(client_config(endpoint)) as tx:
        rx.subscribe("t/big")
        _linked(rx, tx, "t/big")
        for _ in range(20):
            tx.put("t/big", b"x" * 4000)
        tx.put("t/big", b"end")
        _until(lambda: rx.overflow["t/big"] >= 18)
        got = _drain(rx, lambda g: any(m.payload == b"end" for m in g))
        # two of 4000 bytes fit, the third would not; the small one after them still does
        assert [len(m.payload) for m in got] == [4000, 4000, 3]
        assert rx.take_overflow()["t/big"] == 18


def test_a_message_over_the_maximum_size_never_reaches_a_receiver(endpoint):
    with Bus(client_config(endpoint)) as rx, Bus(client_config(endpoint)) as tx:
        rx.subscribe("t/any")
        _linked(rx, tx, "t/any")
        tx.put("t/any", b"y" * (2 << 20))  # over the router's 1 MiB
        tx.put("t/any", b"small")
        got = _drain(rx, lambda g: any(m.payload == b"small" for m in g))
        assert [m.payload for m in got] == [b"small"]


def test_the_link_to_the_router_going_and_coming_back_arrives_as_messages():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(router_config(ep))
    with Bus(client_config(ep)) as bus:
        bus.watch_link()
        assert bus.connected
        _drain(bus, lambda g: False, timeout_s=0.2)  # the listener's first word may be a late "link_up"
        router.close()
        assert [m.kind for m in _drain(bus, lambda g: len(g) >= 1)] == ["link_down"]
        assert not bus.connected
        router = open_router(router_config(ep))
        assert [m.kind for m in _drain(bus, lambda g: len(g) >= 1)] == ["link_up"]
        assert bus.connected
    router.close()


def test_the_ledger_counts_what_a_gap_swallowed_as_lost_in_flight_and_nothing_more():
    ledger = MessageLedger(3)
    ledger.sent[0, 1], ledger.delivered[0, 1], ledger.dropped_fault[0, 1] = 10, 6, 1  # 3 lost
    ledger.sent[1, 2], ledger.delivered[1, 2] = 5, 6  # more delivered than sent: never "lost"
    ledger.sent[2, 0], ledger.delivered[2, 0] = 4, 2  # not a link the gap is accounted on
    links = ledger.sent > 0
    links[2, 0] = False
    ledger.account_lost_in_flight(links)
    assert ledger.lost_in_flight[0, 1] == 3 and ledger.lost_in_flight.sum() == 3
    assert set(ledger.violations()) == {(1, 2), (2, 0)}
    assert ledger.totals()["lost_in_flight"] == 3


def test_a_close_that_hangs_is_waited_for_only_so_long():
    release = threading.Event()
    t0 = time.monotonic()
    assert not close_within(lambda: release.wait(30), timeout_s=0.2)  # as zenoh's can, for ~10 s
    assert time.monotonic() - t0 < 5
    release.set()
    assert close_within(lambda: None, timeout_s=5)
