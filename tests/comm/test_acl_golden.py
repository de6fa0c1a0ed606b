"""Golden test of the ACL compiler (zenfleet.comm.acl.compile_acl) and structural checks of what it emits.

The golden files were generated once with the current code (`python -m tests.comm.test_acl_golden` rewrites
them) and reviewed by hand against the acl.py docstring. Any change to the compiled ACL shows up here and must
be reviewed again: the ACL is what keeps robots that are not linked from hearing each other."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from zenfleet.comm import keys
from zenfleet.comm.acl import OPERATOR, WORLD, compile_acl, robot_subject, subjects
from zenfleet.config import load_config
from zenfleet.topologies import build_topology, graphs

GOLDEN_DIR = Path(__file__).parent / "golden"
RUN = "golden"
FLOWS = {"ingress", "egress"}
MESSAGES = {"put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
            "declare_liveliness_subscriber", "liveliness_query"}


def directed4() -> np.ndarray:
    """4 robots: robot 1 hears robot 0 (one way only); robots 2 and 3 hear each other."""
    a = np.zeros((4, 4), dtype=bool)
    a[1, 0] = True
    a[2, 3] = a[3, 2] = True
    return a


CASES = {"ring3": lambda: graphs.ring(3), "directed4": directed4}


def golden_path(name: str) -> Path:
    return GOLDEN_DIR / f"acl_{name}.json"


def write_golden() -> None:
    GOLDEN_DIR.mkdir(exist_ok=True)
    for name, make in CASES.items():
        golden_path(name).write_text(json.dumps(compile_acl(RUN, make()), indent=2) + "\n")


def preset(name: str, n: int = 10) -> np.ndarray:
    cfg = load_config(None, [f"topology.name={name}", f"world.n_robots={n}"])
    return build_topology(cfg.topology, n).adjacency


# --- golden ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(CASES))
def test_compile_acl_matches_golden(name):
    expected = json.loads(golden_path(name).read_text())
    got = json.loads(json.dumps(compile_acl(RUN, CASES[name]())))  # what the router config file will hold
    assert got == expected  # exact: every rule, key list and its order, every policy and subject


def test_golden_ring3_reviewed_by_hand():
    """The reviewed content, spelled out for robot 0 of the ring (hears 1 and 2) - independent of the file."""
    acl = json.loads(golden_path("ring3").read_text())
    r = "zenfleet/golden"
    rules = {x["id"]: x for x in acl["rules"]}
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert [s["id"] for s in acl["subjects"]] == ["robot_00", "robot_01", "robot_02", "world", "operator"]
    assert rules["robot_00_put"] == {"id": "robot_00_put", "permission": "allow", "flows": ["ingress"],
                                     "messages": ["put"],
                                     "key_exprs": [f"{r}/comm/0", f"{r}/robot/0/action", f"{r}/robot/0/report"]}
    readable = [f"{r}/comm/1", f"{r}/comm/2", f"{r}/control/**", f"{r}/robot/0/sensors", f"{r}/world/**"]
    assert rules["robot_00_sub"]["key_exprs"] == readable and rules["robot_00_sub"]["flows"] == ["ingress"]
    assert rules["robot_00_sub"]["messages"] == ["declare_subscriber"]
    assert rules["robot_00_recv"]["key_exprs"] == readable and rules["robot_00_recv"]["flows"] == ["egress"]
    assert rules["robot_00_recv"]["messages"] == ["put"]
    assert rules["robot_00_subscribers"]["flows"] == ["egress"]
    assert rules["robot_00_subscribers"]["key_exprs"] == rules["robot_00_put"]["key_exprs"]
    assert rules["robot_00_token"]["key_exprs"] == [f"{r}/alive/0"]
    watched = [f"{r}/alive/1", f"{r}/alive/2", f"{r}/alive/world"]
    assert rules["robot_00_watch"]["key_exprs"] == watched
    assert rules["robot_00_watch"]["messages"] == ["declare_liveliness_subscriber", "liveliness_query"]
    assert rules["robot_00_watched"]["key_exprs"] == watched
    assert rules["robot_00_watched"]["messages"] == ["liveliness_token", "reply"]
    assert rules["world_put"]["key_exprs"] == [f"{r}/robot/*/sensors", f"{r}/world/**"]
    assert rules["operator_put"]["key_exprs"] == [f"{r}/control/**"]
    assert len(acl["rules"]) == 3 * 7 + 7 + 6


def test_golden_directed4_one_way_link():
    acl = json.loads(golden_path("directed4").read_text())
    rules = {x["id"]: x for x in acl["rules"]}
    r = "zenfleet/golden"
    assert f"{r}/comm/0" in rules["robot_01_recv"]["key_exprs"]  # 1 hears 0 ...
    assert f"{r}/comm/1" not in rules["robot_00_recv"]["key_exprs"]  # ... but 0 does not hear 1
    assert rules["robot_00_recv"]["key_exprs"] == [f"{r}/control/**", f"{r}/robot/0/sensors", f"{r}/world/**"]
    # liveliness is watched both ways along the one-way link (whom it waits for, whom it counts sends to)
    assert rules["robot_00_watch"]["key_exprs"] == [f"{r}/alive/1", f"{r}/alive/world"]
    assert rules["robot_01_watch"]["key_exprs"] == [f"{r}/alive/0", f"{r}/alive/world"]
    assert rules["robot_02_recv"]["key_exprs"] == [f"{r}/comm/3", f"{r}/control/**", f"{r}/robot/2/sensors",
                                                   f"{r}/world/**"]
    assert rules["robot_03_watch"]["key_exprs"] == [f"{r}/alive/2", f"{r}/alive/world"]


# --- structure -------------------------------------------------------------------------------------------

STRUCT_CASES = {**CASES, **{p: (lambda p=p: preset(p)) for p in ("fc", "ring", "sw", "sw4", "mh")}}


@pytest.fixture(params=sorted(STRUCT_CASES))
def compiled(request):
    a = np.asarray(STRUCT_CASES[request.param](), dtype=bool)
    return a, compile_acl(RUN, a)


def test_policies_reference_existing_rules_and_subjects(compiled):
    a, acl = compiled
    n = len(a)
    rule_ids = [r["id"] for r in acl["rules"]]
    subject_ids = [s["id"] for s in acl["subjects"]]
    assert len(set(rule_ids)) == len(rule_ids), "rule ids must be unique"
    assert subject_ids == subjects(n) == [robot_subject(i) for i in range(n)] + [WORLD, OPERATOR]
    assert all(s["usernames"] == [s["id"]] for s in acl["subjects"])
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
    used_rules, used_subjects = [], []
    for p in acl["policies"]:
        assert set(p["rules"]) <= set(rule_ids), p["id"]
        assert set(p["subjects"]) <= set(subject_ids), p["id"]
        used_rules += p["rules"]
        used_subjects += p["subjects"]
    assert sorted(used_rules) == sorted(rule_ids), "every rule belongs to exactly one policy"
    assert sorted(used_subjects) == sorted(subject_ids), "every subject has exactly one policy"
    for r in acl["rules"]:
        assert r["permission"] == "allow"  # default deny: the rules only open paths
        assert len(r["flows"]) == 1 and set(r["flows"]) <= FLOWS
        assert r["messages"] and set(r["messages"]) <= MESSAGES
        assert r["key_exprs"] == sorted(r["key_exprs"]) and len(set(r["key_exprs"])) == len(r["key_exprs"])


def _rules_of(acl: dict, subject: str) -> dict[str, dict]:
    policy = next(p for p in acl["policies"] if p["subjects"] == [subject])
    by_id = {r["id"]: r for r in acl["rules"]}
    return {rid.removeprefix(f"{subject}_"): by_id[rid] for rid in policy["rules"]}


def test_robot_put_rule_allows_only_its_own_keys(compiled):
    a, acl = compiled
    for i in range(len(a)):
        rules = _rules_of(acl, robot_subject(i))
        put = rules["put"]
        assert put["flows"] == ["ingress"] and put["messages"] == ["put"]
        assert put["key_exprs"] == sorted([keys.comm(RUN, i), keys.action(RUN, i), keys.report(RUN, i)])
        # no other ingress rule of the robot lets it put anything
        others = [r for name, r in rules.items() if name != "put" and r["flows"] == ["ingress"]]
        assert not any({"put", "delete"} & set(r["messages"]) for r in others)


def test_robot_egress_put_is_exactly_in_neighbours_plus_own_sensors_world_control(compiled):
    a, acl = compiled
    for i in range(len(a)):
        rules = _rules_of(acl, robot_subject(i))
        expected = sorted([keys.comm(RUN, int(j)) for j in np.flatnonzero(a[i])]
                          + [keys.sensors(RUN, i), keys.world(RUN), keys.control(RUN)])
        recv = rules["recv"]
        assert recv["flows"] == ["egress"] and recv["messages"] == ["put"]
        assert recv["key_exprs"] == expected
        assert rules["sub"]["flows"] == ["ingress"] and rules["sub"]["key_exprs"] == expected
        egress_puts = [r for r in rules.values() if r["flows"] == ["egress"] and {"put", "delete"} & set(r["messages"])]
        assert egress_puts == [recv], "only one rule may forward data to a robot"


def test_only_the_owner_may_put_its_comm_key_and_only_the_operator_control(compiled):
    a, acl = compiled
    n = len(a)
    putters: dict[str, set[str]] = {}
    for p in acl["policies"]:
        for rid in p["rules"]:
            r = next(x for x in acl["rules"] if x["id"] == rid)
            if r["flows"] == ["ingress"] and "put" in r["messages"]:
                for k in r["key_exprs"]:
                    putters.setdefault(k, set()).update(p["subjects"])
    for i in range(n):
        assert putters[keys.comm(RUN, i)] == {robot_subject(i)}
        assert putters[keys.action(RUN, i)] == {robot_subject(i)}
    assert putters[keys.control(RUN)] == {OPERATOR}
    assert putters[keys.world(RUN)] == {WORLD}
    assert putters[f"{keys.run_root(RUN)}/robot/*/sensors"] == {WORLD}


def test_directed_link_open_exactly_when_adjacency_says(compiled):
    """Link j -> i open <=> j may put comm/j and i is forwarded comm/j (the docstring's definition)."""
    a, acl = compiled
    n = len(a)
    for i in range(n):
        recv = set(_rules_of(acl, robot_subject(i))["recv"]["key_exprs"])
        for j in range(n):
            can_put = keys.comm(RUN, j) in _rules_of(acl, robot_subject(j))["put"]["key_exprs"]
            assert (can_put and keys.comm(RUN, j) in recv) == bool(a[i, j]), (i, j)


def test_run_id_is_checked():
    with pytest.raises(ValueError):
        compile_acl("bad/run", graphs.ring(3))


if __name__ == "__main__":
    write_golden()


def test_no_rule_grants_delete():
    """Least privilege: no process deletes keys, so no rule may allow it."""
    acl = compile_acl(RUN, directed4())
    assert not any("delete" in r["messages"] for r in acl["rules"])
