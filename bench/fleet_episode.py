"""The distributed fleet against its in-process twin: a 10-robot MH lockstep episode over Zenoh with ACL.

Prints one JSON object: the fleet's episode wall time and ticks/s, launch-to-first-tick, memory per robot
process (RSS and PSS), the CPU per tick of robots, world and router, the twin's wall time for the same config
and the ratio, a real-time run at 1x with its missed deadlines, and the same episode over mutual TLS
(--transport tls) against TCP (the keys in KEYS).
Usage: python bench/fleet_episode.py [--seconds 300] [--realtime-seconds 30] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from zenfleet.stress.scale import resources, robot_cpu_s

REPO = Path(__file__).resolve().parents[1]
KEYS = ("machine", "ticks", "fleet_episode_s", "fleet_ticks_per_s", "fleet_launcher_total_s", "startup_s",
        "inprocess_episode_s", "ratio", "same_trajectory_as_twin", "fleet_tls_episode_s", "tls_over_tcp_ratio",
        "tls_startup_s", "same_trajectory_tls_as_tcp", "robot_rss_mb_max", "robot_peak_rss_mb_max", "robot_cpu_s_mean",
        "world_cpu_s", "router_cpu_s", "world_ms_per_tick", "realtime_seconds", "realtime_missed_deadlines",
        "realtime_wall_s", "targets", "robot_pss_mb_max", "fleet_pss_mb_total", "cpu_ms_per_tick", "forkserver_cpu_s")
# --quick: 20-tick episodes, in seconds (bench/smoke.py runs it); startup then dominates the wall times.
QUICK = {"seconds": 4.0, "realtime_seconds": 2.0}


def cpu(records: list[dict]) -> float:
    """CPU seconds (user + system) of these processes' RESOURCES records, together."""
    return sum(r["cpu_user_s"] + r["cpu_system_s"] for r in records)


def zenfleet(*args: str) -> tuple[dict, float]:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "zenfleet", *args], capture_output=True, text=True, cwd=REPO)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise SystemExit(f"zenfleet {' '.join(args)} failed ({out.returncode}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout), wall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=300.0)
    parser.add_argument("--realtime-seconds", type=float, default=30.0)
    parser.add_argument("--topology", default="mh")
    parser.add_argument("--quick", action="store_true", help="short episodes: the same keys in seconds")
    args = parser.parse_args()
    if args.quick:  # defaults only: explicit flags still win
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    common = ["--seconds", str(args.seconds), "--topology", args.topology, "--json"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fleet, fleet_total = zenfleet("run", *common, "--quiet", "--out", str(tmp / "fleet"))
        twin, twin_total = zenfleet("sim", *common, "--out", str(tmp / "twin"))
        tls, _ = zenfleet("run", *common, "--quiet", "--transport", "tls", "--out", str(tmp / "tls"))
        same_tls = (tmp / "tls" / "trajectory.csv").read_bytes() == (tmp / "fleet" / "trajectory.csv").read_bytes()
        realtime, _ = zenfleet("run", "--seconds", str(args.realtime_seconds), "--topology", args.topology,
                               "--mode", "realtime", "--rtf", "1", "--json", "--quiet", "--out", str(tmp / "rt"))
        res = resources(tmp / "fleet")
        same = (tmp / "fleet" / "trajectory.csv").read_bytes() == (tmp / "twin" / "trajectory.csv").read_bytes()
    robots = [r for name, r in res.items() if name.startswith("robot_")]
    robot_cpu = robot_cpu_s(res)  # the fork server's included: it did the robots' imports and loading, once
    ticks = fleet["tick"]
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cpus",
        "ticks": ticks,
        "fleet_episode_s": round(fleet["wall_time_s"], 3),
        "fleet_ticks_per_s": round(ticks / fleet["wall_time_s"], 1),
        "fleet_launcher_total_s": round(fleet_total, 3),
        "startup_s": fleet["startup_s"],
        "inprocess_episode_s": round(twin["wall_time_s"], 3),
        "ratio": round(fleet["wall_time_s"] / twin["wall_time_s"], 3),
        "same_trajectory_as_twin": same,
        "fleet_tls_episode_s": round(tls["wall_time_s"], 3),
        "tls_over_tcp_ratio": round(tls["wall_time_s"] / fleet["wall_time_s"], 3),
        "tls_startup_s": tls["startup_s"],
        "same_trajectory_tls_as_tcp": same_tls,
        "robot_rss_mb_max": max(r["rss_mb"] for r in robots),
        "robot_peak_rss_mb_max": max(r["peak_rss_mb"] for r in robots),
        "robot_cpu_s_mean": round(robot_cpu / len(robots), 3),
        "forkserver_cpu_s": round(cpu([res["forkserver"]]), 3) if "forkserver" in res else None,
        "world_cpu_s": round(cpu([res["world"]]), 3),
        "router_cpu_s": round(cpu([res["router"]]), 3),
        "world_ms_per_tick": fleet["world_ms_per_tick"],
        "realtime_seconds": args.realtime_seconds,
        "realtime_missed_deadlines": realtime["missed_deadlines"],
        "realtime_wall_s": realtime["wall_time_s"],
        "robot_pss_mb_max": max(r.get("pss_mb", float("nan")) for r in robots),
        "fleet_pss_mb_total": round(sum(r.get("pss_mb", 0.0) for r in res.values()), 1),
        # process CPU (startup included) over the episode's ticks: each robot's mean (its share of the fork
        # server's included), the world's, the router's
        "cpu_ms_per_tick": {"robot": round(robot_cpu / len(robots) / ticks * 1e3, 3),
                            "world": round(cpu([res["world"]]) / ticks * 1e3, 3),
                            "router": round(cpu([res["router"]]) / ticks * 1e3, 3)},
        "targets": {"fleet_episode_s": 16.0, "startup_s": 3.0, "robot_rss_mb_max": 160.0, "ratio": 2.0,
                    "realtime_missed_deadlines": 0},
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
