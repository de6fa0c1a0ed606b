"""`zenfleet stress percolation`: percolation thresholds of each topology family against emulator sweeps."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from zenfleet.analysis.robustness import collapse_point, drop_against_noise, normalise, within_noise
from zenfleet.config import ConfigError, load_config
from zenfleet.config.errors import FRACTION, POSITIVE, PROBABILITY, SEED, Range
from zenfleet.config.world import MAX_ROBOTS
from zenfleet.experiments.runner import GridRunner
from zenfleet.experiments.spec import MAX_JOBS, MAX_RUNS, GridConfig, SweepConfig, check_plans, expand
from zenfleet.run_record import strict_json
from zenfleet.topologies import build_topology
from zenfleet.topologies.percolation import (
    half_point,
    half_point_error,
    largest_component_curve,
    molloy_reed,
    nonbacktracking,
)

FAMILIES = ("ring", "fc", "sw", "mh", "rgg")
DROPOUT = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
LOSS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3)
CURVE = np.linspace(0.0, 1.0, 101)

LOSS_NOTE = """Percolation theory removes a link for good; the emulator's
loss drops each message independently, re-drawn every control step (0.2 s). A link with loss p is silent
for w consecutive steps only with probability p^w (30 % loss: 0.3^5 = 0.24 % for the 5-step neighbour memory),
so over any window of a few steps almost every link still carries information, and the bond thresholds
(which assume the link is gone) do not predict where a lossy fleet collapses. Dropout with
`topology.dropout_mode = "none"` is site percolation: the removed robots and their links are gone for the run,
and the measured largest component of the survivors' graph follows the theoretical site curve."""


def family_adjacency(family: str, n: int, overrides: tuple[str, ...] = ()) -> np.ndarray:
    cfg = load_config(None, [f'topology.name="{family}"', f"world.n_robots={n}", *overrides])
    return build_topology(cfg.topology, n).adjacency


