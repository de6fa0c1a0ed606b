"""A run's fault plan from its config: the link-fault timeline, scheduled robot faults, pre-run dropout."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zenfleet.config.errors import ConfigError
from zenfleet.fault_injection.state import (
    ROBOT_ACTIONS,
    FaultError,
    FaultState,
    FaultTimeline,
    apply,
    parse_links,
    parse_robot,
)

DROPOUT_STREAM = 0xD0


@dataclass(frozen=True)
class RobotFault:
    """A scheduled kill, hang or revive of one robot at a tick boundary."""

    tick: int
    action: str
    robot: int
    args: tuple[float, ...] = ()


def check_faults(faults, n: int) -> None:
    """Every link and schedule entry parses (ConfigError naming the entry otherwise)."""
    for k, link in enumerate(faults.links):
        try:
            parse_links(link.link, n)
        except FaultError as exc:
            raise ConfigError(f"faults.links.{k}.link", str(exc)) from None
    state = FaultState()
    for k, entry in enumerate(faults.schedule):
        try:
            state = apply(state, entry.action, entry.target, tuple(entry.args), n)
        except FaultError as exc:
            raise ConfigError(f"faults.schedule.{k}", str(exc)) from None
    if faults.dropout > 0 and round(faults.dropout * n) >= n:
        raise ConfigError("faults.dropout", f"{faults.dropout} of {n} robots leaves none")


def base_state(faults, n: int, mode: str = "lockstep") -> FaultState:
    """The state at tick 0: loss model, delay (ticks in lockstep, ms in real time), per-link overrides."""
    delay, jitter = ((faults.delay_ticks, faults.jitter_ticks) if mode == "lockstep"
                     else (round(faults.delay_ms), round(faults.jitter_ms)))
    links = tuple((j, i, link.loss) for link in faults.links for j, i in parse_links(link.link, n))
    return FaultState(loss=faults.packet_loss, burst_loss=faults.burst_loss, burst_length=faults.burst_length,
                      delay=int(delay), jitter=int(jitter), link_loss=links)


def build_timeline(faults, n: int, mode: str = "lockstep") -> FaultTimeline:
    """Tick 0's state, then each scheduled link-level change at its tick (in tick order, stable)."""
    timeline = FaultTimeline([0], [base_state(faults, n, mode)])
    for entry in sorted(faults.schedule, key=lambda e: e.tick):
        if entry.action in ROBOT_ACTIONS:
            continue
        state = apply(timeline.state_at(entry.tick), entry.action, entry.target, tuple(entry.args), n)
        timeline.change(entry.tick, state)
    return timeline


def robot_faults(faults, n: int) -> list[RobotFault]:
    return sorted((RobotFault(e.tick, e.action, parse_robot(e.target, n), tuple(e.args))
                   for e in faults.schedule if e.action in ROBOT_ACTIONS), key=lambda f: f.tick)


def dropped_robots(seed: int, n: int, fraction: float) -> list[int]:
    """round(fraction * n) robots chosen uniformly without replacement, seeded by the run seed."""
    k = int(round(fraction * n))
    if k <= 0:
        return []
    rng = np.random.default_rng([seed, DROPOUT_STREAM])
    return sorted(int(i) for i in rng.choice(n, size=k, replace=False))
