"""The router's ACL, end to end: a real `zenfleet router` process, real authenticated client sessions.

What the ACL must guarantee (zenfleet/comm/acl.py): robot i hears robot j exactly when A[i, j] = 1; nobody can
publish as somebody else; a greedy subscription cannot widen what a robot hears; no credentials, no session;
only the operator sends control messages; after a dropout the rebuilt graph is what the router enforces; and
what the ACL lets through is still validated by the receive path.

Every check counts what receivers actually got (ACL denials are silent: put() returns normally)."""

from __future__ import annotations

import os
import stat
import threading
from collections import Counter

import numpy as np
import pytest

from tests.fleet.zenoh_helpers import (
    Inbox,
    RouterHandle,
    acl_router,
    bus_for,
    router_fixture,
    settle,
    until_linked,
    wait_until,
)
from zenfleet.comm import keys
from zenfleet.comm.acl import OPERATOR, WORLD, compile_acl, robot_subject, subjects
from zenfleet.comm.credentials import read_credentials
from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.messages import MessageLimits, RobotMessage, decode_robot_message
from zenfleet.comm.receive import ReceivePath
from zenfleet.comm.robot_wire import encode_robot_message
from zenfleet.config import load_config
from zenfleet.topologies import build_topology, graphs

N = 10
K = 5  # distinct payloads each robot sends in the all-pairs check
PRESETS = ("fc", "ring", "sw", "sw4", "mh")
LIMITS = MessageLimits(600, 102 * 102, 10, 4)


def topology(name: str, n: int = N):
    cfg = load_config(None, [f"topology.name={name}", f"world.n_robots={n}"])
    return build_topology(cfg.topology, n)


def data_payload(j: int, k: int) -> bytes:
    return b"data:%d:%d" % (j, k)


def comm_matrix(router: RouterHandle, expected: np.ndarray, k: int = K):
    """Every robot subscribes to every other robot's comm key (one subscriber per key) and puts k distinct
    payloads on its own. Returns (data, everything): counts as [receiver, sender], `data` counting only the
    k payloads, `everything` also the probes used to open the expected links first."""
    run, n = router.run, router.n
    a = np.asarray(expected, dtype=bool)
    buses = [router.bus(robot_subject(i)) for i in range(n)]
    for i, bus in enumerate(buses):
        for j in range(n):
            if j != i:
                bus.subscribe(keys.comm(run, j))
    boxes = [Inbox(b) for b in buses]
    sender_of = {keys.comm(run, j): j for j in range(n)}

    def putter(j: int):
        return lambda p: buses[j].put(keys.comm(run, j), p)

    until_linked([(boxes[i], keys.comm(run, j), putter(j)) for i in range(n) for j in range(n) if a[i, j]])
    for seq in range(k):
        for j in range(n):
            buses[j].put(keys.comm(run, j), data_payload(j, seq))

    def counts(data_only: bool) -> np.ndarray:
        c = np.zeros((n, n), dtype=int)
        for i, box in enumerate(boxes):
            for m in box.messages:
                assert m.key in sender_of, f"robot {i} got a message on an unexpected key {m.key}"
                if not data_only or m.payload.startswith(b"data:"):
                    c[i, sender_of[m.key]] += 1
        return c

    wait_until(boxes, lambda: bool((counts(True)[a] >= k).all()))  # a shortfall is reported by assert_matrix
    settle(boxes)
    for i, box in enumerate(boxes):  # what arrived on comm/j is what j sent, each payload once
        for j in range(n):
            got = box.payloads(keys.comm(run, j), prefix=b"data:")
            assert sorted(got) == sorted(set(got)), f"duplicates at {i} from {j}"
            assert set(got) <= {data_payload(j, s) for s in range(k)}, f"foreign payload at {i} on comm/{j}"
    return counts(True), counts(False)


