"""`zenfleet report RESULTS...`: markdown and HTML with the paper's analyses of grid results, beside its numbers."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

from zenfleet.config.errors import Range
from zenfleet.report.html import to_html
from zenfleet.report.sections import (
    collapse_figure,
    kind_of,
    main_sections,
    robustness_section,
    scale_section,
    table,
)
from zenfleet.run_record import strict_json

DISCUSSION = "\n".join([
    "Why our numbers differ from the paper's, as far as we can tell:",
    "",
    "- **The score is dominated by energy.** With 0.01 J per received message a fully connected fleet spends "
    "1350 J in 300 s, a ring 300 J, against at most 40 for transport and 100 for the map, so the composite score "
    "can rank topologies by their number of links more than by what the robots do; the sub-metrics are reported "
    "beside it.",
    "- **Policies.** Ours are not trained as the paper's were (2e6 environment steps of PPO from scratch per "
    "condition, ~3000 GPU hours): each is our scripted baseline cloned (its actions on the same observations, in "
    "the twin, on the condition's topology), then 200 000 environment steps of PPO that keep the demonstrations' "
    "cross-entropy in the loss (`policies/evaluation.json`). They deliver boxes at about the baseline's rate, so "
    "differences between topologies and sizes carry what the baseline does on each topology and how closely each "
    "size clones it. The scale sweep's have a smaller budget, the same at every size "
    "(`policies/scale/training.json`), so Fig. 2d shows what each width learns from that budget.",
    "- **Emulated days.** Blocks are emulated days with small random changes of floor friction, motor force and "
    "LiDAR noise; the paper's days were real.",
    "- **The world is an emulator**, not the paper's arena: physics, sensors and layout are ours (docs/world.md).",
    "- Statistics are computed as the paper describes them; n/a means the data did not allow the test (too few "
    "levels or runs).",
])


def load(paths: list[str]) -> pd.DataFrame:
    frames = []
    for p in paths:
        path = Path(p)
        path = path / "results.csv" if path.is_dir() else path
        if not path.is_file():
            raise FileNotFoundError(f"no results table at {path}")
        try:
            frames.append(pd.read_csv(path))
        except (OSError, ValueError) as exc:  # pandas' parser errors are ValueErrors
            raise ValueError(f"{path} is not a results table: {exc}") from None
    return pd.concat(frames, ignore_index=True)


def build(df: pd.DataFrame, out: Path, n_boot: int = 200, title: str = "zenfleet report") -> dict:
    out.mkdir(parents=True, exist_ok=True)
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    sections, kinds = [], {}
    for name, part in df.groupby("experiment", sort=False):
        kind = kinds[name] = kind_of(part)
        if kind == "main":
            sections += main_sections(name, part, figures, n_boot)
        elif kind == "scale":
            sections.append(scale_section(name, part, figures, n_boot))
        elif kind in ("loss", "dropout"):
            sections.append(robustness_section(name, part, kind, figures))
    collapse = collapse_figure(sections, figures)
    if collapse:
        sections.append(collapse)
    md = [f"# {title}", "", "Experiments: " + ", ".join(f"{k} ({v}, {int((df['experiment'] == k).sum())} runs)"
                                                          for k, v in kinds.items()) + ".", ""]
    for s in sections:
        md += [f"## {s.title}", "", *s.body]
    comparison = [row for s in sections for row in s.comparison]
    md += ["## The paper's numbers and ours", ""]
    md += table(["quantity", "paper", "ours"], [list(r) for r in comparison]) if comparison else ["(none)", ""]
    md += ["## Discussion", "", DISCUSSION, ""]
    text = "\n".join(md)
    (out / "report.md").write_text(text)
    (out / "report.html").write_text(to_html(text, title))
    numbers = {"experiments": kinds, "sections": {s.title: s.numbers for s in sections},
               "comparison": [dict(zip(("quantity", "paper", "ours"), r, strict=True)) for r in comparison]}
    (out / "analysis.json").write_text(json.dumps(strict_json(numbers), indent=2, default=_plain) + "\n")
    return {"report": str(out / "report.md"), "html": str(out / "report.html"), "experiments": kinds,
            "figures": sorted(p.name for p in figures.glob("*.png"))}


def _plain(obj):
    try:
        return obj.item()
    except AttributeError:
        return str(obj)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet report", description=__doc__)
    parser.add_argument("results", nargs="+", help="grid folders or results.csv tables (several: one report)")
    parser.add_argument("--out", metavar="DIR", help="report folder (default: the first grid folder's report/)")
    parser.add_argument("--bootstrap", type=Range(1, 100_000, integer=True).flag(), default=200,
                        help="bootstrap draws for the intervals")
    parser.add_argument("--title", default="zenfleet: the paper's analyses on our runs")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        df = load(args.results)
    except (OSError, ValueError) as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    missing = {"experiment", "topology", "hidden", "status", "score"} - set(df.columns)
    if missing:
        print(f"{parser.prog}: not a grid results table (missing columns: {', '.join(sorted(missing))})",
              file=sys.stderr)
        return 2
    text = [c for c in ("hidden", "score") if not pd.api.types.is_numeric_dtype(df[c])]
    if text:
        print(f"{parser.prog}: not a grid results table (column {text[0]!r} is not numeric)", file=sys.stderr)
        return 2
    first = Path(args.results[0])
    out = Path(args.out) if args.out else (first if first.is_dir() else first.parent) / "report"
    if out.exists() and not out.is_dir():
        print(f"{parser.prog}: --out: {out} is not a folder", file=sys.stderr)
        return 2
    summary = build(df, out, args.bootstrap, args.title)
    print(json.dumps(summary, indent=2) if args.json else f"report: {summary['report']} and {summary['html']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
