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

from zenfleet.comm import keys
from zenfleet.comm.acl import OPERATOR, WORLD, compile_acl, robot_subject, subjects
from zenfleet.comm.credentials import read_credentials
from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.messages import MessageLimits, RobotMessage, decode_robot_message
from zenfleet.comm.receive import ReceivePath
from zenfleet.comm.robot_wire import encode_robot_message
from zenfleet.comm.zenoh_session import Bus, client_config
from zenfleet.topologies import graphs

PRESETS = ("fc", "ring", "sw", "sw4", "mh")
LIMITS = MessageLimits(600, 102 * 102, 10, 4)


# --- the helper itself -----------------------------------------------------------------------------------

def test_router_helper_writes_private_credentials_and_stops_the_router(tmp_path, zenoh):
    a = graphs.ring(3)
    with zenoh.router("helper", a, tmp_path) as r:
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

def directed(n: int) -> np.ndarray:
    """One-way links (the presets are all symmetric): i hears i - 1 (a one-way ring), 0 hears 5, 7 hears 2."""
    a = np.zeros((n, n), dtype=bool)
    for i in range(n):
        a[i, (i - 1) % n] = True
    a[0, 5] = a[7, 2] = True
    return a


@pytest.mark.parametrize("name", [*PRESETS, "directed"])
def test_deliveries_match_the_adjacency_exactly(name, tmp_path, zenoh, acl_check):
    n = acl_check.N
    a = directed(n) if name == "directed" else acl_check.topology(name).adjacency
    assert a.shape == (n, n) and not np.diag(a).any()
    if name != "fc":
        assert (~a & ~np.eye(n, dtype=bool)).any(), "the preset must have forbidden pairs to test"
    with zenoh.router(f"acl-{name}", a, tmp_path) as r:
        data, everything = acl_check.comm_matrix(r, a)
        assert r.proc.poll() is None
    acl_check.assert_matrix(data, everything, a)


def _widened(run: str, a: np.ndarray, rule: str, extra: list[str]) -> dict:
    """compile_acl with every robot's `rule` (sub: what it may subscribe to, recv: what it is forwarded) widened."""
    acl = compile_acl(run, a)
    for r in acl["rules"]:
        if r["id"].startswith("robot_") and r["id"].endswith(f"_{rule}"):
            r["key_exprs"] = sorted(set(r["key_exprs"]) | set(extra))
    return acl


@pytest.mark.parametrize("layer", ["egress_put_alone", "ingress_subscribe_alone"])
def test_each_acl_layer_alone_enforces_the_graph(tmp_path, layer, zenoh, acl_check):
    """Defence in depth: the robot's ingress subscribe rule and its egress put rule each enforce the graph
    on their own (the other one widened to every comm key). With the subscribe rule widened, a comm/*
    subscription is admitted and the egress rule filters it sample by sample: it gets exactly the allowed
    part (contrast test_greedy_wildcard_subscription_gets_no_more_than_allowed)."""
    run, a = f"layer-{layer.split('_')[0]}", directed(acl_check.N)
    rule = "sub" if layer == "egress_put_alone" else "recv"
    acl = _widened(run, a, rule, [keys.comm(run, "*"), f"{keys.run_root(run)}/**"])
    with zenoh.router(run, a, tmp_path, access_control=acl) as r:
        greedy = r.bus(robot_subject(3))
        greedy.subscribe(keys.comm(run, "*"))
        gbox = zenoh.Inbox(greedy)
        data, everything = acl_check.comm_matrix(r, a)
        zenoh.settle([gbox])
    acl_check.assert_matrix(data, everything, a)
    got = Counter(m.key for m in gbox.messages if m.payload.startswith(b"data:"))
    if layer == "egress_put_alone":
        assert got == {keys.comm(run, 2): acl_check.K}  # robot 3 hears only robot 2 in the directed graph
    else:
        assert got == {}  # the wildcard subscription is refused whole at ingress


# --- shared router: the 10-robot ring (robot i hears i - 1 and i + 1) ------------------------------------

RING_RUN = "acl-shared"


@pytest.fixture(scope="module")
def ring_router(zenoh, acl_check, tmp_path_factory):
    """One router for all tests of this static ACL."""
    with zenoh.router(RING_RUN, graphs.ring(acl_check.N), tmp_path_factory.mktemp(RING_RUN)) as handle:
        yield handle


@pytest.fixture
def ring(ring_router):
    yield ring_router
    ring_router.close_buses()