def assert_matrix(data: np.ndarray, everything: np.ndarray, a: np.ndarray, k: int = K) -> None:
    n = len(a)
    leaks = [(i, j, int(everything[i, j])) for i in range(n) for j in range(n)
             if i != j and not a[i, j] and everything[i, j]]
    short = [(i, j, int(data[i, j])) for i in range(n) for j in range(n) if a[i, j] and data[i, j] != k]
    assert not leaks, f"(receiver, sender, count) that the ACL must block: {leaks}"
    assert not short, f"(receiver, sender, delivered of {k}) on links that must deliver all: {short}"
    np.testing.assert_array_equal(data, k * a.astype(int))
    assert np.diag(everything).sum() == 0


# --- the helper itself -----------------------------------------------------------------------------------

def test_router_helper_writes_private_credentials_and_stops_the_router(tmp_path):
    a = graphs.ring(3)
    with acl_router("helper", a, tmp_path) as r:
        pid = r.proc.pid
        assert r.proc.poll() is None and os.getpgid(pid) == pid  # its own process group
        assert sorted(r.credentials) == sorted(subjects(3))
        for s, path in r.credential_files.items():
            assert stat.S_IMODE(path.stat().st_mode) == 0o600
            c = read_credentials(path)
            assert c["user"] == s and c["connect"] == r.endpoint and c["run"] == "helper"
        pw = r.run_dir / "zenoh" / "passwords.txt"
        assert stat.S_IMODE(pw.stat().st_mode) == 0o600
        assert len(pw.read_text().split()) == 5
        with r.bus(robot_subject(0)):
            pass
    assert r.proc.poll() is not None  # stopped (SIGTERM: a clean exit)
    assert r.proc.returncode == 0, r.log()
    with pytest.raises(ProcessLookupError):
        os.killpg(pid, 0)


# --- a. every preset: exactly the adjacency --------------------------------------------------------------

def directed() -> np.ndarray:
    """One-way links (the presets are all symmetric): i hears i - 1 (a one-way ring), 0 hears 5, 7 hears 2."""
    a = np.zeros((N, N), dtype=bool)
    for i in range(N):
        a[i, (i - 1) % N] = True
    a[0, 5] = a[7, 2] = True
    return a


@pytest.mark.parametrize("name", [*PRESETS, "directed"])
def test_deliveries_match_the_adjacency_exactly(name, tmp_path):
    a = directed() if name == "directed" else topology(name).adjacency
    assert a.shape == (N, N) and not np.diag(a).any()
    if name != "fc":
        assert (~a & ~np.eye(N, dtype=bool)).any(), "the preset must have forbidden pairs to test"
    with acl_router(f"acl-{name}", a, tmp_path) as r:
        data, everything = comm_matrix(r, a)
        assert r.proc.poll() is None
    assert_matrix(data, everything, a)


def _widened(run: str, a: np.ndarray, rule: str, extra: list[str]) -> dict:
    """compile_acl with every robot's `rule` (sub: what it may subscribe to, recv: what it is forwarded) widened."""
    acl = compile_acl(run, a)
    for r in acl["rules"]:
        if r["id"].startswith("robot_") and r["id"].endswith(f"_{rule}"):
            r["key_exprs"] = sorted(set(r["key_exprs"]) | set(extra))
    return acl


@pytest.mark.parametrize("layer", ["egress_put_alone", "ingress_subscribe_alone"])
def test_each_acl_layer_alone_enforces_the_graph(tmp_path, layer):
    """Defence in depth: the robot's ingress subscribe rule and its egress put rule each enforce the graph
    on their own (the other one widened to every comm key). With the subscribe rule widened, a comm/*
    subscription is admitted and the egress rule filters it sample by sample: it gets exactly the allowed
    part (contrast test_greedy_wildcard_subscription_gets_no_more_than_allowed)."""
    run, a = f"layer-{layer.split('_')[0]}", directed()
    rule = "sub" if layer == "egress_put_alone" else "recv"
    acl = _widened(run, a, rule, [keys.comm(run, "*"), f"{keys.run_root(run)}/**"])
    with acl_router(run, a, tmp_path, access_control=acl) as r:
        greedy = r.bus(robot_subject(3))
        greedy.subscribe(keys.comm(run, "*"))
        gbox = Inbox(greedy)
        data, everything = comm_matrix(r, a)
        settle([gbox])
    assert_matrix(data, everything, a)
    got = Counter(m.key for m in gbox.messages if m.payload.startswith(b"data:"))
    if layer == "egress_put_alone":
        assert got == {keys.comm(run, 2): K}  # robot 3 hears only robot 2 in the directed graph
    else:
        assert got == {}  # the wildcard subscription is refused whole at ingress


