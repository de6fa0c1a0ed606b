"""Which robots are in the run: their liveliness tokens, judged against the world's own link to the router."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from zenfleet.comm.zenoh_session import LINK_RACE_S


class LinkGap(NamedTuple):
    down_at: float
    up_at: float | None  # None: still down
    awaited: set[int]  # robots present before the gap, not yet seen again


class Presence:
    """The robots present (`alive`), ever present, and restarted (lost at some point: killed, or their own link
    dropped, so their side of the ledger is incomplete), from liveliness tokens and the world's link state.

    When the world's own link to the router goes (a router restart), every token looks gone at once: that is a
    gap, not N losses. Zenoh reports the link after or before the tokens it takes with it, so a token gone
    without a kill that the world asked for counts as a loss only once LINK_RACE_S passed with the link up.
    After a gap the run waits until every robot present before it shows its token again; one that does not
    within `rejoin_s` is lost. `event(kind, **fields)` records what happens (robot_lost, robot_back,
    router_link_lost, router_link_back)."""

    def __init__(self, n: int, rejoin_s: float, event: Callable[..., None],
                 clock: Callable[[], float] = time.monotonic):
        self.alive = np.zeros(n, dtype=bool)
        self.ever_alive = np.zeros(n, dtype=bool)
        self.restarted = np.zeros(n, dtype=bool)
        self.rejoin_s, self.event, self.clock = rejoin_s, event, clock
        self.started = False  # before the run starts, tokens come and go without events
        self.gap: LinkGap | None = None
        self.link_gaps = 0
        self.killing: set[int] = set()  # robots whose kill the world asked for: their loss is no link's
        self.pending_loss: dict[int, float] = {}  # robot -> when its token went (a loss not yet settled)

    def token(self, robot: int, alive: bool, connected: bool) -> None:
        """Robot `robot`'s token appeared or went; `connected`: the world's link is up as far as it knows."""
        if self.gap is not None:  # our own link is down or just back: a gone token says nothing
            if alive:
                self.gap.awaited.discard(robot)
                if not self.alive[robot]:  # lost before the gap (or a loss misread): back now
                    self._set(robot, True)
            return
        if not alive and robot in self.killing and connected:  # the loss the world asked for: no doubt
            self.killing.discard(robot)
        elif not alive and self.alive[robot] and self.started:
            self.pending_loss.setdefault(robot, self.clock())
            return
        self.pending_loss.pop(robot, None)
        self._set(robot, alive)

    def settle(self) -> None:
        """Losses whose LINK_RACE_S has passed with the link up count now."""
        now = self.clock()
        for robot, at in list(self.pending_loss.items()):
            if now - at >= LINK_RACE_S:
                del self.pending_loss[robot]
                self._set(robot, False)

    def link(self, up: bool) -> None:
        """The world's connection to the router went down or came back."""
        now = self.clock()
        if not up:
            self.link_gaps += 1
            self.pending_loss.clear()  # those tokens went with the link, not with their robots
            self.gap = LinkGap(now, None, set())
            self.event("router_link_lost", t_mono=now)
        elif self.gap is not None:
            self.gap = LinkGap(self.gap.down_at, now, {int(r) for r in np.flatnonzero(self.alive)})
            self.event("router_link_back", gap_s=round(now - self.gap.down_at, 3), t_mono=now)

    def in_gap(self) -> bool:
        """Whether the run waits on the router link: down, or back with robots not yet seen again. A link down
        for 2 x rejoin_s is a TimeoutError (no router is coming back)."""
        gap = self.gap
        if gap is None:
            return False
        now = self.clock()
        if gap.up_at is None:
            if now - gap.down_at > 2 * self.rejoin_s:
                raise TimeoutError(f"no router for {2 * self.rejoin_s:.0f} s")
            return True
        if gap.awaited and now - gap.up_at < self.rejoin_s:
            return True
        self.gap = None
        for robot in sorted(gap.awaited):  # gone during the gap: lost for good
            self.pending_loss.pop(robot, None)
            self._set(robot, False)
        return False

    def _set(self, robot: int, alive: bool) -> None:
        was = bool(self.alive[robot])
        self.alive[robot] = alive
        self.ever_alive[robot] |= alive
        if self.started and was != alive:
            self.event("robot_lost" if was else "robot_back", robot=robot, t_mono=self.clock())
            # Messages in flight while its link was down were lost in transport, unaccountably.
            self.restarted[robot] |= was