# --- b. spoofing -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("spoofer,victim", [(0, 1), (0, 5), (7, 3)])
def test_spoofing_another_robots_keys_delivers_nothing(ring, spoofer, victim, zenoh, acl_check):
    run, a = ring.run, ring.adjacency
    robots = {i: ring.bus(robot_subject(i)) for i in range(ring.n)}
    world, operator = ring.bus(WORLD), ring.bus(OPERATOR)
    for i, bus in robots.items():
        if i != victim:
            bus.subscribe(keys.comm(run, victim))  # granted only to the victim's in-neighbours
    robots[victim].subscribe(keys.sensors(run, victim))
    world.subscribe(keys.action(run, victim))
    world.subscribe(keys.report(run, victim))
    operator.subscribe(keys.world(run))
    boxes = {i: zenoh.Inbox(b) for i, b in robots.items()}
    wbox, obox = zenoh.Inbox(world), zenoh.Inbox(operator)
    hearers = [i for i in range(ring.n) if a[i, victim]]
    assert len(hearers) == 2

    genuine = {  # key -> (who really owns it, who must receive it)
        keys.comm(run, victim): (robots[victim], [boxes[i] for i in hearers]),
        keys.action(run, victim): (robots[victim], [wbox]),
        keys.report(run, victim): (robots[victim], [wbox]),
        keys.sensors(run, victim): (world, [boxes[victim]]),
        keys.world(run, "status"): (world, [obox]),
    }
    zenoh.until_linked([(box, key, (lambda p, b=owner, k=key: b.put(k, p)))
                        for key, (owner, rx) in genuine.items() for box in rx])
    for n in range(acl_check.K):
        for key in genuine:
            robots[spoofer].put(key, b"spoof:%d" % n)
    for key, (owner, _) in genuine.items():
        owner.put(key, b"after")
    all_boxes = [*boxes.values(), wbox, obox]
    assert zenoh.wait_until(all_boxes, lambda: all(box.payloads(key).count(b"after") == 1
                                                   for key, (_, rx) in genuine.items() for box in rx))
    zenoh.settle(all_boxes)
    for key, (_, rx) in genuine.items():
        for box in rx:
            assert box.payloads(key).count(b"after") == 1, f"the genuine owner's put on {key} must arrive"
    leaked = sorted({m.key for b in all_boxes for m in b.messages if m.payload.startswith(b"spoof")})
    assert not leaked, f"spoofed puts delivered on {leaked}"
    non_hearers = [boxes[i] for i in range(ring.n) if i != victim and not a[i, victim]]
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
def test_greedy_wildcard_subscription_gets_no_more_than_allowed(ring, pattern, zenoh):
    run, a, me = ring.run, ring.adjacency, 3
    root = keys.run_root(run)
    robots = {i: ring.bus(robot_subject(i)) for i in range(ring.n)}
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
    for i in range(ring.n):
        world.subscribe(keys.action(run, i))
        world.subscribe(keys.report(run, i))
    world.subscribe(keys.control(run))
    operator.subscribe(keys.world(run))
    boxes = {i: zenoh.Inbox(b) for i, b in robots.items()}
    wbox, obox, gbox = zenoh.Inbox(world), zenoh.Inbox(operator), zenoh.Inbox(greedy)

    publications = []  # (publisher bus, key, payload, [inboxes that must get it])
    for i in range(ring.n):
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
    zenoh.until_linked([(box, key, (lambda p, b=pub, k=key: b.put(k, p)))
                        for pub, key, _, rx in publications for box in rx])
    for pub, key, payload, _ in publications:
        pub.put(key, payload)
    for pub, key in forbidden:
        pub.put(key, b"forbidden")
    everyone = [*boxes.values(), wbox, obox, gbox]
    assert zenoh.wait_until(everyone, lambda: all(payload in box.payloads(key)
                                                  for _, key, payload, rx in publications for box in rx))
    zenoh.settle(everyone)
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
            out["bus"] = Bus(client_config(endpoint, user, password))
        except Exception as exc:  # noqa: BLE001 - the exception is the result
            out["error"] = exc

    t = threading.Thread(target=go, daemon=True)
    t.start()
    t.join(timeout_s)
    assert not t.is_alive(), f"opening a session as {user!r} hung for {timeout_s} s"
    return ("bus", out["bus"]) if "bus" in out else ("error", out["error"])


def _bad_credentials(c: dict[str, dict]) -> dict[str, tuple]:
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
def test_bad_credentials_cannot_open_a_session(ring, case, zenoh, acl_check):
    run = ring.run
    user, password = _bad_credentials(ring.credentials)[case]
    rx = ring.bus(robot_subject(2))  # robot 2 hears robot 1
    rx.subscribe(keys.comm(run, 1))
    world = ring.bus(WORLD)
    world.subscribe(keys.action(run, 1))
    boxes = [zenoh.Inbox(rx), zenoh.Inbox(world)]
    kind, value = _open_within(ring.endpoint, user, password)
    if kind == "bus":  # not what Zenoh 1.10.2 does; if it ever connects, it must still move no data
        bad = ring.track(value)
        bad.subscribe(keys.comm(run, 0))
        bad.subscribe(keys.sensors(run, 1))
        for _ in range(acl_check.K):
            bad.put(keys.comm(run, 1), b"intruder")
            bad.put(keys.action(run, 1), b"intruder")
        zenoh.settle(boxes + [zenoh.Inbox(bad)])
    # Observed: the router refuses the link during authentication and zenoh.open raises at once.
    assert kind == "error", f"a session as {user!r} was opened"
    assert isinstance(value, ConnectionError) and "Unable to connect" in str(value), repr(value)
    # the router is unharmed and the genuine robot 1 still gets through
    assert ring.proc.poll() is None
    genuine = ring.bus(robot_subject(1))
    zenoh.until_linked([(boxes[0], keys.comm(run, 1), lambda p: genuine.put(keys.comm(run, 1), p)),
                        (boxes[1], keys.action(run, 1), lambda p: genuine.put(keys.action(run, 1), p))])
    zenoh.settle(boxes)
    assert not [m for b in boxes for m in b.messages if m.payload == b"intruder"]