# --- shared router: the 10-robot ring (robot i hears i - 1 and i + 1) ------------------------------------

RING_RUN = "acl-shared"
ring_router = router_fixture(RING_RUN, graphs.ring(N))


@pytest.fixture
def ring(ring_router):
    yield ring_router
    ring_router.close_buses()


# --- b. spoofing -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("spoofer,victim", [(0, 1), (0, 5), (7, 3)])
def test_spoofing_another_robots_keys_delivers_nothing(ring, spoofer, victim):
    run, a = ring.run, ring.adjacency
    robots = {i: ring.bus(robot_subject(i)) for i in range(N)}
    world, operator = ring.bus(WORLD), ring.bus(OPERATOR)
    for i, bus in robots.items():
        if i != victim:
            bus.subscribe(keys.comm(run, victim))  # granted only to the victim's in-neighbours
    robots[victim].subscribe(keys.sensors(run, victim))
    world.subscribe(keys.action(run, victim))
    world.subscribe(keys.report(run, victim))
    operator.subscribe(keys.world(run))
    boxes = {i: Inbox(b) for i, b in robots.items()}
    wbox, obox = Inbox(world), Inbox(operator)
    hearers = [i for i in range(N) if a[i, victim]]
    assert len(hearers) == 2

    genuine = {  # key -> (who really owns it, who must receive it)
        keys.comm(run, victim): (robots[victim], [boxes[i] for i in hearers]),
        keys.action(run, victim): (robots[victim], [wbox]),
        keys.report(run, victim): (robots[victim], [wbox]),
        keys.sensors(run, victim): (world, [boxes[victim]]),
        keys.world(run, "status"): (world, [obox]),
    }
    until_linked([(box, key, (lambda p, b=owner, k=key: b.put(k, p)))
                  for key, (owner, rx) in genuine.items() for box in rx])
    for n in range(K):
        for key in genuine:
            robots[spoofer].put(key, b"spoof:%d" % n)
    for key, (owner, _) in genuine.items():
        owner.put(key, b"after")
    all_boxes = [*boxes.values(), wbox, obox]
    assert wait_until(all_boxes, lambda: all(box.payloads(key).count(b"after") == 1
                                             for key, (_, rx) in genuine.items() for box in rx))
    settle(all_boxes)
    for key, (_, rx) in genuine.items():
        for box in rx:
            assert box.payloads(key).count(b"after") == 1, f"the genuine owner's put on {key} must arrive"
    leaked = sorted({m.key for b in all_boxes for m in b.messages if m.payload.startswith(b"spoof")})
    assert not leaked, f"spoofed puts delivered on {leaked}"
    non_hearers = [boxes[i] for i in range(N) if i != victim and not a[i, victim]]
    assert all(not b.messages for b in non_hearers), "non-neighbours of the victim must hear nothing at all"


# --- c. greedy wildcard subscriptions --------------------------------------------------------------------

def _allowed_for(run: str, i: int, a: np.ndarray, key: str) -> bool:
    return (key == keys.sensors(run, i) or key in {keys.comm(run, int(j)) for j in np.flatnonzero(a[i])}
            or key.startswith(f"{keys.run_root(run)}/world/") or key.startswith(f"{keys.run_root(run)}/control/"))


