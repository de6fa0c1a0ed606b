"""The robot core's messages, composed by one kernel call for every row: exactly what the message's fields,
encoded one by one, give (head from the brain's state, the delta that fits the budget)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from zenfleet.comm.messages import BoxSighting, RobotMessage
from zenfleet.comm.robot_wire import encode_robot_message, max_cells_within
from zenfleet.config import load_config
from zenfleet.robot_agent.brain import Decision, RobotBrains
from zenfleet.robot_io.frame import SensorFrame


def _frame(cfg, rng, tick: int, n: int) -> SensorFrame:
    w = cfg.world
    k = len(w.goal_zones)
    poses = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(-4, 4, n), rng.uniform(-3, 3, n)])
    return SensorFrame(tick, tick * w.ctrl_dt_s, rng.uniform(0.2, w.lidar.max_range_m * 1.1, (n, w.lidar.n_beams)),
                       poses, np.zeros((n, 2)), np.zeros(n), np.zeros((n, 2)), rng.random((n, k)) < 0.5,
                       rng.uniform(0.3, 3, (n, k)), rng.uniform(-1, 1, (n, k)))


@pytest.mark.parametrize("budget", [128, 300, 600, 4000])
def test_each_rows_message_is_its_fields_encoded(budget):
    cfg = load_config(None, [f"comm.budget_bytes={budget}"])
    n = 6
    rng = np.random.default_rng(budget)
    brains = RobotBrains(cfg, np.arange(n) + 2)
    for tick in range(4):  # scans and box sightings of different ages
        brains.perceive([[] for _ in range(n)], _frame(cfg, rng, tick, n))
        rows = [0, 2, 5] if tick == 3 else None
        intents = rng.integers(-1, len(cfg.world.goal_zones), n)
        before = copy.deepcopy(brains)
        payloads = brains.respond(Decision(np.full(n, 3), intents), rows)
        for row, payload in zip(range(n) if rows is None else rows, payloads, strict=True):
            t = int(before.tick[row])
            boxes = tuple(BoxSighting(k, *before.boxes.xy[row, k].tolist(), t - int(s))
                          for k, s in enumerate(before.boxes.seen_tick[row]) if s >= 0)
            head = RobotMessage(int(before.ids[row]), t, t * cfg.world.ctrl_dt_s, tuple(before.odom[row].tolist()),
                                boxes=boxes, intent=int(intents[row]))
            cells, values = before.maps.take_delta(row, max_cells_within(head, budget, before.maps.n_cells))
            expected = encode_robot_message(RobotMessage(head.sender, t, head.time_s, head.pose, cells, values, boxes,
                                                         head.intent))
            assert payload == expected
            assert len(payload) <= budget or len(cells) == 0
        np.testing.assert_array_equal(brains.maps.sent_q, before.maps.sent_q)  # marked sent, as take_delta marks