def test_valid_credentials_of_every_subject_open_a_session(ring):
    for s in subjects(ring.n):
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

def test_only_the_operator_can_publish_control(ring, zenoh, acl_check):
    run = ring.run
    robot, listener = ring.bus(robot_subject(4)), ring.bus(robot_subject(5))
    world, operator = ring.bus(WORLD), ring.bus(OPERATOR)
    for bus in (listener, world, operator):
        bus.subscribe(keys.control(run))
    lbox, wbox, obox = zenoh.Inbox(listener), zenoh.Inbox(world), zenoh.Inbox(operator)
    zenoh.until_linked([(wbox, keys.control(run, "x"), lambda p: operator.put(keys.control(run, "x"), p)),
                        (lbox, keys.control(run, "x"), lambda p: operator.put(keys.control(run, "x"), p))])
    for n in range(acl_check.K):
        robot.put(keys.control(run, "x"), b"robot:%d" % n)
        robot.put(keys.control(run, "stop"), b"robot:%d" % n)
        world.put(keys.control(run, "x"), b"world:%d" % n)  # the world reads control, never sends it
    operator.put(keys.control(run, "stop"), b"operator")
    boxes = [lbox, wbox, obox]
    assert zenoh.wait_until(boxes, lambda: all(b"operator" in b.payloads(keys.control(run, "stop"))
                                               for b in (lbox, wbox)))
    zenoh.settle(boxes)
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
def test_acl_after_dropout_matches_the_rebuilt_graph(tmp_path, name, dropped, new_links, gone_links, zenoh, acl_check):
    topo = acl_check.topology(name)
    alive = np.ones(acl_check.N, dtype=bool)
    alive[dropped] = False
    a = topo.after_dropout(alive, "preserve")
    for u, v in new_links:
        assert not topo.adjacency[u, v] and a[u, v] and a[v, u], (u, v)
    for u, v in gone_links:
        assert topo.adjacency[u, v] and not a[u, v] and not a[v, u], (u, v)
    assert not a[dropped].any() and not a[:, dropped].any()
    with zenoh.router(f"drop-{name}", a, tmp_path) as r:
        data, everything = acl_check.comm_matrix(r, a)  # the dropped robot still connects, subscribes and puts
    acl_check.assert_matrix(data, everything, a)
    assert everything[dropped].sum() == 0, "the dropped robot must hear nothing"
    assert everything[:, dropped].sum() == 0, "the dropped robot must be heard by no one"
    for u, v in new_links:
        assert data[u, v] == acl_check.K and data[v, u] == acl_check.K


# --- g. what the ACL lets through is still validated ------------------------------------------------------

def _valid(sender: int, tick: int, n_cells: int = 2) -> bytes:
    cells = np.arange(n_cells, dtype=np.uint32) * 7
    return encode_robot_message(RobotMessage(sender, tick, 0.2 * tick, (1.0, -2.0, 0.5), cells,
                                             np.ones(n_cells, np.int8), (), -1))


def test_malformed_and_oversized_payloads_are_delivered_then_rejected_by_the_receive_path(ring, zenoh):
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
    box = zenoh.Inbox(rx)
    zenoh.until_linked([(box, keys.comm(run, sender), lambda p: tx.put(keys.comm(run, sender), p))])
    sent = [garbage, oversized, spoofed, valid]
    for payload in sent:
        tx.put(keys.comm(run, sender), payload)

    def arrived():
        return [m for m in box.messages if m.payload != b"probe"]

    assert zenoh.wait_until([box], lambda: len(arrived()) >= len(sent))
    zenoh.settle([box])
    first = arrived()
    # Zenoh carries them untouched and in order: the ACL checks keys, not content
    assert [m.payload for m in first] == sent
    assert all(m.key == keys.comm(run, sender) and m.kind == "put" for m in first)

    path = ReceivePath(MessageLedger(ring.n), LIMITS, 0.5)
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
    zenoh.until_linked([(box, keys.comm(run, 3), lambda p: other.put(keys.comm(run, 3), p))])
    tx.put(keys.comm(run, sender), _valid(sender, 4))
    other.put(keys.comm(run, 3), _valid(3, 4))
    assert zenoh.wait_until([box], lambda: len(arrived()) >= len(sent) + 2)
    zenoh.settle([box])
    later = arrived()[len(sent):]
    assert len(later) == 2
    out = [path.arrive(keys.parse(run, m.key).robot, receiver, m.payload) for m in later]
    assert sorted(o.sender for o in out if o is not None) == [1, 3]
    assert led.delivered[1, receiver] == 2 and led.delivered[3, receiver] == 1
    assert path.rejected_totals() == {"malformed": 1, "too_large": 1, "spoofed": 1}
