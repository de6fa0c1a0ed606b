"""Link faults at the receiver (the paper's model): loss, bursts, cuts, partitions and delay, seeded.

Every random decision is a counter-based draw from (run seed, sender, receiver, message tick, purpose): the
same message meets the same fate whichever transport carries it and in whatever order messages are
processed. Burst loss is a Gilbert two-state chain per link advanced once per tick (so its state at a tick
does not depend on which messages were looked at before): in the bad state every message is lost, in the
good state none; with mean loss L and mean burst length B (in ticks, one message per tick) the chain leaves
the bad state with probability r = 1/B and enters it with p = L r / (1 - L)."""

from __future__ import annotations

from zenfleet.fault_injection.state import FaultTimeline

_MASK = (1 << 64) - 1
_DROP, _GOOD_TO_BAD, _BAD_TO_GOOD, _START, _JITTER = 1, 2, 3, 4, 5


def _mix(x: int) -> int:
    """splitmix64's finaliser: a well-mixed 64-bit hash of x."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


def link_key(seed: int, sender: int, receiver: int) -> int:
    return _mix(_mix(_mix(seed & _MASK) ^ (sender & _MASK)) ^ (receiver & _MASK))


def uniform(seed: int, sender: int, receiver: int, tick: int, purpose: int, key: int | None = None) -> float:
    """A uniform [0, 1) draw determined by its arguments alone (`key`: link_key(seed, sender, receiver),
    if the caller has it)."""
    h = link_key(seed, sender, receiver) if key is None else key
    h = _mix(_mix(h ^ (tick & _MASK)) ^ purpose)
    return (h >> 11) * (1.0 / (1 << 53))


class LinkFaults:
    """Decides, for a message of tick t on link sender -> receiver, whether it is lost and how late it is."""

    def __init__(self, seed: int, timeline: FaultTimeline | None = None):
        self.seed = seed
        self.timeline = timeline or FaultTimeline()
        self._chains: dict[tuple[int, int], list[bool]] = {}  # per link: bad state at ticks 0..k
        self._keys: dict[tuple[int, int], int] = {}

    def _u(self, sender: int, receiver: int, tick: int, purpose: int) -> float:
        key = self._keys.get((sender, receiver))
        if key is None:
            key = self._keys[(sender, receiver)] = link_key(self.seed, sender, receiver)
        return uniform(self.seed, sender, receiver, tick, purpose, key)

    def set_timeline(self, timeline: FaultTimeline) -> None:
        """New rules from some tick on: chain states from the first difference on are recomputed."""
        old = list(zip(self.timeline.ticks, self.timeline.states, strict=True))
        new = list(zip(timeline.ticks, timeline.states, strict=True))
        first = next((min(a[0], b[0]) for a, b in zip(old, new, strict=False) if a != b), None)
        if first is None and len(old) != len(new):
            first = (old if len(old) > len(new) else new)[min(len(old), len(new))][0]
        self.timeline = timeline
        if first is not None:
            for chain in self._chains.values():
                del chain[first:]

    def lost(self, sender: int, receiver: int, tick: int) -> bool:
        state = self.timeline.state_at(tick)
        if state.quiet:
            return False
        if state.blocked(sender, receiver):
            return True
        p = state.link_p(sender, receiver)
        if p is not None:
            return self._u(sender, receiver, tick, _DROP) < p
        if state.burst_loss > 0:
            return self._bad(sender, receiver, tick)
        return state.loss > 0 and self._u(sender, receiver, tick, _DROP) < state.loss

    def delivers(self, sender: int, receiver: int, tick: int) -> bool:
        """The receive path's link filter."""
        return not self.lost(sender, receiver, tick)

    def delay(self, sender: int, receiver: int, tick: int) -> int:
        """Extra ticks (lockstep) or milliseconds (real time) before the message of `tick` is delivered."""
        state = self.timeline.state_at(tick)
        if state.jitter <= 0:
            return state.delay
        return state.delay + int(self._u(sender, receiver, tick, _JITTER) * (state.jitter + 1))

    def due_tick(self, sender: int, receiver: int, tick: int) -> int:
        """Lockstep: the tick whose step merges the message `sender` sent at `tick` (the next one, plus any
        delay): in the robot process and in the twin alike."""
        return tick + 1 + self.delay(sender, receiver, tick)

    def silenced(self, robot: int, tick: int) -> bool:
        return robot in self.timeline.state_at(tick).silenced

    def _bad(self, sender: int, receiver: int, tick: int) -> bool:
        chain = self._chains.setdefault((sender, receiver), [])
        while len(chain) <= tick:
            k = len(chain)
            state = self.timeline.state_at(k)
            mean, length = state.burst_loss, max(state.burst_length, 1.0)
            if mean <= 0:
                chain.append(False)
                continue
            if mean >= 1:
                chain.append(True)
                continue
            r = 1.0 / length
            p = min(1.0, mean * r / (1.0 - mean))
            if k == 0 or self.timeline.state_at(k - 1).burst_loss <= 0:  # (re)start in the stationary state
                chain.append(self._u(sender, receiver, k, _START) < mean)
            elif chain[k - 1]:
                chain.append(self._u(sender, receiver, k, _BAD_TO_GOOD) >= r)
            else:
                chain.append(self._u(sender, receiver, k, _GOOD_TO_BAD) < p)
        return chain[tick]

    def edges(self, adjacency, alive, tick: int) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
        """The communication graph of `tick`: (sender, receiver) links whose message of this tick gets through,
        and those whose message is lost (live, unsilenced senders; live receivers)."""
        delivered, dropped = [], []
        n = len(adjacency)
        for j in range(n):
            if not alive[j] or self.silenced(j, tick):
                continue
            for i in range(n):
                if adjacency[i][j] and alive[i]:
                    (dropped if self.lost(j, i, tick) else delivered).append((j, i))
        return delivered, dropped
