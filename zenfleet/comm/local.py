"""In-process transport for the twin: delivers along the adjacency through the same receive path as Zenoh."""

from __future__ import annotations

import operator
from collections.abc import Callable

import numpy as np

from zenfleet.comm.messages import Rejected, RobotMessage
from zenfleet.comm.receive import ReceivePath
from zenfleet.comm.robot_wire import read_robot_message

# (sender, receiver, message tick) -> the tick it is delivered at (LinkFaults.due_tick)
DueFn = Callable[[int, int, int], int]


_ORDER = operator.itemgetter(1, 2, 3)  # a pending delivery's (message tick, sender, receiver)


def next_tick(sender: int, receiver: int, tick: int) -> int:
    return tick + 1


class LocalTransport:
    """A message of tick t reaches its receivers at tick t + 1 (+ any fault delay), as in the distributed
    fleet where a robot takes its neighbours' previous-tick messages before acting.

    Robot j's payload goes to every live robot i with A[i, j]; like a Zenoh router forwarding one put to
    many subscribers, it is decoded once and the result handed to each receiver's path. Sends are counted
    on publication; messages still delayed at the end are lost in flight (`flush`)."""

    def __init__(self, path: ReceivePath, adjacency: np.ndarray, due: DueFn = next_tick):
        self.path = path
        self.set_adjacency(adjacency)
        self.due = due
        self._pending: list[tuple[int, int, int, int, bytes, RobotMessage | Rejected]] = []

    def set_adjacency(self, adjacency: np.ndarray) -> None:
        self.adjacency = np.array(adjacency, dtype=bool)  # a copy: the receiver lists below must stay its own
        self._receivers = [np.flatnonzero(column).tolist() for column in self.adjacency.T]

    def publish(self, sender: int, payload: bytes, alive: np.ndarray) -> None:
        """`sender` puts `payload` on its key: every live robot that hears it will get it (a dead robot
        sends nothing)."""
        if not alive[sender]:
            return
        decoded = read_robot_message(payload, sender, self.path.limits)
        tick = decoded.tick if isinstance(decoded, RobotMessage) else -1
        receivers = [i for i in self._receivers[sender] if alive[i]]
        self.path.sent(sender, receivers, len(payload))
        for receiver in receivers:
            due = self.due(sender, receiver, tick) if tick >= 0 else 0
            self._pending.append((due, tick, sender, receiver, payload, decoded))

    def deliver(self, tick: int, alive: np.ndarray) -> list[list[RobotMessage]]:
        """Messages due by `tick`, by receiver, in (message tick, sender) order."""
        inbox: list[list[RobotMessage]] = [[] for _ in range(len(self.adjacency))]
        due: list = []
        pending, self._pending = self._pending, []
        for p in pending:
            (due if p[0] <= tick else self._pending).append(p)
        due.sort(key=_ORDER)
        alive_now, arrive = alive.tolist(), self.path.arrive
        for _, _, sender, receiver, payload, decoded in due:
            if not alive_now[receiver]:
                self.path.lost_in_flight(sender, receiver)
                continue
            msg = arrive(sender, receiver, payload, decoded=decoded)
            if msg is not None:
                inbox[receiver].append(msg)
        return inbox

    def flush(self) -> None:
        """The run is over: whatever is still delayed is lost in flight."""
        for _, _, sender, receiver, _, _ in self._pending:
            self.path.lost_in_flight(sender, receiver)
        self._pending = []
