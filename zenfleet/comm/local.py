"""In-process transport for the twin: delivers along the adjacency through the same receive path as Zenoh."""

from __future__ import annotations

import numpy as np

from zenfleet.comm.messages import Rejected, RobotMessage, decode_robot_message
from zenfleet.comm.receive import ReceivePath


class LocalTransport:
    """Messages published at tick t are delivered at tick t + 1 (one control step of latency, as in the
    distributed fleet where a robot waits for its neighbours' previous-tick messages).

    Robot j's payload goes to every live robot i with A[i, j]; like a Zenoh router forwarding one put to
    many subscribers, the payload is decoded once and that result handed to each receiver's path."""

    def __init__(self, path: ReceivePath, adjacency: np.ndarray):
        self.path = path
        self.adjacency = np.asarray(adjacency, dtype=bool)
        self._outbox: list[tuple[int, bytes]] = []

    def set_adjacency(self, adjacency: np.ndarray) -> None:
        self.adjacency = np.asarray(adjacency, dtype=bool)

    def publish(self, sender: int, payload: bytes) -> None:
        self._outbox.append((sender, payload))

    def deliver(self, tick: int, alive: np.ndarray) -> list[list[RobotMessage]]:
        """Hand last tick's payloads to their receivers; returns each robot's delivered messages by sender id."""
        inbox: list[list[RobotMessage]] = [[] for _ in range(len(self.adjacency))]
        outbox, self._outbox = self._outbox, []
        for sender, payload in sorted(outbox, key=lambda item: item[0]):
            if not alive[sender]:
                continue
            decode = _decode_once(payload, sender, self.path.limits)
            for receiver in np.flatnonzero(self.adjacency[:, sender] & alive):
                receiver = int(receiver)
                self.path.sent(sender, receiver, len(payload))
                msg = self.path.arrive(sender, receiver, tick, payload, decode=decode)
                if msg is not None:
                    inbox[receiver].append(msg)
        return inbox


def _decode_once(payload: bytes, sender: int, limits):
    cache: list[RobotMessage | Rejected] = []

    def decode() -> RobotMessage | Rejected:
        if not cache:
            cache.append(decode_robot_message(payload, sender, limits))
        return cache[0]

    return decode