# What each subscription of robot 3 got in practice (Zenoh 1.10.2): a subscription not wholly covered by one of
# the robot's rules is denied whole - it gets nothing, not the allowed part; one inside a rule gets all of it.
WILDCARDS = {
    "{root}/**": "nothing",
    "**": "nothing",
    "zenfleet/**": "nothing",
    "{root}/comm/*": "nothing",
    "{root}/robot/3/**": "nothing",
    "{root}/world/**": "world",
    "{root}/control/*": "control",
}


@pytest.mark.parametrize("pattern", list(WILDCARDS))
def test_greedy_wildcard_subscription_gets_no_more_than_allowed(ring, pattern):
    run, a, me = ring.run, ring.adjacency, 3
    root = keys.run_root(run)
    robots = {i: ring.bus(robot_subject(i)) for i in range(N)}
    world, operator = ring.bus(WORLD), ring.bus(OPERATOR)
    greedy = ring.bus(robot_subject(me))  # a second session of robot 3, with only the wildcard
    greedy.subscribe(pattern.format(root=root))
    # legitimate subscribers, so that every publication really leaves its publisher
    for i, bus in robots.items():
        bus.subscribe(keys.sensors(run, i))
        for j in np.flatnonzero(a[i]):
            bus.subscribe(keys.comm(run, int(j)))
    robots[me].subscribe(keys.world(run))
    robots[me].subscribe(keys.control(run))
    for i in range(N):
        world.subscribe(keys.action(run, i))
        world.subscribe(keys.report(run, i))
    world.subscribe(keys.control(run))
    operator.subscribe(keys.world(run))
    boxes = {i: Inbox(b) for i, b in robots.items()}
    wbox, obox, gbox = Inbox(world), Inbox(operator), Inbox(greedy)

    publications = []  # (publisher bus, key, payload, [inboxes that must get it])
    for i in range(N):
        publications.append((world, keys.sensors(run, i), b"w:sensors", [boxes[i]]))
        publications.append((robots[i], keys.comm(run, i), b"r:comm", [boxes[int(x)] for x in np.flatnonzero(a[:, i])]))
        publications.append((robots[i], keys.action(run, i), b"r:action", [wbox]))
        publications.append((robots[i], keys.report(run, i), b"r:report", [wbox]))
    publications += [
        (world, keys.world(run, "tick"), b"w:tick", [boxes[me], obox]),
        (world, keys.world(run, "status/x"), b"w:status", [boxes[me], obox]),
        (operator, keys.control(run, "x"), b"o:control", [boxes[me], wbox]),
        (operator, keys.control(run, "stop"), b"o:stop", [boxes[me], wbox]),
    ]
    forbidden = [  # puts the ACL must drop at ingress
        (robots[5], keys.control(run, "x")), (robots[5], keys.sensors(run, me)), (robots[5], keys.world(run, "tick")),
        (robots[5], keys.comm(run, 2)), (world, keys.comm(run, 2)), (operator, keys.sensors(run, me)),
    ]
    until_linked([(box, key, (lambda p, b=pub, k=key: b.put(k, p))) for pub, key, _, rx in publications for box in rx])
    for pub, key, payload, _ in publications:
        pub.put(key, payload)
    for pub, key in forbidden:
        pub.put(key, b"forbidden")
    everyone = [*boxes.values(), wbox, obox, gbox]
    assert wait_until(everyone, lambda: all(payload in box.payloads(key)
                                            for _, key, payload, rx in publications for box in rx))
    settle(everyone)
    for _, key, payload, rx in publications:
        for box in rx:
            assert box.payloads(key).count(payload) == 1, f"{key} must reach its legitimate subscribers"
    assert not [m.key for b in everyone for m in b.messages if m.payload == b"forbidden"]

    # the security property: nothing outside robot 3's grants
    got = [m for m in gbox.messages if m.payload != b"probe"]
    assert all(_allowed_for(run, me, a, m.key) for m in gbox.messages), sorted(gbox.keys())
    # and what Zenoh actually does with it
    expected = {
        "nothing": set(),
        "world": {keys.world(run, "tick"), keys.world(run, "status/x")},
        "control": {keys.control(run, "x"), keys.control(run, "stop")},
    }[WILDCARDS[pattern]]
    assert {m.key for m in got} == expected
    assert len(got) == len(expected)
    # robot 3's exact subscriptions got exactly its grants, each publication once
    mine = {m.key for m in boxes[me].messages if m.payload != b"probe"}
    assert mine == {keys.sensors(run, me), keys.comm(run, 2), keys.comm(run, 4), keys.world(run, "tick"),
                    keys.world(run, "status/x"), keys.control(run, "x"), keys.control(run, "stop")}
    assert all(_allowed_for(run, me, a, k) for k in mine)
    assert root == f"zenfleet/{RING_RUN}"


