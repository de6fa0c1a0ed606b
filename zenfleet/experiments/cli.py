"""`zenfleet grid FILE`: run an experiment grid (paper grid, robustness sweeps) into one results table."""

from __future__ import annotations

import argparse
import fnmatch
import json
import sys
from pathlib import Path

from zenfleet.cluster import ADDRESS_HELP, ClusterError, check_address
from zenfleet.config import ConfigError
from zenfleet.config.errors import flags_named
from zenfleet.experiments.runner import GridConflict, GridRunner
from zenfleet.experiments.spec import check_plans, expand, load_grid


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet grid", description=__doc__)
    parser.add_argument("file", help="grid file (TOML, table [grid]); see configs/grids/")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a grid key, e.g. --set replicates=2 or --set 'topologies=[\"mh\"]'")
    parser.add_argument("--mode", choices=("fleet", "twin"), help="distributed fleet (default) or in-process twin")
    parser.add_argument("--jobs", type=int, help="runs at once (= --set jobs=N; default: grid.jobs, else the cores)")
    parser.add_argument("--out", metavar="DIR", help="grid folder (default: RUNS_DIR/grid-<name>); resumes there")
    parser.add_argument("--runs-dir", default="runs", help="where grid folders go (default: ./runs)")
    parser.add_argument("--only", nargs="+", metavar="GLOB",
                        help="run only the runs whose names match (e.g. '*_h128_*'); blocks stay the full grid's")
    parser.add_argument("--cluster", metavar="ADDRESS",
                        help=f"run each run as a task on a Ray cluster: {ADDRESS_HELP} (default: processes here)")
    parser.add_argument("--dry-run", action="store_true", help="list the planned runs and exit")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = parser.parse_args(argv)
    flags = [("--mode", f'mode="{args.mode}"')] if args.mode else []
    flags += [("--jobs", f"jobs={args.jobs}")] if args.jobs is not None else []
    overrides = [*args.overrides, *(override for _, override in flags)]
    try:
        if args.cluster is not None:
            try:
                check_address(args.cluster)
            except ValueError as exc:
                raise ConfigError("--cluster", str(exc)) from None
        with flags_named({f"grid.{o.partition('=')[0]}": flag for flag, o in flags}):
            grid = load_grid(args.file, tuple(overrides))
        base = Path(args.file).resolve().parent
        plans = expand(grid, base)
        if args.only:
            plans = [p for p in plans if any(fnmatch.fnmatchcase(p.name, g) for g in args.only)]
            if not plans:
                raise ConfigError("--only", f"no run matches {' '.join(args.only)}")
        cpus = check_plans(grid, plans, base)
        out = Path(args.out) if args.out else Path(args.runs_dir) / f"grid-{grid.name}"
        if out.exists() and not out.is_dir():
            raise ConfigError("--out" if args.out else "--runs-dir", f"{out} is not a folder")
    except ConfigError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    if args.dry_run:
        for plan in plans:
            print(json.dumps({**plan.factors(), "overrides": list(plan.overrides), "cpus": cpus[plan.name]}))
        return 0
    try:
        summary = _run(args, grid, plans, out, cpus)
    except (GridConflict, ClusterError, ConfigError) as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted; rerun the same command to resume ({out})", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"grid {grid.name}: {summary['completed']}/{summary['runs']} runs completed"
              f"{', failed: ' + ' '.join(summary['failed']) if summary.get('failed') else ''}; "
              f"table {summary['results']}")
    return 0 if summary["status"] == "completed" else 1


def _run(args: argparse.Namespace, grid, plans, out: Path, cpus: dict[str, float]) -> dict:
    """The grid on this machine, or (--cluster) as Ray tasks once the cluster is known to fit its runs."""
    if args.cluster is None:
        return GridRunner(grid, plans, out, progress=not args.quiet).run()
    from zenfleet.cluster import RayRuns, connect

    with connect(args.cluster) as cluster:
        name = max(cpus, key=cpus.__getitem__)
        if cpus[name] > cluster.largest_node_cpus:
            what = "the value of cpus_per_run" if grid.cpus_per_run else (
                "a fleet run's router, world and robot processes" if grid.mode == "fleet" else "a twin run")
            raise ConfigError("grid.cpus_per_run", f"run {name} asks for {cpus[name]:g} CPUs ({what}) but the "
                              f"largest node of the cluster at {args.cluster} has {cluster.largest_node_cpus:g}: "
                              "start nodes with more (`ray start --num-cpus N`) or set cpus_per_run")
        where = f"the Ray cluster at {args.cluster} ({cluster.nodes} nodes, {cluster.cpus:g} CPUs)"
        return GridRunner(grid, plans, out, progress=not args.quiet, runs=RayRuns(out), cpus=cpus, where=where).run()


if __name__ == "__main__":
    raise SystemExit(main())
