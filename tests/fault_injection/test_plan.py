"""Fault plans from the config: validation, timeline, scheduled robot faults, pre-run dropout."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import ConfigError, load_config
from zenfleet.fault_injection.plan import build_timeline, dropped_robots, robot_faults


def test_schedule_from_a_preset(tmp_path):
    path = tmp_path / "f.toml"
    path.write_text("""
[faults]
packet_loss = 0.1
delay_ticks = 1
[[faults.links]]
link = "2>4"
loss = 0.9
[[faults.schedule]]
tick = 30
action = "cut"
target = "3-8"
[[faults.schedule]]
tick = 10
action = "kill"
target = "5"
[[faults.schedule]]
tick = 60
action = "loss"
args = [0.3]
""")
    cfg = load_config(path)
    timeline = build_timeline(cfg.faults, 10)
    assert timeline.ticks == [0, 30, 60]
    assert timeline.state_at(0).loss == 0.1 and timeline.state_at(0).link_p(2, 4) == 0.9
    assert timeline.state_at(0).link_p(4, 2) is None and timeline.state_at(45).blocked(8, 3)
    assert timeline.state_at(60).loss == 0.3 and timeline.state_at(60).blocked(3, 8)  # changes accumulate
    assert [(f.tick, f.action, f.robot) for f in robot_faults(cfg.faults, 10)] == [(10, "kill", 5)]
    assert build_timeline(cfg.faults, 10, "realtime").state_at(0).delay == 0  # ms there: delay_ms


@pytest.mark.parametrize("overrides,key", [
    (["faults.packet_loss=1.5"], "faults.packet_loss"),
    (["faults.packet_loss=0.1", "faults.burst_loss=0.2"], "faults.burst_loss"),
    (["faults.burst_length=0.5"], "faults.burst_length"),
    (["faults.dropout=1.0"], "faults.dropout"),
    (["faults.dropout=0.97"], "faults.dropout"),
    (['faults.links=[{link = "3-3", loss = 0.5}]'], "faults.links.0.link"),
    (['faults.links=[{link = "3-4", loss = 2.0}]'], "faults.links.0.loss"),
    (['faults.schedule=[{tick = 5, action = "kill", target = "12"}]'], "faults.schedule.0"),
    (['faults.schedule=[{tick = 5, action = "explode"}]'], "faults.schedule.0.action"),
    (['faults.schedule=[{tick = -1, action = "heal"}]'], "faults.schedule.0.tick"),
    (['faults.schedule=[{tick = 5, action = "partition", target = "0-4"}]'], "faults.schedule.0"),
])
def test_bad_faults_name_the_key(overrides, key):
    with pytest.raises(ConfigError) as info:
        load_config(None, list(overrides))
    assert info.value.key == key


def test_pre_run_dropout_is_seeded_and_uniform():
    assert dropped_robots(3, 10, 0.3) == dropped_robots(3, 10, 0.3)
    assert len(dropped_robots(3, 10, 0.3)) == 3 and dropped_robots(3, 10, 0.0) == []
    counts = np.zeros(10)
    for seed in range(2000):
        counts[dropped_robots(seed, 10, 0.2)] += 1
    assert counts.sum() == 4000 and np.abs(counts / 2000 - 0.2).max() < 0.04  # every robot equally likely