# --- d. authentication -----------------------------------------------------------------------------------

def _open_within(endpoint: str, user, password, timeout_s: float = 10.0):
    """Bus(...) in a thread, so a hang fails the test instead of blocking it: ('bus', b) or ('error', exc)."""
    out: dict = {}

    def go():
        try:
            out["bus"] = bus_for(endpoint, user, password)
        except Exception as exc:  # noqa: BLE001 - the exception is the result
            out["error"] = exc

    t = threading.Thread(target=go, daemon=True)
    t.start()
    t.join(timeout_s)
    assert not t.is_alive(), f"opening a session as {user!r} hung for {timeout_s} s"
    return ("bus", out["bus"]) if "bus" in out else ("error", out["error"])


def _bad_credentials(r: RouterHandle) -> dict[str, tuple]:
    c = r.credentials
    return {
        "wrong_password": (robot_subject(1), c[robot_subject(1)]["password"] + "x"),
        "other_subjects_password": (robot_subject(1), c[robot_subject(2)]["password"]),
        "operator_with_world_password": (OPERATOR, c[WORLD]["password"]),
        "unknown_user": ("mallory", "hunter2"),
        "unknown_user_valid_password": ("robot_99", c[robot_subject(1)]["password"]),
        "missing_credentials": (None, None),
    }


@pytest.mark.parametrize("case", ["wrong_password", "other_subjects_password", "operator_with_world_password",
                                  "unknown_user", "unknown_user_valid_password", "missing_credentials"])
def test_bad_credentials_cannot_open_a_session(ring, case):
    run = ring.run
    user, password = _bad_credentials(ring)[case]
    rx = ring.bus(robot_subject(2))  # robot 2 hears robot 1
    rx.subscribe(keys.comm(run, 1))
    world = ring.bus(WORLD)
    world.subscribe(keys.action(run, 1))
    boxes = [Inbox(rx), Inbox(world)]
    kind, value = _open_within(ring.endpoint, user, password)
    if kind == "bus":  # not what Zenoh 1.10.2 does; if it ever connects, it must still move no data
        bad = ring.track(value)
        bad.subscribe(keys.comm(run, 0))
        bad.subscribe(keys.sensors(run, 1))
        for _ in range(K):
            bad.put(keys.comm(run, 1), b"intruder")
            bad.put(keys.action(run, 1), b"intruder")
        settle(boxes + [Inbox(bad)])
    # Observed: the router refuses the link during authentication and zenoh.open raises at once.
    assert kind == "error", f"a session as {user!r} was opened"
    assert isinstance(value, ConnectionError) and "Unable to connect" in str(value), repr(value)
    # the router is unharmed and the genuine robot 1 still gets through
    assert ring.proc.poll() is None
    genuine = ring.bus(robot_subject(1))
    until_linked([(boxes[0], keys.comm(run, 1), lambda p: genuine.put(keys.comm(run, 1), p)),
                  (boxes[1], keys.action(run, 1), lambda p: genuine.put(keys.action(run, 1), p))])
    settle(boxes)
    assert not [m for b in boxes for m in b.messages if m.payload == b"intruder"]


