"""The message ledger: per directed link, messages sent, delivered, dropped by fault or as invalid, or lost."""

from __future__ import annotations

import numpy as np


class MessageLedger:
    """Counts per link (sender j, receiver i) as [j, i]. Every message sent on a link ends in exactly one of
    delivered, dropped_fault, dropped_invalid or lost_in_flight (in transport, e.g. while the router was
    restarted: set by `account_lost_in_flight`): `check()` verifies sent = delivered + dropped + lost."""

    FIELDS = ("sent", "delivered", "dropped_fault", "dropped_invalid", "lost_in_flight")

    def __init__(self, n_robots: int):
        self.n = n_robots
        for name in self.FIELDS:
            setattr(self, name, np.zeros((n_robots, n_robots), dtype=np.int64))
        self.bytes_sent = np.zeros((n_robots, n_robots), dtype=np.int64)
        self.bytes_delivered = np.zeros((n_robots, n_robots), dtype=np.int64)

    def violations(self) -> list[tuple[int, int]]:
        """Links whose counts do not add up (empty when the ledger is consistent)."""
        bad = self.sent != self.delivered + self.dropped_fault + self.dropped_invalid + self.lost_in_flight
        return [(int(j), int(i)) for j, i in zip(*np.nonzero(bad), strict=True)]

    def account_lost_in_flight(self, links: np.ndarray) -> None:
        """On `links` (N, N bool) whose transport failed for a while (the router restarted), messages sent
        but neither delivered nor dropped were lost in flight: count them so. A link that delivered more than
        its sender counted stays a violation."""
        residual = self.sent - self.delivered - self.dropped_fault - self.dropped_invalid
        self.lost_in_flight = np.where(links & (residual > 0), residual, 0).astype(np.int64)

    def check(self) -> bool:
        return not self.violations()

    def totals(self) -> dict[str, int]:
        out = {name: int(getattr(self, name).sum()) for name in self.FIELDS}
        out["bytes_sent"] = int(self.bytes_sent.sum())
        out["bytes_delivered"] = int(self.bytes_delivered.sum())
        return out

    def received_by(self) -> np.ndarray:
        """(N,) messages delivered to each robot (what its energy is charged for)."""
        return self.delivered.sum(axis=0)

    def per_link(self) -> list[dict]:
        """Rows for every link that carried anything."""
        rows = []
        for j, i in zip(*np.nonzero(self.sent), strict=True):
            rows.append({"sender": int(j), "receiver": int(i)} | {f: int(getattr(self, f)[j, i]) for f in self.FIELDS})
        return rows
