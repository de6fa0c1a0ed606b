"""Scale stress: per-tick wall cost and memory of lockstep fleets of 10, 20 and 50 robot processes (ring, MH).

Prints one JSON object with `tick_ms` and `rss_mb` (all processes of the fleet), each {topology: {N: value}},
the growth exponent of tick_ms in N (1 = linear) and each run's details. Usage:
python bench/scale.py [--seconds 30] [--sizes 10 20 50] [--topologies ring mh]
"""

from __future__ import annotations

import argparse
import json
import os
import platform

from zenfleet.stress.scale import measure


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=30.0, help="simulated seconds per fleet")
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 50])
    parser.add_argument("--topologies", nargs="+", default=["ring", "mh"])
    args = parser.parse_args()
    result = measure(args.sizes, args.topologies, args.seconds)
    result["machine"] = f"{platform.machine()}, {os.cpu_count()} cpus"
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