def test_valid_credentials_of_every_subject_open_a_session(ring):
    for s in subjects(N):
        c = ring.credentials[s]
        kind, value = _open_within(c["connect"], c["user"], c["password"])
        assert kind == "bus", f"{s}: {value!r}"
        ring.track(value)


def test_missing_credentials_file_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="cannot read credentials"):
        read_credentials(tmp_path / "nope.json")
    partial = tmp_path / "partial.json"
    partial.write_text('{"user": "robot_00", "connect": "tcp/127.0.0.1:1"}')
    with pytest.raises(ValueError, match="password"):
        read_credentials(partial)


# --- e. control messages ---------------------------------------------------------------------------------

def test_only_the_operator_can_publish_control(ring):
    run = ring.run
    robot, listener = ring.bus(robot_subject(4)), ring.bus(robot_subject(5))
    world, operator = ring.bus(WORLD), ring.bus(OPERATOR)
    for bus in (listener, world, operator):
        bus.subscribe(keys.control(run))
    lbox, wbox, obox = Inbox(listener), Inbox(world), Inbox(operator)
    until_linked([(wbox, keys.control(run, "x"), lambda p: operator.put(keys.control(run, "x"), p)),
                  (lbox, keys.control(run, "x"), lambda p: operator.put(keys.control(run, "x"), p))])
    for n in range(K):
        robot.put(keys.control(run, "x"), b"robot:%d" % n)
        robot.put(keys.control(run, "stop"), b"robot:%d" % n)
        world.put(keys.control(run, "x"), b"world:%d" % n)  # the world reads control, never sends it
    operator.put(keys.control(run, "stop"), b"operator")
    boxes = [lbox, wbox, obox]
    assert wait_until(boxes, lambda: all(b"operator" in b.payloads(keys.control(run, "stop")) for b in (lbox, wbox)))
    settle(boxes)
    for box in boxes:
        assert not [m for m in box.messages if m.payload.startswith((b"robot:", b"world:"))], box.keys()
    assert wbox.payloads(keys.control(run, "stop")) == [b"operator"]  # the operator's put reaches the world
    assert lbox.payloads(keys.control(run, "stop")) == [b"operator"]  # and robots that listen
    assert obox.messages == []  # its own put does not come back to it, and nobody else may send


# --- f. after a dropout (preserve) -----------------------------------------------------------------------

@pytest.mark.parametrize("name,dropped,new_links,gone_links", [
    ("ring", 3, [(2, 4)], [(2, 3), (3, 4)]),
    ("mh", 3, [(2, 8)], [(3, 8), (0, 3), (3, 4)]),
])
def test_acl_after_dropout_matches_the_rebuilt_graph(tmp_path, name, dropped, new_links, gone_links):
    topo = topology(name)
    alive = np.ones(N, dtype=bool)
    alive[dropped] = False
    a = topo.after_dropout(alive, "preserve")
    for u, v in new_links:
        assert not topo.adjacency[u, v] and a[u, v] and a[v, u], (u, v)
    for u, v in gone_links:
        assert topo.adjacency[u, v] and not a[u, v] and not a[v, u], (u, v)
    assert not a[dropped].any() and not a[:, dropped].any()
    with acl_router(f"drop-{name}", a, tmp_path) as r:
        data, everything = comm_matrix(r, a)  # the dropped robot still connects, subscribes and puts
    assert_matrix(data, everything, a)
    assert everything[dropped].sum() == 0, "the dropped robot must hear nothing"
    assert everything[:, dropped].sum() == 0, "the dropped robot must be heard by no one"
    for u, v in new_links:
        assert data[u, v] == K and data[v, u] == K


# --- g. what the ACL lets through is still validated ------------------------------------------------------

