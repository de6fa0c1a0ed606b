"""The robots' reports at the world: joined (maps, both ends of the ledger), checked, made into rows and metrics."""

from __future__ import annotations

import numpy as np

from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.messages import RobotReport
from zenfleet.config import Config
from zenfleet.metrics import fleet_metrics, timeline_row
from zenfleet.world_server.presence import Presence


class FleetReports:
    """Each robot's latest report (`latest`, filled by the inbox), as the world's metrics read them: robots
    report every fleet.report_every_ticks and once more after the final frame."""

    def __init__(self, cfg: Config, world):
        self.cfg, self.world = cfg, world
        self.n = cfg.world.n_robots
        self.n_cells = world.grid.nx * world.grid.ny
        self.latest: dict[int, RobotReport] = {}

    def joined(self):
        """join_reports of the latest reports."""
        return join_reports(self.latest, self.n, self.n_cells)

    def missing(self, robots, tick: int) -> list[int]:
        """Those of `robots` whose report of `tick` has not come."""
        return [int(i) for i in robots if int(i) not in self.latest or self.latest[int(i)].tick != tick]

    def timeline_row(self, tick: int) -> dict | None:
        """A timeline.csv row from the reports of `tick` (None: none came), the robots that sent one counted
        as live."""
        current = [i for i, r in self.latest.items() if r.tick == tick]
        if not current:
            return None
        logodds, ledger, _, _ = self.joined()
        alive = np.zeros(self.n, dtype=bool)
        alive[current] = True
        return timeline_row(self.cfg, tick=tick, logodds=logodds, ground_truth=self.world.ground_truth_map,
                            alive=alive, delivered=self.world.delivered, ledger=ledger)

    def metrics(self, topology: str, adjacency: np.ndarray, presence: Presence, expected: np.ndarray) -> dict:
        """fleet_metrics from the final reports, with the ledger check."""
        logodds, ledger, rejected, reported = self.joined()
        # A robot that was lost at some point (killed: its process, and its counts, started over) or never
        # reported has only part of its side of the ledger.
        check = check_ledger(ledger, reported & ~presence.restarted, expected, presence.link_gaps)
        world = self.world
        out = fleet_metrics(
            self.cfg, tick=world.tick, seed=self.cfg.seed, topology=topology, box_colours=world.box_colours,
            delivered=world.delivered, logodds=logodds, ground_truth=world.ground_truth_map, ledger=ledger,
            rejected=rejected, alive=reported & presence.alive,  # a killed robot's last report is not a live map
            adjacency=adjacency,
        )
        return out | check


def join_reports(reports: dict[int, RobotReport], n: int, n_cells: int):
    """The robots' latest reports joined: maps (N, cells), the ledger from both ends (what each robot sent,
    what each received), rejection counts, and who reported."""
    ledger = MessageLedger(n)
    logodds = np.zeros((n, n_cells), dtype=np.float32)
    rejected: dict[str, int] = {}
    for i, r in reports.items():
        logodds[i] = r.logodds
        ledger.delivered[:, i], ledger.dropped_fault[:, i] = r.received[:, 0], r.received[:, 1]
        ledger.dropped_invalid[:, i], ledger.bytes_delivered[:, i] = r.received[:, 2], r.received[:, 3]
        ledger.sent[i, :], ledger.bytes_sent[i, :] = r.sent[:, 0], r.sent[:, 1]
        for reason, count in r.rejected.items():
            rejected[reason] = rejected.get(reason, 0) + count
    reported = np.zeros(n, dtype=bool)
    reported[list(reports)] = True
    return logodds, ledger, rejected, reported


def check_ledger(ledger: MessageLedger, complete: np.ndarray, expected: np.ndarray, link_gaps: int) -> dict:
    """The ledger check of a fleet run. `complete`: robots whose side of the ledger is whole (they reported
    and were never lost); links touching any other cannot be checked, the others must balance. After a router
    gap (`link_gaps`), what the router never forwarded counts as lost in flight first (in `ledger`)."""
    checkable = complete[:, None] & complete[None, :]
    if link_gaps:
        ledger.account_lost_in_flight(checkable)
    bad = [(j, i) for j, i in ledger.violations() if checkable[j, i]]
    used = ~checkable & (ledger.sent + ledger.delivered > 0)
    return {"ledger_ok": not bad, "ledger_violations": bad,
            "ledger_unchecked_links": sorted((int(j), int(i)) for j, i in zip(*np.nonzero(used), strict=True)),
            "ledger_incomplete_robots": np.flatnonzero(~complete & expected).tolist()}
