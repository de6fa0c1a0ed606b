"""The world's join of the robots' reports and its ledger check (which links count, lost in flight after a gap)."""

from __future__ import annotations

import numpy as np

from zenfleet.comm.messages import RobotReport
from zenfleet.config import load_config
from zenfleet.grid import GridSpec
from zenfleet.world_server.reports import FleetReports, check_ledger, join_reports

N, CELLS = 3, 4


def _report(i: int, sent_to: dict[int, int], received_from: dict[int, int]) -> RobotReport:
    received = np.zeros((N, 4), np.int64)
    sent = np.zeros((N, 2), np.int64)
    for j, k in received_from.items():
        received[j] = (k, 0, 0, 10 * k)
    for j, k in sent_to.items():
        sent[j] = (k, 10 * k)
    return RobotReport(i, 5, np.full(CELLS, i, np.float32), received, sent, {"malformed": i})


def test_reports_join_into_maps_both_ends_of_the_ledger_and_rejections():
    reports = {0: _report(0, {1: 4}, {}), 1: _report(1, {}, {0: 4})}
    logodds, ledger, rejected, reported = join_reports(reports, N, CELLS)
    assert logodds[1].tolist() == [1.0] * CELLS and logodds[2].tolist() == [0.0] * CELLS
    assert ledger.sent[0, 1] == 4 and ledger.delivered[0, 1] == 4 and ledger.bytes_delivered[0, 1] == 40
    assert rejected == {"malformed": 1} and reported.tolist() == [True, True, False]


def test_only_links_between_complete_robots_are_checked():
    reports = {0: _report(0, {1: 4, 2: 3}, {}), 1: _report(1, {}, {0: 3})}  # one of 0's four to 1 never came
    _, ledger, _, reported = join_reports(reports, N, CELLS)
    check = check_ledger(ledger, reported, np.ones(N, bool), link_gaps=0)
    assert not check["ledger_ok"] and check["ledger_violations"] == [(0, 1)]
    assert check["ledger_unchecked_links"] == [(0, 2)] and check["ledger_incomplete_robots"] == [2]


def test_after_a_router_gap_what_never_arrived_is_lost_in_flight():
    reports = {0: _report(0, {1: 4}, {}), 1: _report(1, {}, {0: 3})}
    _, ledger, _, reported = join_reports(reports, N, CELLS)
    check = check_ledger(ledger, reported, np.array([True, True, False]), link_gaps=1)
    assert check["ledger_ok"] and ledger.lost_in_flight[0, 1] == 1 and ledger.totals()["lost_in_flight"] == 1


class _World:
    """What the reports are read against: a 2 x 2 grid, all free, one box delivered."""

    grid = GridSpec(cell_m=1.0, x0_m=0.0, y0_m=0.0, nx=2, ny=2)
    ground_truth_map = np.zeros((2, 2), dtype=np.int8)
    delivered = np.array([True, False])
    tick = 5


def test_a_timeline_row_counts_the_robots_that_reported_that_tick_as_live():
    reports = FleetReports(load_config(None, [f"world.n_robots={N}"]), _World())
    assert reports.timeline_row(5) is None and reports.missing([0, 1, 2], 5) == [0, 1, 2]
    reports.latest = {0: _report(0, {1: 4}, {}), 1: _report(1, {}, {0: 4})}
    reports.latest[1].logodds[:] = -3.0  # robot 1 knows every cell is free
    row = reports.timeline_row(5)
    assert row["alive"] == 2 and row["map_accuracy"] == 50.0 and row["map_accuracy_union"] == 100.0
    assert row["transport"] == 1 and row["messages_sent"] == 4 and row["messages_delivered"] == 4
    assert reports.timeline_row(6) is None and reports.missing([0, 1, 2], 5) == [2]
