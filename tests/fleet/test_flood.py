"""A hostile or buggy peer with a robot's credentials floods a live fleet: oversized payloads, valid messages from
the far future, malformed frames. Every process stays within its memory bound, the run reaches its end, and
the flood is counted, not crashed on."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from zenfleet.comm import keys
from zenfleet.comm.credentials import read_credentials
from zenfleet.comm.messages import ActionCommand, RobotMessage, encode_action
from zenfleet.comm.robot_wire import encode_robot_message
from zenfleet.comm.zenoh_session import Bus, client_config_for

pytestmark = pytest.mark.slow

# The stated bound: no process grows by more than this over its own RSS before the flood.
RSS_GROWTH_BOUND_MB = 40.0
FLOOD_S = 4.0


def _rss_mb(pid: int) -> float | None:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


class RssSampler(threading.Thread):
    """Peak RSS of each pid, sampled every 50 ms until stopped."""

    def __init__(self, pids: dict[str, int]):
        super().__init__(daemon=True)
        self.pids, self.peak = pids, {name: 0.0 for name in pids}
        self.halt = threading.Event()

    def run(self) -> None:
        while not self.halt.wait(0.05):
            for name, pid in self.pids.items():
                self.peak[name] = max(self.peak[name], _rss_mb(pid) or 0.0)


def _flood(run, robot: int, seconds: float) -> dict[str, int]:
    """Everything robot `robot`'s credentials may put, wrong in every way, for `seconds`."""
    creds = read_credentials(run / "zenoh" / "credentials" / f"robot_{robot:02d}.json")
    run_id = creds["run"]
    rng = np.random.default_rng(0)
    future = encode_robot_message(RobotMessage(robot, 10**9, 2e8, (0.0, 0.0, 0.0)))
    future_action = encode_action(ActionCommand(robot, 10**9, 1))
    oversized = b"\x00" * (2 << 20)  # over the run's maximum message size
    sent = {"future": 0, "malformed": 0, "oversized": 0, "future_action": 0}
    with Bus(client_config_for(creds)) as bus:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for _ in range(50):
                bus.put(keys.comm(run_id, robot), future)
                bus.put(keys.comm(run_id, robot), rng.bytes(int(rng.integers(1, 400))))
                bus.put(keys.action(run_id, robot), future_action)
                bus.put(keys.report(run_id, robot), rng.bytes(64))
                sent["future"] += 1
                sent["malformed"] += 2
                sent["future_action"] += 1
            for key in (keys.comm(run_id, robot), keys.action(run_id, robot), keys.report(run_id, robot)):
                bus.put(key, oversized)
                sent["oversized"] += 1
    return sent


def test_a_flood_from_one_robots_credentials_is_counted_and_bounded(tmp_path, fleet):
    with fleet.launch(tmp_path / "r", "--seconds", "60", "--set", "world.n_robots=3", "--topology", "ring",
                      "--set", 'policy.kind="random"', "--no-figures") as launch:
        pids = launch.wait_started()
        fleet.wait_for(lambda: fleet.tick(launch.run) >= 50, 60, "tick 50", launch.proc)
        before = {name: _rss_mb(pid) for name, pid in pids.items()}
        sampler = RssSampler(pids)
        sampler.start()
        sent = _flood(launch.run, 1, FLOOD_S)
        sampler.halt.set()  # the flood's window only: the world's end of run (maps, metrics) costs memory too
        sampler.join()
        code, manifest = fleet.finish(launch)
    growth = {name: round(sampler.peak[name] - before[name], 1) for name in pids}
    print(f"flood {sent}; peak RSS MB {({k: round(v, 1) for k, v in sampler.peak.items()})}; growth {growth}")
    assert all(g <= RSS_GROWTH_BOUND_MB for g in growth.values()), growth
    metrics = json.loads((launch.run / "metrics.json").read_text())
    assert metrics["tick"] == 300 and metrics["reports_missing"] == []  # the run reached its end, every robot in it
    # Counted: the world refused the actions and reports; robots 0 and 2 (robot 1's receivers) the messages.
    at_world = metrics["invalid_at_world"]
    assert at_world.get("tick_window", 0) > 0 and at_world.get("malformed", 0) > 0
    rejected = metrics["messages"]["rejected"]
    assert rejected.get("tick_window", 0) + rejected.get("queue_overflow", 0) > 0 and rejected.get("malformed", 0) > 0
    # What robot 1 never sent arrived on its links: the ledger says so rather than balancing by accident.
    assert manifest["status"] == "invalid"
    assert {tuple(link) for link in metrics["ledger_violations"]} == {(1, 0), (1, 2)}
    assert not any(fleet.alive(pid) for pid in launch.pids())


def _ticks_done(run, n_robots: int) -> int:
    """Ticks the world has recorded (trajectory.csv: a row per robot per tick, flushed every tick)."""
    try:
        with open(run / "trajectory.csv") as fh:
            return (sum(1 for _ in fh) - 1) // n_robots
    except OSError:
        return 0


def test_the_world_keeps_ticking_under_a_flood(tmp_path, fleet):
    """A flood on one robot's keys cannot starve the world's tick loop: in real time (ticks paced by the wall
    clock, a robot that misses a deadline keeps its last action) the ticks keep their pace while it lasts."""
    rtf, ctrl_dt_s = 1.0, 0.2
    with fleet.launch(tmp_path / "r", "--seconds", "400", "--set", "world.n_robots=3", "--mode", "realtime",
                      "--rtf", str(rtf), "--set", 'policy.kind="random"', "--no-figures") as launch:
        launch.wait_started()
        fleet.wait_for(lambda: _ticks_done(launch.run, 3) >= 10, 60, "tick 10", launch.proc)
        t0, before = time.monotonic(), _ticks_done(launch.run, 3)
        _flood(launch.run, 2, FLOOD_S)
        elapsed, during = time.monotonic() - t0, _ticks_done(launch.run, 3) - before
        os.kill(launch.proc.pid, signal.SIGINT)
        launch.proc.wait(60)
    paced = elapsed * rtf / ctrl_dt_s
    print(f"flood: {during} ticks in {elapsed:.2f} s, {paced:.1f} at the real-time pace")
    assert during >= 0.5 * paced, (during, paced)
