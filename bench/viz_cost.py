"""What watching costs: a fleet episode with `--viz none` against `--viz save` (default logging rates), and the
recording's size per simulated minute. Prints one JSON object (the keys in KEYS).
Usage: python bench/viz_cost.py [--seconds 300] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
KEYS = ("machine", "sim_seconds", "episode_s_viz_none", "episode_s_viz_save", "viz_slowdown_ratio", "rrd_mb",
        "rrd_mb_per_sim_minute", "episode_s_viz_none_inprocess", "episode_s_viz_save_inprocess",
        "viz_slowdown_ratio_inprocess", "rrd_mb_inprocess", "rrd_mb_per_sim_minute_inprocess",
        "target_viz_slowdown_ratio")
# --quick: 20-tick episodes, in seconds (bench/smoke.py runs it).
QUICK = {"seconds": 4.0}


def run(command: str, out: Path, seconds: float, viz: str) -> dict:
    args = [sys.executable, "-m", "zenfleet", command, "--seconds", str(seconds), "--out", str(out), "--json",
            "--viz", viz, "--no-figures"] + (["--quiet"] if command == "run" else [])
    done = subprocess.run(args, capture_output=True, text=True, cwd=REPO)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=300.0)
    parser.add_argument("--quick", action="store_true", help="short episodes: the same keys in seconds")
    args = parser.parse_args()
    if args.quick:  # defaults only: explicit flags still win
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    result = {"machine": f"{platform.machine()}, {os.cpu_count()} cpus", "sim_seconds": args.seconds}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for command in ("run", "sim"):
            plain = run(command, tmp / f"{command}-none", args.seconds, "none")
            saved = run(command, tmp / f"{command}-save", args.seconds, "save")
            size_mb = (tmp / f"{command}-save" / "recording.rrd").stat().st_size / 1e6
            key = "" if command == "run" else "_inprocess"
            result[f"episode_s_viz_none{key}"] = plain["wall_time_s"]
            result[f"episode_s_viz_save{key}"] = saved["wall_time_s"]
            result[f"viz_slowdown_ratio{key}"] = round(saved["wall_time_s"] / plain["wall_time_s"], 3)
            result[f"rrd_mb{key}"] = round(size_mb, 2)
            result[f"rrd_mb_per_sim_minute{key}"] = round(size_mb / (args.seconds / 60), 3)
    result["target_viz_slowdown_ratio"] = 1.15
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
