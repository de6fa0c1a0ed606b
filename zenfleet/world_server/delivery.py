"""Task rule for transport: a box is delivered once it stays in its own colour's zone long enough."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from zenfleet.config.schema import GoalZoneConfig


def inside_zones(box_xy: np.ndarray, zones: tuple[GoalZoneConfig, ...]) -> np.ndarray:
    """(B,) whether box k's centre lies inside goal zone k (box k has zone k's colour)."""
    bounds = np.array([z.rect.bounds for z in zones])  # (B, 4): x0, x1, y0, y1
    x, y = box_xy[:, 0], box_xy[:, 1]
    return (x >= bounds[:, 0]) & (x <= bounds[:, 1]) & (y >= bounds[:, 2]) & (y <= bounds[:, 3])


@dataclass
class DeliveryTracker:
    """Per-box timer in control steps: inside since `entered_tick`; leaving resets it; delivery is sticky.

    A box inside at tick t0 and still inside at every tick up to t counts (t - t0) * ctrl_dt seconds, so a
    box placed in its zone at reset is delivered at tick hold_steps (5 s), and not at hold_steps - 1."""

    colours: tuple[str, ...]
    hold_steps: int
    entered_tick: np.ndarray = field(init=False)
    delivered_tick: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.reset(np.zeros(len(self.colours), dtype=bool))

    def reset(self, inside: np.ndarray) -> None:
        self.entered_tick = np.where(inside, 0, -1).astype(np.int64)
        self.delivered_tick = np.full(len(self.colours), -1, dtype=np.int64)

    @property
    def delivered(self) -> np.ndarray:
        return self.delivered_tick >= 0

    def update(self, tick: int, inside: np.ndarray) -> list[dict]:
        """Advance to `tick` given who is inside now; returns the events (entered, left, delivered)."""
        events = []
        for k, colour in enumerate(self.colours):
            was_in = self.entered_tick[k] >= 0
            if inside[k] and not was_in:
                self.entered_tick[k] = tick
                events.append({"kind": "box_entered_zone", "tick": tick, "box": colour})
            elif not inside[k] and was_in:
                held = tick - int(self.entered_tick[k])
                self.entered_tick[k] = -1
                events.append({"kind": "box_left_zone", "tick": tick, "box": colour, "held_steps": held})
            if inside[k] and not self.delivered[k] and tick - self.entered_tick[k] >= self.hold_steps:
                self.delivered_tick[k] = tick
                events.append({"kind": "box_delivered", "tick": tick, "box": colour})
        return events
