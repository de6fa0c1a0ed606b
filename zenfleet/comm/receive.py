"""The receive path every robot message takes, in both transports: fault hook, validation, ledger, energy."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import numpy as np

from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.messages import MessageLimits, Rejected, RobotMessage
from zenfleet.comm.robot_wire import read_robot_message

# fault hook: (sender, receiver, message tick) -> True to deliver, False to drop. Fault injection plugs in here
# (zenfleet.fault_injection.links.LinkFaults.delivers).
LinkFilter = Callable[[int, int, int], bool]


def deliver_all(sender: int, receiver: int, tick: int) -> bool:
    return True


class ReceivePath:
    """Every arriving payload is decoded and validated first (a malformed or spoofed one is counted by reason
    and dropped as invalid: it cannot even say which tick it belongs to); a valid message then meets the link
    faults, decided by (sender, receiver, message tick) alone, so both transports drop the same messages; a
    delivered message costs its receiver `energy_per_message_j` (SPEC: energy per *received* message)."""

    def __init__(self, ledger: MessageLedger, limits: MessageLimits, energy_per_message_j: float,
                 link_filter: LinkFilter = deliver_all):
        self.ledger = ledger
        self.limits = limits
        self.energy_per_message_j = energy_per_message_j
        self.link_filter = link_filter
        self.rejected: list[Counter] = [Counter() for _ in range(ledger.n)]

    def sent(self, sender: int, receivers: list[int], n_bytes: int) -> None:
        """One message of n_bytes from `sender` to each of `receivers` (distinct ids)."""
        count, size = self.ledger.sent[sender], self.ledger.bytes_sent[sender]
        for receiver in receivers:  # element by element: a fancy index costs more for the few receivers of a robot
            count[receiver] += 1
            size[receiver] += n_bytes

    def arrive(self, sender: int, receiver: int, payload: bytes,
               decoded: RobotMessage | Rejected | None = None) -> RobotMessage | None:
        """Pass one payload that `sender` sent to `receiver`; returns the message if delivered. `decoded` may
        supply the decoded payload (decoded once for all receivers, or early to learn its tick)."""
        result = read_robot_message(payload, sender, self.limits) if decoded is None else decoded
        if isinstance(result, Rejected):
            self.ledger.dropped_invalid[sender, receiver] += 1
            self.rejected[receiver][result.reason] += 1
            return None
        if not self.link_filter(sender, receiver, result.tick):
            self.ledger.dropped_fault[sender, receiver] += 1
            return None
        self.ledger.delivered[sender, receiver] += 1
        self.ledger.bytes_delivered[sender, receiver] += len(payload)
        return result

    @property
    def energy_j(self) -> np.ndarray:
        """(N,) energy each robot spent receiving: the per-message cost times its delivered count (counted,
        not accumulated, so it is exact)."""
        return self.ledger.received_by() * self.energy_per_message_j

    def lost_in_flight(self, sender: int, receiver: int) -> None:
        """A message still delayed when the run ended (or whose receiver died first): a fault loss."""
        self.ledger.dropped_fault[sender, receiver] += 1

    def rejected_totals(self) -> dict[str, int]:
        total: Counter = Counter()
        for c in self.rejected:
            total.update(c)
        return dict(total)
