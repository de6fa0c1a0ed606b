"""`zenfleet stress scale`: lockstep fleets of N robot processes (10, 20, 50), cost per tick and memory against N."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from zenfleet.config import ConfigError, load_config
from zenfleet.config.errors import POSITIVE
from zenfleet.config.world import ROBOTS
from zenfleet.experiments.spec import TOPOLOGIES as FAMILIES


def resources(run_dir: Path) -> dict[str, dict]:
    """The RESOURCES line each fleet process wrote into its log (CPU seconds, resident memory)."""
    out = {}
    for log in (run_dir / "logs").glob("*.log"):
        for line in log.read_text().splitlines():
            if line.startswith("RESOURCES "):
                rec = json.loads(line.split(" ", 1)[1])
                out[rec["process"]] = rec
    return out


def robot_cpu_s(res: dict[str, dict]) -> float:
    """CPU seconds (user + system) of a run's robot processes together, from resources(): the fork server's
    included, since what it imported and loaded once it did for every robot."""
    return sum(r["cpu_user_s"] + r["cpu_system_s"] for name, r in res.items()
               if name.startswith("robot_") or name == "forkserver")


def run_fleet(n: int, topology: str, seconds: float, out: Path, extra: tuple[str, ...] = ()) -> dict:
    """One lockstep `zenfleet run` of n robots; its per-tick wall cost and memory."""
    args = [sys.executable, "-m", "zenfleet", "run", "--topology", topology, "--seconds", repr(seconds),
            "--set", f"world.n_robots={n}", "--set", "fleet.startup_timeout_s=300", "--out", str(out), "--json",
            "--quiet", "--no-figures", *extra]
    done = subprocess.run(args, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"zenfleet run with {n} robots ({topology}) failed ({done.returncode}):\n"
                           f"{done.stderr[-3000:]}")
    m = json.loads(done.stdout)
    res = resources(out)
    robots = [r for name, r in res.items() if name.startswith("robot_")]
    return {"n": n, "topology": topology, "ticks": m["tick"], "status": json.loads(
                (out / "manifest.json").read_text())["status"],
            "tick_ms": round(m["wall_time_s"] / max(m["tick"], 1) * 1000, 2),
            "startup_s": m.get("startup_s"),
            "rss_mb": round(sum(r["rss_mb"] for r in res.values()), 1),
            "robot_rss_mb_max": max((r["rss_mb"] for r in robots), default=math.nan),
            "robot_cpu_ms_per_tick": round(robot_cpu_s(res) / len(robots) / max(m["tick"], 1) * 1000, 3)
                                     if robots else math.nan,
            "world_ms_per_tick": m.get("world_ms_per_tick"),
            "messages_delivered": m["messages"]["delivered"], "ledger_ok": m["ledger_ok"],
            "processes": len(res)}


def growth_exponent(sizes, values) -> float:
    """Slope of log(value) against log(N): 1 is linear growth."""
    x, y = np.log(np.asarray(sizes, float)), np.log(np.asarray(values, float))
    return float(np.polyfit(x, y, 1)[0]) if len(x) >= 2 else math.nan


def measure(sizes, topologies, seconds: float, out: Path | None = None) -> dict:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(out) if out else Path(tmp)
        for topology in topologies:
            for n in sizes:
                rows.append(run_fleet(n, topology, seconds, root / f"{topology}_n{n}"))
                print(f"{topology} N={n}: {rows[-1]['tick_ms']} ms/tick, {rows[-1]['rss_mb']} MB", file=sys.stderr)
    table = {key: {t: {r["n"]: r[key] for r in rows if r["topology"] == t} for t in topologies}
             for key in ("tick_ms", "rss_mb", "robot_rss_mb_max", "robot_cpu_ms_per_tick", "startup_s")}
    exponents = {t: growth_exponent(sizes, [table["tick_ms"][t][n] for n in sizes]) for t in topologies}
    return {**table, "tick_ms_growth_exponent": exponents,
            "completed": all(r["status"] == "completed" for r in rows), "runs": rows,
            "seconds": seconds, "goal": "tick_ms grows no worse than linearly in N for sparse graphs (exponent <= 1)"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet stress scale", description=__doc__)
    parser.add_argument("--sizes", type=ROBOTS.flag(), nargs="+", default=[10, 20, 50])
    parser.add_argument("--topologies", nargs="+", default=["ring", "mh"], choices=FAMILIES)
    parser.add_argument("--seconds", type=POSITIVE.flag(), default=20.0, help="episode length per fleet (simulated)")
    parser.add_argument("--out", help="keep the run folders here")
    args = parser.parse_args(argv)
    try:  # every fleet's config resolves before the first starts
        for n in args.sizes:
            load_config(None, [f"world.n_robots={n}"]).world.steps_for(args.seconds)
    except ConfigError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    try:
        result = measure(args.sizes, args.topologies, args.seconds, Path(args.out) if args.out else None)
    except RuntimeError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(result, indent=2))
    return 0
