"""Fault state and commands: what is wrong with the links and robots from a given tick on (pure).

A FaultState is immutable; commands (from the config's schedule or live from `zenfleet fault`) turn one
state into the next. A FaultTimeline holds the states with the tick each took effect, so every process can
tell which rules applied to a message of any tick."""

from __future__ import annotations

import bisect
import re
from dataclasses import dataclass, field, replace

LINK_ACTIONS = ("loss", "burst", "delay", "cut", "heal", "partition", "silence", "unsilence")
ROBOT_ACTIONS = ("kill", "hang", "revive")
ACTIONS = LINK_ACTIONS + ROBOT_ACTIONS


class FaultError(ValueError):
    """A fault command that cannot be applied (bad target or arguments)."""


@dataclass(frozen=True)
class FaultState:
    loss: float = 0.0  # Bernoulli, per message, receiver side
    burst_loss: float = 0.0  # Gilbert-Elliott mean loss (0: off)
    burst_length: float = 1.0  # mean burst length in messages
    delay: int = 0  # extra ticks (lockstep) or ms (real time) before a message is delivered
    jitter: int = 0  # uniform extra 0..jitter on top of delay
    link_loss: tuple[tuple[int, int, float], ...] = ()  # per-link Bernoulli overrides (sender, receiver, p)
    cuts: frozenset[tuple[int, int]] = frozenset()  # directed (sender, receiver) links that deliver nothing
    partition: tuple[tuple[int, ...], ...] = ()  # groups; links between groups deliver nothing
    silenced: frozenset[int] = frozenset()  # robots that send nothing

    def link_p(self, sender: int, receiver: int) -> float | None:
        for j, i, p in self.link_loss:
            if (j, i) == (sender, receiver):
                return p
        return None

    def blocked(self, sender: int, receiver: int) -> bool:
        if (sender, receiver) in self.cuts:
            return True
        if self.partition:
            group = {r: g for g, members in enumerate(self.partition) for r in members}
            return group.get(sender, -1) != group.get(receiver, -2)
        return False

    def to_dict(self) -> dict:
        return {"loss": self.loss, "burst_loss": self.burst_loss, "burst_length": self.burst_length,
                "delay": self.delay, "jitter": self.jitter, "link_loss": [list(x) for x in self.link_loss],
                "cuts": sorted(list(c) for c in self.cuts), "partition": [list(g) for g in self.partition],
                "silenced": sorted(self.silenced)}

    @classmethod
    def from_dict(cls, d: dict) -> FaultState:
        return cls(float(d["loss"]), float(d["burst_loss"]), float(d["burst_length"]), int(d["delay"]),
                   int(d["jitter"]), tuple((int(j), int(i), float(p)) for j, i, p in d["link_loss"]),
                   frozenset((int(j), int(i)) for j, i in d["cuts"]),
                   tuple(tuple(int(r) for r in g) for g in d["partition"]), frozenset(int(r) for r in d["silenced"]))


def parse_robot(target: str, n: int) -> int:
    if not target.strip().isdigit() or not 0 <= int(target) < n:
        raise FaultError(f"not a robot of this fleet (0..{n - 1}): {target!r}")
    return int(target)


def parse_links(target: str, n: int) -> list[tuple[int, int]]:
    """'3-8' (both directions) or '3>8' (3 to 8 only) -> directed (sender, receiver) links."""
    m = re.fullmatch(r"\s*(\d+)\s*([->])\s*(\d+)\s*", target or "")
    if not m:
        raise FaultError(f"a link is 'A-B' (both ways) or 'A>B' (A to B), got {target!r}")
    a, b = parse_robot(m.group(1), n), parse_robot(m.group(3), n)
    if a == b:
        raise FaultError(f"a link joins two robots, got {target!r}")
    return [(a, b), (b, a)] if m.group(2) == "-" else [(a, b)]


