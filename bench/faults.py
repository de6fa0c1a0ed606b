"""Fault injection costs: the fault layer per message, kill-detection latency, an episode at 30 % loss.

Prints one JSON object (the keys in KEYS). Usage: python bench/faults.py [--seconds 300] [--kills 20] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from zenfleet.comm.ledger import MessageLedger
from zenfleet.comm.messages import MessageLimits, RobotMessage
from zenfleet.comm.receive import ReceivePath
from zenfleet.fault_injection.links import LinkFaults
from zenfleet.fault_injection.state import FaultState, FaultTimeline

REPO = Path(__file__).resolve().parents[1]
KEYS = ("machine", "fault_layer_ns_per_msg", "fault_layer_ns_per_msg_burst", "fault_layer_ns_per_msg_none",
        "receive_path_ns_per_msg_with_loss", "kills", "kill_detect_ms_p50", "kill_detect_ms_p99", "kill_detect_ms_max",
        "episode_s_loss0", "episode_s_loss30", "loss30_slowdown_ratio", "loss30_dropped_share", "loss30_ledger_ok",
        "target_kill_detect_ms")
# --quick: one kill and 20-tick episodes, in seconds (bench/smoke.py runs it); a revive stalls the lockstep
# fleet for about 2 x fleet.message_timeout_s (the revived robot waits for messages sent while it was down).
QUICK = {"seconds": 4.0, "kills": 1, "messages": 20_000}


def layer_ns(state: FaultState, n: int = 200_000) -> float:
    """ns per link-fault decision (LinkFaults.delivers), over n messages on 90 links."""
    lf = LinkFaults(1, FaultTimeline([0], [state]))
    links = [(j, i) for j in range(10) for i in range(10) if i != j]
    t0 = time.perf_counter()
    for k in range(n):
        j, i = links[k % 90]
        lf.delivers(j, i, k // 90)
    return (time.perf_counter() - t0) / n * 1e9


def receive_path_ns(state: FaultState, n: int = 100_000) -> float:
    """ns per message through the whole receive path with the fault layer (decoded message given)."""
    lf = LinkFaults(1, FaultTimeline([0], [state]))
    path = ReceivePath(MessageLedger(10), MessageLimits(600, 10404, 10, 4), 0.01, lf.delivers)
    msgs = [RobotMessage(j, k, 0.0, (0.0, 0.0, 0.0)) for k in range(10) for j in range(10)]
    t0 = time.perf_counter()
    for k in range(n):
        m = msgs[k % 100]
        path.arrive(m.sender, (m.sender + 1) % 10, b"", decoded=m)
    return (time.perf_counter() - t0) / n * 1e9


def zenfleet(*args: str) -> dict:
    out = subprocess.run([sys.executable, "-m", "zenfleet", *args], capture_output=True, text=True, cwd=REPO)
    if out.returncode != 0:
        raise SystemExit(f"zenfleet {' '.join(args)} failed ({out.returncode}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout)


def kill_latencies(kills: int, tmp: Path) -> list[float]:
    """SIGKILL (launcher) to the world seeing the robot's liveliness token go, over `kills` kill/revive
    cycles of robot 1 in a 4-robot lockstep fleet."""
    schedule = []
    for k in range(kills):
        schedule.append(f'{{tick = {10 + 20 * k}, action = "kill", target = "1"}}')
        schedule.append(f'{{tick = {20 + 20 * k}, action = "revive", target = "1"}}')
    seconds = (30 + 20 * kills) * 0.2
    run = tmp / "kills"
    zenfleet("run", "--seconds", str(seconds), "--out", str(run), "--quiet", "--json", "--set", "world.n_robots=4",
             "--set", f"faults.schedule=[{', '.join(schedule)}]")
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    sent = [e["t_mono"] for e in events if e["kind"] == "robot_kill_sent"]
    lost = [e["t_mono"] for e in events if e["kind"] == "robot_lost" and e["robot"] == 1]
    if not sent or not lost:
        raise SystemExit(f"faults: {len(sent)} kills sent, {len(lost)} seen by the world (events in {run})")
    return [(b - a) * 1e3 for a, b in zip(sent, lost, strict=False)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=300.0, help="episode length for the loss comparison")
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--messages", type=int, default=200_000, help="link-fault decisions timed (half as many "
                        "through the receive path)")
    parser.add_argument("--quick", action="store_true", help="few kills, short episodes: the same keys in seconds")
    args = parser.parse_args()
    if args.quick:  # defaults only: explicit flags still win
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    n = args.messages
    bern, ge = FaultState(loss=0.3), FaultState(burst_loss=0.3, burst_length=5)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        latencies = kill_latencies(args.kills, tmp)
        common = ["--seconds", str(args.seconds), "--topology", "mh", "--quiet", "--json"]
        clean = zenfleet("run", *common, "--out", str(tmp / "loss0"))
        lossy = zenfleet("run", *common, "--out", str(tmp / "loss30"), "--set", "faults.packet_loss=0.3")
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cpus",
        "fault_layer_ns_per_msg": round(layer_ns(bern, n), 1),
        "fault_layer_ns_per_msg_burst": round(layer_ns(ge, n), 1),
        "fault_layer_ns_per_msg_none": round(layer_ns(FaultState(), n), 1),
        "receive_path_ns_per_msg_with_loss": round(receive_path_ns(bern, n // 2), 1),
        "kills": len(latencies),
        "kill_detect_ms_p50": round(statistics.median(latencies), 3),
        "kill_detect_ms_p99": round(float(np.percentile(latencies, 99)), 3),
        "kill_detect_ms_max": round(max(latencies), 3),
        "episode_s_loss0": clean["wall_time_s"],
        "episode_s_loss30": lossy["wall_time_s"],
        "loss30_slowdown_ratio": round(lossy["wall_time_s"] / clean["wall_time_s"], 3),
        "loss30_dropped_share": round(lossy["messages"]["dropped_fault"] / lossy["messages"]["sent"], 4),
        "loss30_ledger_ok": lossy["ledger_ok"],
        "target_kill_detect_ms": 100,
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
