"""The robots' reports joined at the world: their maps, both ends of the message ledger, and its check."""

from __future__ import annotations

import numpy as np

from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.messages import RobotReport


def join_reports(reports: dict[int, RobotReport], n: int, n_cells: int):
    """The robots' latest reports joined: maps (N, cells), the ledger from both ends (what each robot sent,
    what each received), rejection counts, and who reported."""
    ledger = MessageLedger(n)
    logodds = np.zeros((n, n_cells), dtype=np.float32)
    rejected: dict[str, int] = {}
    for i, r in reports.items():
        logodds[i] = r.logodds
        ledger.delivered[:, i], ledger.dropped_fault[:, i] = r.received[:, 0], r.received[:, 1]
        ledger.dropped_invalid[:, i], ledger.bytes_delivered[:, i] = r.received[:, 2], r.received[:, 3]
        ledger.sent[i, :], ledger.bytes_sent[i, :] = r.sent[:, 0], r.sent[:, 1]
        for reason, count in r.rejected.items():
            rejected[reason] = rejected.get(reason, 0) + count
    reported = np.zeros(n, dtype=bool)
    reported[list(reports)] = True
    return logodds, ledger, rejected, reported


def check_ledger(ledger: MessageLedger, complete: np.ndarray, expected: np.ndarray, link_gaps: int) -> dict:
    """The ledger check of a fleet run. `complete`: robots whose side of the ledger is whole (they reported
    and were never lost); links touching any other cannot be checked, the others must balance. After a router
    gap (`link_gaps`), what the router never forwarded counts as lost in flight first (in `ledger`)."""
    checkable = complete[:, None] & complete[None, :]
    if link_gaps:
        ledger.account_lost_in_flight(checkable)
    bad = [(j, i) for j, i in ledger.violations() if checkable[j, i]]
    used = ~checkable & (ledger.sent + ledger.delivered > 0)
    return {"ledger_ok": not bad, "ledger_violations": bad,
            "ledger_unchecked_links": sorted((int(j), int(i)) for j, i in zip(*np.nonzero(used), strict=True)),
            "ledger_incomplete_robots": np.flatnonzero(~complete & expected).tolist()}
