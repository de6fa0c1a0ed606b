"""Fault state and commands: what is wrong with the links and robots from a given tick on (pure).

A FaultState is immutable; commands (from the config's schedule or live from `zenfleet fault`) turn one
state into the next. A FaultTimeline holds the states with the tick each took effect, so every process can
tell which rules applied to a message of any tick."""

from __future__ import annotations

import bisect
import functools
import re
from dataclasses import dataclass, field, replace

from zenfleet.config.errors import BURST_LENGTH, DELAY, PROBABILITY, WAIT_S, Range
from zenfleet.topologies.ids import RobotIdError, parse_id, parse_ids

LINK_ACTIONS = ("loss", "burst", "delay", "cut", "heal", "partition", "silence", "unsilence")
ROBOT_ACTIONS = ("kill", "hang", "revive")
ACTIONS = LINK_ACTIONS + ROBOT_ACTIONS
# Each action's target ("": none; a trailing "?": optional) and how many numbers it takes (fewest, most).
GRAMMAR: dict[str, tuple[str, int, int]] = {
    "loss": ("link?", 1, 1), "burst": ("", 1, 2), "delay": ("", 1, 2), "cut": ("link", 0, 0),
    "heal": ("link?", 0, 0), "partition": ("groups", 0, 0), "silence": ("robot", 0, 0),
    "unsilence": ("robot", 0, 0), "kill": ("robot", 0, 0), "hang": ("robot", 0, 1), "revive": ("robot", 0, 0),
}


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

    @functools.cached_property
    def quiet(self) -> bool:
        """No fault at all: every message delivered, on time (asked for every message: computed once)."""
        return self == FaultState(burst_length=self.burst_length)  # a burst length alone changes nothing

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
    try:
        return parse_id(target, n)
    except RobotIdError as exc:
        raise FaultError(str(exc)) from None


def parse_links(target: str, n: int) -> list[tuple[int, int]]:
    """'3-8' (both directions) or '3>8' (3 to 8 only) -> directed (sender, receiver) links."""
    m = re.fullmatch(r"\s*([0-9]+)\s*([->])\s*([0-9]+)\s*", target or "")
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
        try:
            groups.append(tuple(parse_ids(part, n, allow_empty=False)))
        except RobotIdError as exc:
            raise FaultError(f"partition {target!r} (groups of ids like '0-4/5-9'): {exc}") from None
    if len(groups) < 2:
        raise FaultError(f"a partition needs at least two groups, got {target!r}")
    flat = [r for g in groups for r in g]
    if len(flat) != len(set(flat)):
        raise FaultError(f"partition groups overlap: {target!r}")
    return tuple(groups)


def _number(args: tuple[float, ...], k: int, rule: Range, what: str, default: float = 0.0) -> float:
    if len(args) <= k:
        return default
    problem = rule.problem(args[k])
    if problem is not None:
        raise FaultError(f"{what}: {problem}")
    return float(args[k])


def check_shape(action: str, target: str, args: tuple[float, ...]) -> None:
    """The action is known, has a target if it needs one (none if it takes none) and as many numbers as it takes."""
    if action not in GRAMMAR:
        raise FaultError(f"unknown fault action {action!r} (known: {', '.join(ACTIONS)})")
    kind, lo, hi = GRAMMAR[action]
    if kind and not kind.endswith("?") and not target:
        raise FaultError(f"{action} needs a target ({kind})")
    if not kind and target:
        raise FaultError(f"{action} takes no target (got {target!r})")
    if not lo <= len(args) <= hi:
        raise FaultError(f"{action} takes {lo}..{hi} numbers, got {len(args)}")


def apply(state: FaultState, action: str, target: str, args: tuple[float, ...], n: int) -> FaultState:
    """The state after one command (robot-level ones do not change it, but are checked just the same): the one
    check of a fault command, scheduled or live, of its target against the fleet of n and of its numbers."""
    check_shape(action, target, args)
    if action == "loss":
        p = _number(args, 0, PROBABILITY, "loss")
        if target:
            links = parse_links(target, n)
            rest = tuple(x for x in state.link_loss if (x[0], x[1]) not in links)
            return replace(state, link_loss=rest + tuple((j, i, p) for j, i in links))
        return replace(state, loss=p, burst_loss=0.0)
    if action == "burst":
        mean = _number(args, 0, PROBABILITY, "burst mean loss")
        length = _number(args, 1, BURST_LENGTH, "burst length", default=1.0)
        return replace(state, burst_loss=mean, burst_length=length, loss=0.0)
    if action == "delay":
        delay, jitter = _number(args, 0, DELAY, "delay"), _number(args, 1, DELAY, "delay jitter")
        return replace(state, delay=int(round(delay)), jitter=int(round(jitter)))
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
    parse_robot(target, n)  # kill, hang, revive
    _number(args, 0, WAIT_S, "hang seconds")
    return state


@dataclass
class FaultTimeline:
    """FaultStates with the tick each took effect (the first at tick 0)."""

    ticks: list[int] = field(default_factory=lambda: [0])
    states: list[FaultState] = field(default_factory=lambda: [FaultState()])

    def state_at(self, tick: int) -> FaultState:
        if len(self.ticks) == 1:  # no scheduled change: asked for every message, so worth the shortcut
            return self.states[0]
        return self.states[max(0, bisect.bisect_right(self.ticks, tick) - 1)]

    def change(self, tick: int, state: FaultState) -> None:
        """From `tick` on, `state` applies (replacing any later change: changes arrive in tick order)."""
        k = bisect.bisect_left(self.ticks, tick)
        self.ticks, self.states = self.ticks[:k] + [tick], self.states[:k] + [state]

    @property
    def longest_delay(self) -> int:
        """The most any state of the timeline holds a message back (delay plus jitter: ticks, or ms)."""
        return max(s.delay + s.jitter for s in self.states)

    def to_list(self) -> list:
        return [[t, s.to_dict()] for t, s in zip(self.ticks, self.states, strict=True)]

    @classmethod
    def from_list(cls, items: list) -> FaultTimeline:
        return cls([int(t) for t, _ in items], [FaultState.from_dict(s) for _, s in items])