def theory(families, sizes, samples: int, seed: int, overrides: tuple[str, ...] = ()) -> tuple[list[dict], dict]:
    """Per family and N: the thresholds, and the expected largest-component curves for the figure."""
    rows, curves = [], {}
    for family in families:
        for n in sizes:
            a = family_adjacency(family, n, overrides)
            mr, nb = molloy_reed(a), nonbacktracking(a)
            row = {"family": family, "n": n, "links": int((a | a.T).sum() // 2), "kappa": mr["kappa"],
                   "molloy_reed_fc": mr["f_c"], "nonbacktracking_lambda": nb["lambda_max"],
                   "nonbacktracking_fc": nb["f_c"]}
            for mode in ("site", "bond"):
                # Dropout removes exactly round(d N) robots (a fixed count); packet loss hits each link on
                # its own (independent removal): each theory curve uses the matching ensemble.
                c = largest_component_curve(a, CURVE, mode=mode, samples=samples, seed=seed,
                                            ensemble="fixed" if mode == "site" else "binomial")
                curves[(family, n, mode)] = np.asarray(c["mean"], dtype=float)
                row.update({f"{mode}_half": half_point(c), f"{mode}_half_stderr": half_point_error(c),
                            f"{mode}_method": str(c["method"])})
            rows.append({k: float(v) if isinstance(v, np.floating) else v for k, v in row.items()})
    return rows, curves


def sweep_grid(family: str, n: int, kind: str, levels, replicates: int, seconds: float, mode: str,
               base_seed: int, overrides: tuple[str, ...]) -> GridConfig:
    key = {"dropout": "faults.dropout", "loss": "faults.packet_loss"}[kind]
    return GridConfig(name=f"{family}_n{n}_{kind}", mode=mode, topologies=(family,), hidden=(128,),
                      replicates=replicates, base_seed=base_seed, seconds=seconds, policy="baseline",
                      set=(f"world.n_robots={n}", 'topology.dropout_mode="none"', "fleet.startup_timeout_s=300",
                           *overrides),
                      sweeps=(SweepConfig(key, tuple(float(v) for v in levels), kind),))


def empirical(df: pd.DataFrame, kind: str, metric: str, n: int) -> dict:
    """Collapse point of the normalised metric (min-max over the sweep, then below 50 % of the unperturbed
    mean), and for dropout the survivors' largest-component fraction and where it falls below one half."""
    df = df[df["status"] == "completed"].copy()
    df["norm"], _ = normalise(df, metric)
    curve = df.groupby(kind)["norm"].mean().sort_index()
    raw = df.groupby(kind)[metric].mean().sort_index()
    out = {"levels": [float(v) for v in curve.index], "performance": [float(v) for v in curve.values],
           "raw": [float(v) for v in raw.values], "collapse_point": collapse_point(curve.index, curve.values),
           **drop_against_noise(df, kind, metric)}
    if kind == "dropout" and "largest_component" in df:
        lcc = (df["largest_component"] / n).groupby(df[kind]).mean().sort_index()
        out["largest_component"] = [float(v) for v in lcc.values]
        out["lcc_half_point"] = collapse_point(lcc.index, lcc.values, baseline=1.0)
    return out


def comparison_rows(theory_rows: list[dict], results: dict) -> list[dict]:
    rows = []
    for t in theory_rows:
        for kind, field in (("dropout", "site"), ("loss", "bond")):
            e = results.get((t["family"], t["n"], kind))
            if e is None:
                continue
            rows.append({"family": t["family"], "n": t["n"], "perturbation": kind,
                         "molloy_reed_fc": t["molloy_reed_fc"] if kind == "dropout" else math.nan,
                         "nonbacktracking_fc": t["nonbacktracking_fc"],
                         "finite_size_half": t[f"{field}_half"],
                         "empirical_lcc_half": e.get("lcc_half_point", math.nan),
                         "empirical_collapse": e["collapse_point"],
                         "collapse_resolved": e.get("drop_resolved")})
    return rows


def run(args) -> dict:
    out = Path(args.out)
    overrides = tuple(args.set)
    grids = [sweep_grid(f, n, kind, levels, args.replicates, args.seconds, args.mode, args.base_seed, overrides)
             for f in args.families for n in args.sizes
             for kind, levels in (("dropout", args.dropout), ("loss", args.loss)) if levels]
    plans = {g.name: expand(g) for g in grids}
    for g in grids:  # every run's config resolves before anything starts (or is written)
        check_plans(g, plans[g.name])
    theory_rows, curves = theory(args.families, args.sizes, args.samples, args.seed, overrides)
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", f"{out} is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(theory_rows).to_csv(out / "theory.csv", index=False)
    results = {}
    for g in grids:
        GridRunner(g, plans[g.name], out / "sweeps" / g.name, jobs=args.jobs, progress=not args.quiet).run()
        table = _with_components(pd.read_csv(out / "sweeps" / g.name / "results.csv"), out / "sweeps" / g.name)
        family, n, kind = g.topologies[0], int(g.name.split("_n")[1].split("_")[0]), g.sweeps[0].column
        results[(family, n, kind)] = empirical(table, kind, args.metric, n)
    comparison = comparison_rows(theory_rows, results)
    pd.DataFrame(comparison).to_csv(out / "comparison.csv", index=False)
    from zenfleet.viz.paper_figures import percolation_panels

    figures = [str(percolation_panels(curves, results, kind, args.families, args.sizes, out / f"{kind}.png"))
               for kind in ("dropout", "loss") if any(k[2] == kind for k in results)]
    (out / "percolation.md").write_text(_markdown(theory_rows, comparison, args, figures))
    summary = {"theory": theory_rows, "comparison": comparison, "figures": figures,
               "empirical": {f"{f}_n{n}_{k}": v for (f, n, k), v in results.items()}, "metric": args.metric}
    (out / "percolation.json").write_text(json.dumps(strict_json(summary), indent=2) + "\n")
    return summary


def _with_components(df: pd.DataFrame, folder: Path) -> pd.DataFrame:
    """Each run's largest component of the survivors' graph (metrics.json graph statistics)."""
    sizes = []
    for run in df["run"]:
        try:
            sizes.append(json.loads((folder / "runs" / run / "metrics.json").read_text())["graph"]["largest_component"])
        except (FileNotFoundError, KeyError, json.JSONDecodeError):
            sizes.append(math.nan)
    return df.assign(largest_component=sizes)


def _pct(x: float) -> str:
    return "never" if x is None or not math.isfinite(x) else f"{x * 100:.1f} %"


def _noise_mark(row: dict) -> str:
    if within_noise(row.get("collapse_resolved")) and math.isfinite(row["empirical_collapse"]):
        return " (within noise)"
    return ""


def _markdown(theory_rows, comparison, args, figures) -> str:
    swept = [k for k, levels in (("dropout", args.dropout), ("loss", args.loss)) if levels]
    runs = (f"sweeps of {' and '.join(swept)}: {args.replicates} runs per level, each {args.seconds:g} s in "
            f"{args.mode} mode, the scripted baseline; performance = `{args.metric}` normalised 0-100 within each "
            "sweep; collapse = below 50 % of the unperturbed mean (interpolated)." if swept else "theory only.")
    lines = ["# Percolation: theory against the emulator", "",
             f"Families {', '.join(args.families)}; N in {', '.join(map(str, args.sizes))}; {runs} A graph "
             "already split below half of N before any removal shows a half point of 0.", "",
             "## Thresholds", "",
             "| family | N | kappa | Molloy-Reed f_c | NB lambda_max | NB f_c | site half (exact/MC) | bond half |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for t in theory_rows:
        lines.append(f"| {t['family']} | {t['n']} | {t['kappa']:.2f} | {t['molloy_reed_fc']:.3f} | "
                     f"{t['nonbacktracking_lambda']:.3f} | {t['nonbacktracking_fc']:.3f} | {_pct(t['site_half'])} "
                     f"({t['site_method']}) | {_pct(t['bond_half'])} ({t['bond_method']}) |")
    lines += ["", "Site and bond half: the removal fraction where the expected largest component falls below half "
              "of N (finite size; exact by enumeration for small graphs, Monte Carlo otherwise). Site removal takes "
              "exactly f N robots, as dropout does; bond removal drops each link independently with probability f.",
              "",
              "## Empirical collapse points", "",
              "\"Within noise\": the sweep's largest drop of the raw metric is under three standard errors of a "
              "difference of two level means (pooled over replicates), so the normalised curve's collapse is "
              "the min-max scaling of noise, not a measured collapse.", "",
              "| family | N | perturbation | theory (finite-size half) | survivors' largest component < N/2 | "
              "collapse of performance |", "| --- | --- | --- | --- | --- | --- |"]
    for r in comparison:
        lines.append(f"| {r['family']} | {r['n']} | {r['perturbation']} | {_pct(r['finite_size_half'])} | "
                     f"{_pct(r['empirical_lcc_half']) if r['perturbation'] == 'dropout' else '-'} | "
                     f"{_pct(r['empirical_collapse'])}{_noise_mark(r)} |")
    lines += ["", *(f"![{Path(f).stem}]({Path(f).name})" for f in figures), "",
              "## Packet loss is not bond percolation", "", LOSS_NOTE, ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet stress percolation", description=__doc__)
    parser.add_argument("--families", nargs="+", default=list(FAMILIES), choices=FAMILIES)
    parser.add_argument("--sizes", type=Range(2, MAX_ROBOTS, integer=True).flag(), nargs="+", default=[10, 20, 50])
    parser.add_argument("--dropout", type=FRACTION.flag(), nargs="*", default=list(DROPOUT),
                        help="dropout levels (none: skip)")
    parser.add_argument("--loss", type=PROBABILITY.flag(), nargs="*", default=list(LOSS),
                        help="loss levels (none: skip)")
    parser.add_argument("--replicates", type=Range(1, MAX_RUNS, integer=True).flag(), default=2)
    parser.add_argument("--seconds", type=POSITIVE.flag(), default=60.0)
    parser.add_argument("--mode", choices=("twin", "fleet"), default="twin")
    parser.add_argument("--metric", default="map_accuracy", help="results column the collapse is measured on")
    parser.add_argument("--samples", type=Range(1, 100_000, integer=True).flag(), default=400,
                        help="Monte Carlo draws per removal fraction")
    parser.add_argument("--seed", type=SEED.flag(), default=0)
    parser.add_argument("--base-seed", type=SEED.flag(), default=6000)
    parser.add_argument("--jobs", type=Range(0, MAX_JOBS, integer=True).flag(), default=0)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override, every run")
    parser.add_argument("--out", default="runs/percolation")
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    from zenfleet.experiments.table import METRIC_COLUMNS

    if args.metric not in METRIC_COLUMNS or args.metric in ("status", "ledger_ok"):
        print(f"{parser.prog}: --metric {args.metric!r} is not a numeric results column "
              f"({', '.join(c for c in METRIC_COLUMNS if c not in ('status', 'ledger_ok'))})", file=sys.stderr)
        return 2
    try:
        summary = run(args)
    except ConfigError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted; rerun to resume ({args.out})", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(strict_json(summary), indent=2))
    else:
        print(f"percolation: {Path(args.out) / 'percolation.md'}")
    return 0
