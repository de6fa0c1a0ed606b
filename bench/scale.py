"""Scale stress: per-tick wall cost and memory of lockstep fleets of 10, 20 and 50 robot processes (ring, MH).

Prints one JSON object with `tick_ms` and `rss_mb` (all processes of the fleet), each {topology: {N: value}},
the growth exponent of tick_ms in N (1 = linear) and each run's details (the keys in KEYS). Usage:
python bench/scale.py [--seconds 30] [--sizes 10 20 50] [--topologies ring mh] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys

from zenfleet.stress.scale import measure

KEYS = ("machine", "tick_ms", "rss_mb", "robot_rss_mb_max", "robot_cpu_ms_per_tick", "startup_s",
        "tick_ms_growth_exponent", "completed", "runs", "seconds", "goal")
# --quick: fleets of 3 and 6 robots for 10 ticks, in seconds (bench/smoke.py runs it).
QUICK = {"seconds": 2.0, "sizes": [3, 6]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=30.0, help="simulated seconds per fleet")
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 50])
    parser.add_argument("--topologies", nargs="+", default=["ring", "mh"])
    parser.add_argument("--quick", action="store_true", help="small, short fleets: the same keys in seconds")
    args = parser.parse_args()
    if args.quick:  # defaults only: explicit flags still win
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    try:
        result = measure(args.sizes, args.topologies, args.seconds)
    except RuntimeError as exc:  # a fleet that failed: its stderr, without this script's traceback
        print(f"scale: {exc}", file=sys.stderr)
        return 1
    result["machine"] = f"{platform.machine()}, {os.cpu_count()} cpus"
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
