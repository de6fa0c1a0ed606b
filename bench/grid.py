"""Experiment-grid throughput: runs per hour in distributed (and in-process) mode, and the projected time of
the paper's 60-run grid of 300 s episodes.

Runs a small grid of full-length episodes (default 4 runs: ring and MH x 2 seeds; --quick: x 1 seed; the
scripted baseline or the shipped H = 128 checkpoints) through `zenfleet grid` with 1 and with all cores' worth of
parallel runs, and the same grid in-process; then both grids again as Ray tasks (`--cluster`, default a private
local Ray), each run asking for one CPU so that as many run at once as with the local runner: the cluster's runs
per hour and its overhead per run beside the local runner's. Prints one JSON object (the keys in KEYS).
Usage: python bench/grid.py [--seconds 300] [--replicates 2] [--policy baseline] [--cluster local] [--quick]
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

REPO = Path(__file__).resolve().parents[1]
PAPER_RUNS = 60
KEYS = ("machine", "runs", "episode_s", "policy", "fleet_wall_s_jobs1", "parallel_jobs", "fleet_wall_s_parallel",
        "parallel_speedup", "runs_per_hour", "paper_grid_projected_min", "twin_runs_per_hour",
        "twin_paper_grid_projected_min", "cluster", "cluster_fleet_wall_s", "cluster_runs_per_hour",
        "cluster_overhead_s_per_run", "cluster_twin_wall_s", "cluster_twin_runs_per_hour",
        "cluster_twin_overhead_s_per_run", "targets")
# --quick: 2 runs of 4 s episodes, in seconds (bench/smoke.py runs it); launch cost then dominates the runs per hour.
QUICK = {"seconds": 4.0, "replicates": 1}


def grid(out: Path, mode: str, jobs: int, seconds: float, policy: str, replicates: int, cluster: str = "") -> float:
    args = [sys.executable, "-m", "zenfleet", "grid", str(REPO / "configs" / "grids" / "smoke.toml"), "--out",
            str(out), "--mode", mode, "--jobs", str(jobs), "--set", f"seconds={seconds!r}", "--set",
            f"replicates={replicates}", "--set", f"blocks={replicates}", "--set",
            f"policy={json.dumps(policy)}", "--quiet", "--json"]
    if cluster:
        args += ["--cluster", cluster, "--set", "cpus_per_run=1"]
    t0 = time.perf_counter()
    done = subprocess.run(args, capture_output=True, text=True, cwd=REPO)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"zenfleet grid failed ({done.returncode}):\n{done.stderr[-3000:]}")
    summary = json.loads(done.stdout)
    assert summary["ran"] == summary["runs"] == 2 * replicates, summary
    return wall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=300.0, help="episode length (the paper's: 300 s)")
    parser.add_argument("--replicates", type=int, default=2, help="seeds per topology (ring, MH)")
    parser.add_argument("--policy", default="baseline",
                        help="baseline, or a checkpoint template such as policies/{topology}_h128.npz")
    parser.add_argument("--cluster", default="local", help="Ray address for the cluster runs (default: local)")
    parser.add_argument("--quick", action="store_true", help="short episodes: the same keys in seconds")
    args = parser.parse_args()
    if args.quick:  # defaults only: explicit flags still win
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    if args.replicates < 1:
        parser.error("--replicates must be at least 1")
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fleet_1 = grid(tmp / "f1", "fleet", 1, args.seconds, args.policy, args.replicates)
        fleet_n = grid(tmp / "fn", "fleet", cores, args.seconds, args.policy, args.replicates)
        twin_n = grid(tmp / "tn", "twin", cores, args.seconds, args.policy, args.replicates)
        ray_fleet = grid(tmp / "rf", "fleet", cores, args.seconds, args.policy, args.replicates, args.cluster)
        ray_twin = grid(tmp / "rt", "twin", cores, args.seconds, args.policy, args.replicates, args.cluster)
    runs = 2 * args.replicates
    best = min(fleet_1, fleet_n)
    runs_per_hour = runs / best * 3600
    result = {
        "machine": f"{platform.machine()}, {cores} cpus",
        "runs": runs, "episode_s": args.seconds, "policy": args.policy,
        "fleet_wall_s_jobs1": round(fleet_1, 1),
        "parallel_jobs": cores,
        "fleet_wall_s_parallel": round(fleet_n, 1),
        "parallel_speedup": round(fleet_1 / fleet_n, 3),
        "runs_per_hour": round(runs_per_hour, 1),
        "paper_grid_projected_min": round(PAPER_RUNS / runs_per_hour * 60, 1),
        "twin_runs_per_hour": round(runs / twin_n * 3600, 1),
        "twin_paper_grid_projected_min": round(PAPER_RUNS / (runs / twin_n * 3600) * 60, 1),
        "cluster": args.cluster,
        "cluster_fleet_wall_s": round(ray_fleet, 1),
        "cluster_runs_per_hour": round(runs / ray_fleet * 3600, 1),
        "cluster_overhead_s_per_run": round((ray_fleet - fleet_n) / runs, 2),  # with the same runs at once
        "cluster_twin_wall_s": round(ray_twin, 1),
        "cluster_twin_runs_per_hour": round(runs / ray_twin * 3600, 1),
        "cluster_twin_overhead_s_per_run": round((ray_twin - twin_n) / runs, 2),
        "targets": {"paper_grid_projected_min": 30.0},
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
