"""ACL compiler: an adjacency matrix to the Zenoh router's access_control config (pure, golden-tested).

Default deny; one subject per robot (`robot_00` ...), plus `world` and `operator`. Flows are seen from the
router: ingress = from that client into the router, egress = from the router to that client. Robot i:
  - may put only its own message, action and report keys;
  - may subscribe only to its own sensor key, its in-neighbours' message keys (A[i, j] = 1), world/** and
    control/** (it may read control messages, never send them);
  - is forwarded exactly those (egress put). Either layer alone enforces the graph (the security tests widen
    each in turn); a subscription no single rule wholly covers is refused whole, silently;
  - learns that subscribers exist for its own keys (egress declare_subscriber: without it delivery is erratic);
  - declares its own liveliness token and watches its neighbours' (in and out) and the world's.
A directed link j -> i is open exactly when j may put comm/j and i is forwarded comm/j.
"""

from __future__ import annotations

import numpy as np

from zenfleet.comm import keys

PUT = ["put"]  # nothing deletes: least privilege
SUB = ["declare_subscriber"]
TOKEN = ["liveliness_token"]
LIVE_SUB = ["declare_liveliness_subscriber", "liveliness_query"]
REPLY = ["reply"]


def robot_subject(i: int) -> str:
    return f"robot_{i:02d}"


WORLD, OPERATOR = "world", "operator"


def subjects(n_robots: int) -> list[str]:
    return [robot_subject(i) for i in range(n_robots)] + [WORLD, OPERATOR]


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": sorted(key_exprs)}


def compile_acl(run: str, adjacency: np.ndarray, auth: str = "usrpwd") -> dict:
    """The `access_control` section for `run` enforcing `adjacency` (A[i, j]: i receives j's messages).
    Subjects are matched on their user name (`usrpwd`) or their certificate's common name (`tls`)."""
    a = np.asarray(adjacency, dtype=bool)
    n = len(a)
    rules: list[dict] = []
    policies: list[dict] = []

    def grant(subject: str, subject_rules: list[dict]) -> None:
        rules.extend(subject_rules)
        policies.append({"id": f"{subject}_policy", "rules": [r["id"] for r in subject_rules],
                         "subjects": [subject]})

    for i in range(n):
        s = robot_subject(i)
        own = [keys.comm(run, i), keys.action(run, i), keys.report(run, i)]
        heard = [keys.comm(run, j) for j in np.flatnonzero(a[i])]
        readable = [keys.sensors(run, i), *heard, keys.world(run), keys.control(run)]
        linked = np.flatnonzero(a[i] | a[:, i])  # in- and out-neighbours: whom it waits for and counts sends to
        watched = [keys.alive(run, j) for j in linked] + [keys.alive(run, "world")]
        grant(s, [
            _rule(f"{s}_put", "ingress", PUT, own),
            _rule(f"{s}_sub", "ingress", SUB, readable),
            _rule(f"{s}_recv", "egress", PUT, readable),
            _rule(f"{s}_subscribers", "egress", SUB, own),
            _rule(f"{s}_token", "ingress", TOKEN, [keys.alive(run, i)]),
            _rule(f"{s}_watch", "ingress", LIVE_SUB, watched),
            _rule(f"{s}_watched", "egress", TOKEN + REPLY, watched),
        ])
    robot_any = f"{keys.run_root(run)}/robot/*"
    grant(WORLD, [
        _rule("world_put", "ingress", PUT, [f"{robot_any}/sensors", keys.world(run)]),
        _rule("world_sub", "ingress", SUB, [f"{robot_any}/action", f"{robot_any}/report", keys.control(run)]),
        _rule("world_recv", "egress", PUT, [f"{robot_any}/action", f"{robot_any}/report", keys.control(run)]),
        _rule("world_subscribers", "egress", SUB, [f"{robot_any}/sensors", keys.world(run)]),
        _rule("world_token", "ingress", TOKEN, [keys.alive(run, "world")]),
        _rule("world_watch", "ingress", LIVE_SUB, [keys.alive(run, "*")]),
        _rule("world_watched", "egress", TOKEN + REPLY, [keys.alive(run, "*")]),
    ])
    grant(OPERATOR, [
        _rule("operator_put", "ingress", PUT, [keys.control(run)]),
        _rule("operator_sub", "ingress", SUB, [keys.world(run), keys.control(run)]),
        _rule("operator_recv", "egress", PUT, [keys.world(run), keys.control(run)]),
        _rule("operator_subscribers", "egress", SUB, [keys.control(run)]),
        _rule("operator_watch", "ingress", LIVE_SUB, [keys.alive(run, "*")]),
        _rule("operator_watched", "egress", TOKEN + REPLY, [keys.alive(run, "*")]),
    ])
    if auth not in ("usrpwd", "tls"):
        raise ValueError(f"unknown auth {auth!r}")
    field = "usernames" if auth == "usrpwd" else "cert_common_names"
    subject_list = [{"id": s, field: [s]} for s in subjects(n)]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subject_list,
            "policies": policies}