def parse_groups(target: str, n: int) -> tuple[tuple[int, ...], ...]:
    """'0-4/5-9' or '0,1,2/3-9' -> disjoint groups of robot ids."""
    groups = []
    for part in (target or "").split("/"):
        members: set[int] = set()
        for item in filter(None, (x.strip() for x in part.split(","))):
            lo, _, hi = item.partition("-")
            if not lo.isdigit() or (hi and not hi.isdigit()):
                raise FaultError(f"a partition is groups of ids like '0-4/5-9', got {target!r}")
            members.update(range(int(lo), int(hi or lo) + 1))
        if not members:
            raise FaultError(f"empty group in partition {target!r}")
        if max(members) >= n:
            raise FaultError(f"partition {target!r} names robots outside 0..{n - 1}")
        groups.append(tuple(sorted(members)))
    if len(groups) < 2:
        raise FaultError(f"a partition needs at least two groups, got {target!r}")
    flat = [r for g in groups for r in g]
    if len(flat) != len(set(flat)):
        raise FaultError(f"partition groups overlap: {target!r}")
    return tuple(groups)


def _probability(args: tuple[float, ...], k: int, what: str) -> float:
    if len(args) <= k or not 0.0 <= float(args[k]) <= 1.0:
        raise FaultError(f"{what} needs a probability in [0, 1]")
    return float(args[k])


def apply(state: FaultState, action: str, target: str, args: tuple[float, ...], n: int) -> FaultState:
    """The state after one link-level command (robot-level ones do not change it)."""
    if action == "loss":
        p = _probability(args, 0, "loss")
        if target:
            links = parse_links(target, n)
            rest = tuple(x for x in state.link_loss if (x[0], x[1]) not in links)
            return replace(state, link_loss=rest + tuple((j, i, p) for j, i in links))
        return replace(state, loss=p, burst_loss=0.0)
    if action == "burst":
        mean = _probability(args, 0, "burst")
        length = float(args[1]) if len(args) > 1 else 1.0
        if length < 1.0:
            raise FaultError("burst length is at least 1 message")
        return replace(state, burst_loss=mean, burst_length=length, loss=0.0)
    if action == "delay":
        if not args or args[0] < 0 or (len(args) > 1 and args[1] < 0):
            raise FaultError("delay needs a non-negative amount (and optionally a jitter)")
        return replace(state, delay=int(round(args[0])), jitter=int(round(args[1])) if len(args) > 1 else 0)
    if action == "cut":
        return replace(state, cuts=state.cuts | frozenset(parse_links(target, n)))
    if action == "heal":
        if target:
            return replace(state, cuts=state.cuts - frozenset(parse_links(target, n)))
        return replace(state, cuts=frozenset(), partition=())
    if action == "partition":
        return replace(state, partition=parse_groups(target, n))
    if action == "silence":
        return replace(state, silenced=state.silenced | {parse_robot(target, n)})
    if action == "unsilence":
        return replace(state, silenced=state.silenced - {parse_robot(target, n)})
    if action in ROBOT_ACTIONS:
        parse_robot(target, n)
        return state
    raise FaultError(f"unknown fault action {action!r} (known: {', '.join(ACTIONS)})")


@dataclass
class FaultTimeline:
    """FaultStates with the tick each took effect (the first at tick 0)."""

    ticks: list[int] = field(default_factory=lambda: [0])
    states: list[FaultState] = field(default_factory=lambda: [FaultState()])

    def state_at(self, tick: int) -> FaultState:
        return self.states[max(0, bisect.bisect_right(self.ticks, tick) - 1)]

    def change(self, tick: int, state: FaultState) -> None:
        """From `tick` on, `state` applies (replacing any later change: changes arrive in tick order)."""
        k = bisect.bisect_left(self.ticks, tick)
        self.ticks, self.states = self.ticks[:k] + [tick], self.states[:k] + [state]

    def to_list(self) -> list:
        return [[t, s.to_dict()] for t, s in zip(self.ticks, self.states, strict=True)]

    @classmethod
    def from_list(cls, items: list) -> FaultTimeline:
        return cls([int(t) for t, _ in items], [FaultState.from_dict(s) for _, s in items])
