"""The report's sections: each analysis of one experiment as markdown, its figures and its numbers."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from zenfleet.analysis import stats
from zenfleet.analysis.robustness import (
    collapse_points,
    normalise,
    submetric_orderings,
    weight_sensitivity,
    within_noise,
)
from zenfleet.report.paper import ORDERING, PAPER, TOPOLOGY_H128
from zenfleet.viz import paper_figures as figs


@dataclass
class Section:
    """A heading, markdown body, and the numbers behind it (analysis.json), plus paper-vs-ours rows."""

    title: str
    body: list[str] = field(default_factory=list)
    numbers: dict = field(default_factory=dict)
    comparison: list[tuple[str, str, str]] = field(default_factory=list)  # quantity, paper, ours

    def add(self, *lines: str) -> None:
        self.body.extend(lines)


def kind_of(df: pd.DataFrame) -> str:
    """What an experiment is, from the factors that vary in it."""
    if "loss" in df and df["loss"].notna().any():
        return "loss"
    if "dropout" in df and df["dropout"].notna().any():
        return "dropout"
    if df["topology"].nunique() >= 2:
        return "main"
    if df["hidden"].nunique() >= 4:
        return "scale"
    return "other"


def prepare(df: pd.DataFrame) -> tuple[pd.DataFrame, dict]:
    """Completed runs only, normalised 0-100 within the experiment (constants returned)."""
    df = df[df["status"] == "completed"].copy()
    df["score_norm"], constants = normalise(df)
    df["log2h"] = np.log2(df["hidden"].astype(float))
    return df, constants


def fmt(x, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, str):
        return x
    return f"{x:.{digits}f}"


def fmt_p(p: float) -> str:
    if p is None or not math.isfinite(p):
        return "n/a"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def p_is(p: float) -> str:
    """'< 0.001' or '= 0.012', to follow a 'p' in a sentence."""
    text = fmt_p(p)
    return text if text.startswith("<") else f"= {text}"


def table(header: list[str], rows: list[list]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return out + [""]


def order_of(df: pd.DataFrame, value: str = "score_norm") -> list[str]:
    return list(df.groupby("topology")[value].mean().sort_values(ascending=False).index)


# --- the main experiment (Fig. 2b, 2c, 3b, 3c) -----------------------------------------------------------


def main_sections(name: str, df: pd.DataFrame, figures: Path, n_boot: int) -> list[Section]:
    df, constants = prepare(df)
    hs = sorted(df["hidden"].unique())
    h_ref = 128 if 128 in hs else hs[len(hs) // 2]
    at = df[df["hidden"] == h_ref]
    out = []

    s = Section(f"{name}: topology at H = {h_ref} (Fig. 2b)")
    s.add(f"{len(df)} completed runs; scores normalised 0-100 over the experiment (min {fmt(constants['score_min'])},"
          f" max {fmt(constants['score_max'])}).", "")
    path = figs.box_by_topology(at, "score_norm", figures / f"{name}_fig2b.png", f"H = {h_ref}",
                                "normalised performance")
    s.add(f"![Fig. 2b]({path.parent.name}/{path.name})", "")
    rows = []
    for t in figs._topologies(at):
        part = at[at["topology"] == t]
        paper = TOPOLOGY_H128.get(t)
        rows.append([t.upper(), len(part), f"{part['score_norm'].mean():.1f} +- {part['score_norm'].std():.1f}",
                     f"{part['transport'].mean():.2f}", f"{part['map_accuracy'].mean():.1f}",
                     f"{part['energy_j'].mean():.0f}", f"{paper[0]} +- {paper[1]}" if paper else "-"])
    s.add(*table(["topology", "runs", "normalised (ours)", "boxes", "map %", "energy J", "paper"], rows))
    kw = stats.kruskal_dunn(at, "score_norm", "topology")
    s.numbers["kruskal_dunn_h_ref"] = kw.to_dict()
    s.add(f"Kruskal-Wallis H = {fmt(kw.h)}, df = {kw.df}, p {p_is(kw.p)}. Dunn (Bonferroni): "
          + ", ".join(f"{k.replace('|', '-')} p {p_is(v)}" for k, v in kw.dunn_p.items()) + ".", "")
    ours = order_of(at)
    s.comparison += [
        (f"ordering at H = {h_ref}", " > ".join(t.upper() for t in ORDERING), " > ".join(t.upper() for t in ours)),
        ("Kruskal-Wallis p", PAPER["kruskal_p"], fmt_p(kw.p)),
        ("Dunn MH-SW p", str(PAPER["dunn_mh_sw_p"]), fmt_p(kw.dunn_p.get("mh|sw", math.nan))),
    ]
    for t in ("mh", "sw", "ring", "fc"):
        if t in set(at["topology"]):
            part = at[at["topology"] == t]["score_norm"]
            s.comparison.append((f"{t.upper()} normalised, H = {h_ref}", f"{TOPOLOGY_H128[t][0]} +- "
                                 f"{TOPOLOGY_H128[t][1]}", f"{part.mean():.1f} +- {part.std():.1f}"))
    out.append(s)

    if len(hs) >= 2:
        out.append(_scale_within_main(name, df, figures, n_boot))
    out.append(_behaviour(name, df, figures))
    out.append(_weights(name, df))
    return out


def _scale_within_main(name: str, df: pd.DataFrame, figures: Path, n_boot: int) -> Section:
    s = Section(f"{name}: topology and scale (Fig. 2c)")
    path = figs.score_by_hidden(df, figures / f"{name}_fig2c.png")
    s.add(f"![Fig. 2c]({path.parent.name}/{path.name})", "")
    rows = []
    for t in figs._topologies(df):
        part = df[df["topology"] == t]
        slope, se = _slope(part["log2h"].to_numpy(float), part["score_norm"].to_numpy(float))
        rows.append([t.upper()] + [f"{part[part['hidden'] == h]['score_norm'].mean():.1f}"
                                   for h in sorted(df["hidden"].unique())] + [f"{slope:.2f} +- {se:.2f}"])
        s.numbers.setdefault("slope_per_doubling", {})[t] = {"slope": slope, "se": se}
    s.add(*table(["topology"] + [f"H = {h}" for h in sorted(df["hidden"].unique())] + ["slope per doubling"], rows))
    lmm = stats.mixed_model_lrt(df, "score_norm", "topology", "log2h", "block", n_boot=n_boot, seed=0)
    s.numbers["mixed_model"] = lmm.to_dict()
    m = lmm.models
    s.add(f"Linear mixed model (topology fixed, log2 H continuous, random intercept per block; ML fits): adding "
          f"topology to the null model chi2({lmm.lrt_topology.df}) = {fmt(lmm.lrt_topology.chi2, 1)}, "
          f"p {p_is(lmm.lrt_topology.p)}; adding scale to topology chi2({lmm.lrt_scale.df}) = "
          f"{fmt(lmm.lrt_scale.chi2, 1)}, p {p_is(lmm.lrt_scale.p)}. Marginal R^2 (parametric bootstrap 95 % "
          f"CI, {n_boot} draws): topology {_r2(m['topology'])}, scale {_r2(m['scale'])}, full {_r2(m['full'])}. "
          f"Block variance {fmt(lmm.block_var)}, residual variance {fmt(lmm.resid_var)}.", "")
    if lmm.notes:
        s.add("Fit notes: " + "; ".join(lmm.notes) + ".", "")
    anova = stats.two_way_anova(df, "score_norm", "topology", "hidden")
    s.numbers["anova"] = anova.to_dict()
    ta, th = anova.terms["topology"], anova.terms["hidden"]
    s.add(f"Two-way ANOVA (topology x hidden size, categorical, with interaction; type II): topology partial "
          f"eta^2 = {fmt(ta.partial_eta2)}, F({ta.df:.0f}, {anova.residual_df:.0f}) = {fmt(ta.f, 1)}, p "
          f"{p_is(ta.p)}; scale partial eta^2 = {fmt(th.partial_eta2, 3)}, F({th.df:.0f}, "
          f"{anova.residual_df:.0f}) = {fmt(th.f, 1)}, p {p_is(th.p)}.", "")
    low = [s.numbers["slope_per_doubling"][t]["slope"] for t in ("fc", "ring") if t in s.numbers["slope_per_doubling"]]
    s.comparison += [
        ("LRT topology chi2(3)", str(PAPER["lrt_topology_chi2"]), fmt(lmm.lrt_topology.chi2, 1)),
        ("LRT scale chi2(1) (p)", f"{PAPER['lrt_scale_chi2']} ({PAPER['lrt_scale_p']})",
         f"{fmt(lmm.lrt_scale.chi2, 1)} ({fmt_p(lmm.lrt_scale.p)})"),
        ("marginal R^2 topology", _paper_ci(PAPER["r2m_topology"]), _r2(m["topology"])),
        ("marginal R^2 scale", _paper_ci(PAPER["r2m_scale"]), _r2(m["scale"])),
        ("marginal R^2 full", _paper_ci(PAPER["r2m_full"]), _r2(m["full"])),
        ("ANOVA partial eta^2 topology (F)", f"{PAPER['anova_eta2_topology']} ({PAPER['anova_f_topology']})",
         f"{fmt(ta.partial_eta2)} ({fmt(ta.f, 1)})"),
        ("ANOVA partial eta^2 scale (F)", f"{PAPER['anova_eta2_scale']} ({PAPER['anova_f_scale']})",
         f"{fmt(th.partial_eta2, 3)} ({fmt(th.f, 1)})"),
        ("slope per doubling, FC and ring (normalised points)", "0.03 +- 0.02",
         ", ".join(f"{v:.2f}" for v in low) or "n/a"),
    ]
    return s


def _behaviour(name: str, df: pd.DataFrame, figures: Path) -> Section:
    s = Section(f"{name}: specialisation and modular coordination (Fig. 3b, 3c)")
    path = figs.box_by_topology(df, "specialisation", figures / f"{name}_fig3b.png", "specialisation index S",
                                "S = mean_i sum_a p_ia^2")
    s.add(f"![Fig. 3b]({path.parent.name}/{path.name})", "")
    kw = stats.kruskal_dunn(df, "specialisation", "topology")
    s.numbers["specialisation_kruskal_dunn"] = kw.to_dict()
    means = df.groupby("topology")["specialisation"].mean()
    s.add("Mean S: " + ", ".join(f"{t.upper()} {means[t]:.3f}" for t in figs._topologies(df)) +
          f" (1/5 = 0.2 is uniform use of the five actions). Kruskal-Wallis p {p_is(kw.p)}.", "")
    s.comparison.append(("highest specialisation", "MH", str(means.idxmax()).upper()))
    mh = df[df["topology"] == "mh"]
    cols = ["corr_m00", "corr_m01", "corr_m10", "corr_m11"]
    if len(mh) and all(c in mh for c in cols):
        matrix = mh[cols].astype(float).mean().to_numpy().reshape(2, 2)
        path = figs.module_matrix(matrix, figures / f"{name}_fig3c.png", f"MH, mean over {len(mh)} runs")
        s.add(f"![Fig. 3c]({path.parent.name}/{path.name})", "")
        s.add(f"MH inter-module velocity correlation: within modules {np.nanmean(np.diag(matrix)):.3f}, between "
              f"{np.nanmean(matrix[0, 1]):.3f} (zero-lag Pearson of planar velocity, mean of x and y).", "")
        s.numbers["mh_module_matrix"] = matrix.tolist()
        s.comparison.append(("MH: within-module coupling above between-module", "yes",
                             "yes" if np.nanmean(np.diag(matrix)) > matrix[0, 1] else "no"))
    return s


ENERGY_WEIGHTS = tuple(round(0.1 * k, 1) for k in range(11))  # w_energy from 0 (energy ignored) to 1 (the paper's)


def _weights(name: str, df: pd.DataFrame) -> Section:
    s = Section(f"{name}: sensitivity to the transport weight")
    table_w = weight_sensitivity(df)
    s.numbers["weight_sensitivity"] = {int(k): {str(c): float(v) for c, v in row.items()}
                                       for k, row in table_w.iterrows()}
    if table_w.shape[1] >= 3:
        fr = stats.friedman_rank_stability(table_w)
        s.numbers["friedman"] = fr.to_dict()
        s.add(f"w_trans from 1 to 20, normalised within each weight: Friedman chi2 = {fmt(fr.statistic)}, p "
              f"{p_is(fr.p)}, Kendall's W = {fmt(fr.kendall_w)}; ordering by mean rank "
              f"{' > '.join(t.upper() for t in fr.ordering)}; identical in every weight: "
              f"{'yes' if fr.identical_ordering else 'no'}.", "")
        s.comparison.append(("ordering stable over w_trans 1-20 (Friedman p)", f"yes ({PAPER['friedman_p']})",
                             f"{'yes' if fr.identical_ordering else 'no'} ({fmt_p(fr.p)})"))
    table_e = weight_sensitivity(df, ENERGY_WEIGHTS, vary="w_energy")
    s.numbers["energy_weight_sensitivity"] = {str(k): {str(c): float(v) for c, v in row.items()}
                                              for k, row in table_e.iterrows()}
    orders = [tuple(row.sort_values(ascending=False, kind="stable").index) for _, row in table_e.iterrows()]
    s.add(f"w_energy from 0 to 1 in steps of 0.1 (w_trans 10, w_map 1), normalised within each weight: ordering "
          f"at w_energy = 0 (transport and map only) {' > '.join(t.upper() for t in orders[0])}, at 1 (the "
          f"paper's) {' > '.join(t.upper() for t in orders[-1])}; the ordering changes at "
          f"{sum(a != b for a, b in zip(orders, orders[1:], strict=False))} of the 10 steps.", "")
    if table_e.shape[1] >= 3:
        fr_e = stats.friedman_rank_stability(table_e)
        s.numbers["energy_friedman"] = fr_e.to_dict()
        s.add(f"Friedman over the w_energy weights: chi2 = {fmt(fr_e.statistic)}, p {p_is(fr_e.p)}, Kendall's W = "
              f"{fmt(fr_e.kendall_w)}.", "")
    means = df.groupby("topology")[["transport", "map_accuracy", "energy_j"]].mean()
    s.add("Sub-metrics, unweighted (mean over runs):", "")
    s.add(*table(["topology", "boxes", "map accuracy %", "energy J"],
                 [[t.upper(), f"{means.loc[t, 'transport']:.2f}", f"{means.loc[t, 'map_accuracy']:.1f}",
                   f"{means.loc[t, 'energy_j']:.0f}"] for t in figs._topologies(df)]))
    orderings = submetric_orderings(df)
    s.numbers["submetric_orderings"] = orderings
    s.add("Ranking by each sub-metric alone (= where the means are equal): " + "; ".join(
        f"{label} {_ranked(orderings[key], means[key])}" for key, label in
        (("transport", "transport"), ("map_accuracy", "map accuracy"), ("energy_j", "energy (less first)"))) + ".",
        "")
    return s


def _ranked(order: list[str], means: pd.Series) -> str:
    """"MH > SW = RING > FC": the groups in order, ties (equal means to 1e-9) joined by =."""
    out = order[0].upper()
    for prev, cur in zip(order, order[1:], strict=False):
        out += (" = " if math.isclose(means[prev], means[cur], rel_tol=0, abs_tol=1e-9) else " > ") + cur.upper()
    return out


# --- scale sweep (Fig. 2d) and robustness (Fig. 4a-c) ---------------------------------------------------------


def scale_section(name: str, df: pd.DataFrame, figures: Path, n_boot: int) -> Section:
    df, _ = prepare(df)
    s = Section(f"{name}: scale sweep (Fig. 2d)")
    # One topology, so energy barely varies and the score is what the robots do: its raw parts per size
    parts = ("transport", "map_accuracy", "energy_j", "score")
    per = df.groupby("hidden")[list(parts)].agg(["mean", "std", "count"])
    s.numbers["per_hidden"] = [{"hidden": int(h), **{f"{k}_{st}": float(r[(k, st)]) for k in parts
                                                     for st in ("mean", "std")}, "runs": int(r[("score", "count")])}
                               for h, r in per.iterrows()]
    s.add("Per size, mean +- standard deviation over the runs:", "")
    s.add(*table(["H", "runs", "boxes", "map %", "energy J", "score"],
                 [[int(h), int(r[("score", "count")]),
                   *(f"{r[(k, 'mean')]:.{d}f} +- {r[(k, 'std')]:.{d}f}" for k, d in
                     (("transport", 2), ("map_accuracy", 1), ("energy_j", 0), ("score", 1)))]
                  for h, r in per.iterrows()]))
    lines = {k: _slope(df["log2h"].to_numpy(float), df[k].to_numpy(float)) for k in ("transport", "map_accuracy")}
    s.numbers["linear_per_doubling"] = {k: {"slope": b, "se": se} for k, (b, se) in lines.items()}
    s.add(f"One line in log2 H through every run, per doubling of H: boxes {fmt(lines['transport'][0], 3)} +- "
          f"{fmt(lines['transport'][1], 3)}, map accuracy {fmt(lines['map_accuracy'][0], 3)} +- "
          f"{fmt(lines['map_accuracy'][1], 3)} points.", "")
    try:
        fit = stats.piecewise_regression(df["log2h"].to_numpy(), df["score_norm"].to_numpy(), n_boot=n_boot, seed=0)
    except ValueError as exc:
        s.add(f"No piecewise fit: {exc}.", "")
        return s
    s.numbers["piecewise"] = fit.to_dict()
    bp, (lo, hi) = 2 ** fit.breakpoint, fit.breakpoint_ci
    path = figs.scale_curve(df, figures / f"{name}_fig2d.png", fit.to_dict())
    s.add(f"![Fig. 2d]({path.parent.name}/{path.name})", "")
    s.add(f"Hinge fit in log2 H: breakpoint H = {bp:.0f} (95 % bootstrap CI {2 ** lo:.0f}-{2 ** hi:.0f}); slope "
          f"before {fit.slope_before:.2f} +- {fit.se_before:.2f}, after {fit.slope_after:.3f} +- "
          f"{fit.se_after:.3f} per doubling (p {p_is(fit.p_after)}); against one line F = {fmt(fit.f_vs_line)}, "
          f"p {p_is(fit.p_vs_line)}.", "")
    b = PAPER["breakpoint_h"]
    s.comparison += [("scale breakpoint H (95 % CI)", f"{b[0]} ({b[1]}-{b[2]})",
                      f"{bp:.0f} ({2 ** lo:.0f}-{2 ** hi:.0f})"),
                     ("slope after the breakpoint per doubling", "0.008 +- 0.013",
                      f"{fit.slope_after:.3f} +- {fit.se_after:.3f}")]
    return s


def robustness_section(name: str, df: pd.DataFrame, level: str, figures: Path, theory=None) -> Section:
    df, _ = prepare(df)
    label = {"loss": "packet loss (%)", "dropout": "robot dropout (%)"}[level]
    s = Section(f"{name}: robustness to {label.split(' (')[0]} (Fig. 4{'a' if level == 'loss' else 'b'})")
    path = figs.robustness_curves(df, level, figures / f"{name}_fig4{'a' if level == 'loss' else 'b'}.png", label)
    s.add(f"![robustness]({path.parent.name}/{path.name})", "")
    cp = collapse_points(df, level)
    s.numbers["collapse_points"] = cp.to_dict(orient="records")
    levels = sorted(df[level].unique())
    rows = [[r["topology"].upper(), *(f"{r['curve'].get(float(v), math.nan):.1f}" for v in levels),
             "never" if not math.isfinite(r["collapse_point"]) else
             f"{r['collapse_point'] * 100:.1f} %" + (" (within noise)" if within_noise(r["drop_resolved"]) else "")]
            for _, r in cp.set_index("topology").loc[figs._topologies(df)].reset_index().iterrows()]
    s.add(*table(["topology", *(f"{v * 100:g} %" for v in levels), "collapse point"], rows))
    s.add("Collapse point: the smallest level where the mean normalised performance (over the runs) falls below "
          "50 % of the same topology's unperturbed mean, interpolated linearly between sampled levels. \"Within "
          "noise\": the largest drop of the topology's curve is under three standard errors of a difference of two "
          "level means (pooled over its runs), so min-max normalisation has stretched noise into the collapse.", "")
    # The composite is mostly energy, which falls with every lost message or robot: what the robots still do
    sub = df.groupby(["topology", level])[["transport", "map_accuracy"]].mean()
    s.numbers["sub_metrics"] = [{"topology": t, level: float(v), "transport": float(r["transport"]),
                                 "map_accuracy": float(r["map_accuracy"])} for (t, v), r in sub.iterrows()]
    s.add("What the robots do at each level, apart from energy (the score's largest term, which falls with every "
          "message or robot lost): mean boxes delivered / map accuracy (%).", "")
    s.add(*table(["topology", *(f"{v * 100:g} %" for v in levels)],
                 [[t.upper(), *(f"{sub.loc[(t, v), 'transport']:.1f} / {sub.loc[(t, v), 'map_accuracy']:.1f}"
                                if (t, v) in sub.index else "n/a" for v in levels)] for t in figs._topologies(df)]))
    if level == "loss":
        s.add("Packet loss here is re-drawn for every message (every 0.2 s), so a lossy link still delivers most "
              "ticks: it is not persistent bond percolation, and percolation thresholds do not predict it directly.",
              "")
    s.numbers["collapse_table"] = [{"topology": r["topology"], "perturbation": level,
                                    "collapse_point": r["collapse_point"], "drop_resolved": r["drop_resolved"],
                                    **({"theory": theory.get(r["topology"])} if theory else {})}
                                   for _, r in cp.iterrows()]
    return s


def collapse_figure(sections: list[Section], figures: Path) -> Section | None:
    rows = [r for s in sections for r in s.numbers.get("collapse_table", [])]
    if not rows:
        return None
    s = Section("collapse points (Fig. 4c)")
    path = figs.collapse_bars(pd.DataFrame(rows), figures / "fig4c.png")
    s.add(f"![Fig. 4c]({path.parent.name}/{path.name})", "")
    if not any("theory" in r for r in rows):
        s.add("Theoretical percolation thresholds are not drawn: they come with the percolation analysis "
              "(`zenfleet stress percolation`).", "")
    return s


def _slope(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    if len(np.unique(x)) < 2:
        return math.nan, math.nan
    X = np.column_stack([np.ones_like(x), x])
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ beta
    dof = max(1, len(x) - 2)
    cov = resid @ resid / dof * np.linalg.inv(X.T @ X)
    return float(beta[1]), float(math.sqrt(cov[1, 1]))


def _r2(fit) -> str:
    lo, hi = fit.r2_marginal_ci
    return f"{fit.r2_marginal:.2f} ({fmt(lo)}-{fmt(hi)})"


def _paper_ci(v: tuple) -> str:
    return f"{v[0]} ({v[1]}-{v[2]})"
