"""The report's figures after the paper's (2b-d, 3b-c, 4a-c), from results tables (matplotlib, PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from zenfleet.analysis.robustness import within_noise

ORDER = ("fc", "ring", "sw", "sw4", "rgg", "mh")
COLOURS = {"fc": "#d62728", "ring": "#ff7f0e", "sw": "#2ca02c", "sw4": "#17becf", "rgg": "#9467bd", "mh": "#1f77b4"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _topologies(df: pd.DataFrame) -> list[str]:
    present = list(dict.fromkeys(df["topology"]))
    return [t for t in ORDER if t in present] + [t for t in present if t not in ORDER]


def box_by_topology(df: pd.DataFrame, value: str, path: Path, title: str, ylabel: str) -> Path:
    """Box plots (median, IQR, whiskers at 1.5 IQR) with every run as a point (Fig. 2b, 3b)."""
    plt = _plt()
    tops = _topologies(df)
    fig, ax = plt.subplots(figsize=(5, 3.6))
    data = [df.loc[df["topology"] == t, value].dropna().to_numpy() for t in tops]
    ax.boxplot(data, tick_labels=[t.upper() for t in tops], whis=1.5, showfliers=False)
    rng = np.random.default_rng(0)  # jitter only
    for k, (t, values) in enumerate(zip(tops, data, strict=True)):
        ax.scatter(k + 1 + rng.uniform(-0.12, 0.12, len(values)), values, s=14, color=COLOURS.get(t, "k"), zorder=3)
    ax.set_title(title)
    ax.set_ylabel(ylabel)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def score_by_hidden(df: pd.DataFrame, path: Path, value: str = "score_norm") -> Path:
    """Performance against hidden size, a panel per topology, with the linear fit in log2 H and its 95 % band
    (Fig. 2c)."""
    plt = _plt()
    tops = _topologies(df)
    fig, axes = plt.subplots(1, len(tops), figsize=(3 * len(tops), 3.2), sharey=True, squeeze=False)
    for ax, t in zip(axes[0], tops, strict=True):
        part = df[df["topology"] == t].dropna(subset=[value])
        x, y = np.log2(part["hidden"].to_numpy(float)), part[value].to_numpy(float)
        ax.scatter(x, y, s=14, color=COLOURS.get(t, "k"))
        if len(np.unique(x)) >= 2 and len(x) >= 3:
            grid = np.linspace(x.min(), x.max(), 50)
            fit, band = _line_band(x, y, grid)
            ax.plot(grid, fit, color=COLOURS.get(t, "k"))
            ax.fill_between(grid, fit - band, fit + band, color=COLOURS.get(t, "k"), alpha=0.2)
        ax.set_xticks(sorted(set(x)), [str(int(2**v)) for v in sorted(set(x))])
        ax.set_title(t.upper())
        ax.set_xlabel("hidden size H")
    axes[0][0].set_ylabel("normalised performance")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def scale_curve(df: pd.DataFrame, path: Path, fit: dict | None, value: str = "score_norm") -> Path:
    """Performance against H (log axis) with the piecewise fit and its breakpoint interval (Fig. 2d)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.4))
    x, y = np.log2(df["hidden"].to_numpy(float)), df[value].to_numpy(float)
    ax.scatter(x, y, s=14, color=COLOURS["mh"])
    means = df.groupby("hidden")[value].mean()
    ax.plot(np.log2(means.index.to_numpy(float)), means.values, color="0.5", lw=1)
    if fit and np.isfinite(fit.get("breakpoint", np.nan)):
        bp = fit["breakpoint"]
        grid = np.linspace(x.min(), x.max(), 100)
        ax.plot(grid, fit["intercept"] + fit["slope_before"] * np.minimum(grid, bp)
                + fit["slope_after"] * np.maximum(grid - bp, 0), color=COLOURS["mh"])
        lo, hi = fit.get("breakpoint_ci", (np.nan, np.nan))
        if np.isfinite(lo) and np.isfinite(hi):
            ax.axvspan(lo, hi, color="0.85", zorder=0)
        ax.axvline(bp, color="0.4", ls="--", lw=1)
    ticks = sorted(set(x))
    ax.set_xticks(ticks, [str(int(2**v)) for v in ticks])
    ax.set_xlabel("hidden size H")
    ax.set_ylabel("normalised performance")
    ax.set_title("scale sweep (MH)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def module_matrix(matrix: np.ndarray, path: Path, title: str) -> Path:
    """The 2 x 2 inter-module velocity-correlation matrix as a heat map (Fig. 3c)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(3.6, 3.2))
    im = ax.imshow(matrix, cmap="viridis", vmin=min(0.0, np.nanmin(matrix)), vmax=max(1e-9, np.nanmax(matrix)))
    for (i, j), v in np.ndenumerate(matrix):
        ax.text(j, i, f"{v:.2f}", ha="center", va="center", color="w")
    ticks = [f"module {k}" for k in range(len(matrix))]
    ax.set_xticks(range(len(matrix)), ticks)
    ax.set_yticks(range(len(matrix)), ticks)
    ax.set_title(title)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def robustness_curves(df: pd.DataFrame, level: str, path: Path, xlabel: str, value: str = "score_norm") -> Path:
    """Mean performance (and its spread over runs) against the perturbation level per topology (Fig. 4a, 4b)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for t in _topologies(df):
        g = df[df["topology"] == t].groupby(level)[value]
        mean, sd = g.mean(), g.std().fillna(0)
        x = mean.index.to_numpy(float) * 100
        ax.plot(x, mean.values, marker="o", color=COLOURS.get(t, "k"), label=t.upper())
        ax.fill_between(x, mean - sd, mean + sd, color=COLOURS.get(t, "k"), alpha=0.15)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("normalised performance")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def collapse_bars(table: pd.DataFrame, path: Path) -> Path:
    """Empirical collapse points per topology and perturbation, beside theoretical thresholds where given
    (Fig. 4c). `table`: topology, perturbation, collapse_point, and optionally theory and drop_resolved."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    tops = _topologies(table)
    kinds = list(dict.fromkeys(table["perturbation"]))
    width = 0.8 / max(1, len(kinds))
    for k, kind in enumerate(kinds):
        part = table[table["perturbation"] == kind].set_index("topology")
        values = [float(part["collapse_point"].get(t, np.nan)) * 100 for t in tops]
        bars = ax.bar(np.arange(len(tops)) + k * width, np.nan_to_num(values), width, label=f"{kind} (empirical)")
        if "drop_resolved" in part:  # hatched: a collapse within the replicates' noise
            for bar, t in zip(bars, tops, strict=True):
                if within_noise(part["drop_resolved"].get(t)):
                    bar.set_hatch("//")
                    bar.set_alpha(0.5)
        if "theory" in part:
            theory = [float(part["theory"].get(t, np.nan)) * 100 for t in tops]
            ax.scatter(np.arange(len(tops)) + k * width, theory, marker="_", s=300, color="k", zorder=3)
    ax.set_xticks(np.arange(len(tops)) + width * (len(kinds) - 1) / 2, [t.upper() for t in tops])
    ax.set_ylabel("collapse point (%); no bar: never collapsed")
    ax.set_title("hatched: within noise", fontsize=8)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _line_band(x: np.ndarray, y: np.ndarray, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares line and the half-width of its 95 % confidence band (normal approximation)."""
    X = np.column_stack([np.ones_like(x), x])
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ beta
    dof = max(1, len(x) - 2)
    sigma2 = resid @ resid / dof
    cov = sigma2 * np.linalg.pinv(X.T @ X)
    G = np.column_stack([np.ones_like(grid), grid])
    se = np.sqrt(np.einsum("ij,jk,ik->i", G, cov, G))
    return G @ beta, 1.96 * se


def percolation_panels(curves: dict, results: dict, kind: str, families, sizes, path: Path) -> Path:
    """A panel per family (rows) and N (columns): the expected largest-component fraction from theory (site
    for dropout, bond for loss), the survivors' measured largest component, and the normalised performance
    (0-1) against the removal fraction."""
    plt = _plt()
    mode = "site" if kind == "dropout" else "bond"
    fig, axes = plt.subplots(len(families), len(sizes), figsize=(3 * len(sizes), 2.4 * len(families)),
                             sharex=True, sharey=True, squeeze=False)
    for r, family in enumerate(families):
        for c, n in enumerate(sizes):
            ax = axes[r][c]
            theory = curves.get((family, n, mode))
            if theory is not None:
                ax.plot(np.linspace(0.0, 1.0, len(theory)), theory, color="0.3", label=f"theory ({mode})")
            e = results.get((family, n, kind))
            if e:
                x = np.asarray(e["levels"])
                ax.plot(x, np.asarray(e["performance"]) / 100, "o-", color=COLOURS.get(family, "k"),
                        label="performance (norm.)")
                if "largest_component" in e:
                    ax.plot(x, e["largest_component"], "s--", color="0.6", label="measured largest comp.")
            ax.axhline(0.5, color="0.85", lw=0.8)
            ax.set_title(f"{family.upper()}, N = {n}", fontsize=9)
            if r == len(families) - 1:
                ax.set_xlabel(f"{kind} fraction")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