def _valid(sender: int, tick: int, n_cells: int = 2) -> bytes:
    cells = np.arange(n_cells, dtype=np.uint32) * 7
    return encode_robot_message(RobotMessage(sender, tick, 0.2 * tick, (1.0, -2.0, 0.5), cells,
                                             np.ones(n_cells, np.int8), (), -1))


def test_malformed_and_oversized_payloads_are_delivered_then_rejected_by_the_receive_path(ring):
    run, sender, receiver = ring.run, 1, 2
    assert ring.adjacency[receiver, sender]
    garbage = np.random.default_rng(7).bytes(64)
    oversized = _valid(sender, 1, n_cells=300)
    spoofed = _valid(5, 2)  # well-formed, on robot 1's own key, but claims to be robot 5
    valid = _valid(sender, 3)
    assert decode_robot_message(garbage, sender, LIMITS).reason == "malformed"
    assert len(oversized) > 600 and decode_robot_message(oversized, sender, LIMITS).reason == "too_large"
    assert decode_robot_message(spoofed, sender, LIMITS).reason == "spoofed"

    tx, rx = ring.bus(robot_subject(sender)), ring.bus(robot_subject(receiver))
    rx.subscribe(keys.comm(run, sender))
    box = Inbox(rx)
    until_linked([(box, keys.comm(run, sender), lambda p: tx.put(keys.comm(run, sender), p))])
    sent = [garbage, oversized, spoofed, valid]
    for payload in sent:
        tx.put(keys.comm(run, sender), payload)

    def arrived():
        return [m for m in box.messages if m.payload != b"probe"]

    assert wait_until([box], lambda: len(arrived()) >= len(sent))
    settle([box])
    first = arrived()
    # Zenoh carries them untouched and in order: the ACL checks keys, not content
    assert [m.payload for m in first] == sent
    assert all(m.key == keys.comm(run, sender) and m.kind == "put" for m in first)

    path = ReceivePath(MessageLedger(N), LIMITS, 0.5)
    results = []
    for m in first:
        owner = keys.parse(run, m.key).robot
        assert owner == sender
        path.sent(owner, [receiver], len(m.payload))
        results.append(path.arrive(owner, receiver, m.payload))
    assert results[:3] == [None, None, None]
    msg = results[3]
    assert isinstance(msg, RobotMessage) and msg.sender == sender and msg.tick == 3
    np.testing.assert_array_equal(msg.cells, [0, 7])
    led = path.ledger
    assert led.dropped_invalid[sender, receiver] == 3 and led.delivered[sender, receiver] == 1
    assert led.bytes_delivered[sender, receiver] == len(valid)
    assert led.dropped_invalid.sum() == 3 and led.delivered.sum() == 1 and led.check()
    assert path.rejected[receiver] == Counter({"malformed": 1, "too_large": 1, "spoofed": 1})
    assert path.rejected_totals() == {"malformed": 1, "too_large": 1, "spoofed": 1}
    assert path.energy_j[receiver] == 0.5 and path.energy_j.sum() == 0.5

    # the receiver keeps working: more valid messages, from both of its neighbours
    other = ring.bus(robot_subject(3))
    rx.subscribe(keys.comm(run, 3))
    until_linked([(box, keys.comm(run, 3), lambda p: other.put(keys.comm(run, 3), p))])
    tx.put(keys.comm(run, sender), _valid(sender, 4))
    other.put(keys.comm(run, 3), _valid(3, 4))
    assert wait_until([box], lambda: len(arrived()) >= len(sent) + 2)
    settle([box])
    later = arrived()[len(sent):]
    assert len(later) == 2
    out = [path.arrive(keys.parse(run, m.key).robot, receiver, m.payload) for m in later]
    assert sorted(o.sender for o in out if o is not None) == [1, 3]
    assert led.delivered[1, receiver] == 2 and led.delivered[3, receiver] == 1
    assert path.rejected_totals() == {"malformed": 1, "too_large": 1, "spoofed": 1}
