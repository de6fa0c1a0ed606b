"""Normalisation per experiment, composite scores under other weights, and collapse points of perturbation sweeps."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from zenfleet.metrics import Normalisation


def normalise(df: pd.DataFrame, column: str = "score", by: str | None = None) -> tuple[pd.Series, dict]:
    """Min-max to 0-100 over the runs of one experiment (or of each group in `by`); the constants come back
    beside the values so they can be stored with the results."""
    if by is None:
        norm = Normalisation.fit(df[column])
        return pd.Series(norm.apply(df[column]), index=df.index), norm.to_dict()
    out, constants = pd.Series(np.nan, index=df.index), {}
    for key, part in df.groupby(by):
        norm = Normalisation.fit(part[column])
        out.loc[part.index] = norm.apply(part[column])
        constants[str(key)] = norm.to_dict()
    return out, constants


def score_with_weights(df: pd.DataFrame, w_trans: float, w_map: float = 1.0, w_energy: float = 1.0) -> pd.Series:
    """The composite score recomputed from a results table's sub-metrics under other weights."""
    return w_trans * df["transport"] + w_map * df["map_accuracy"] - w_energy * df["energy_j"]


# The weights a sensitivity holds fixed while it varies one: the paper's for transport and energy, and the
# paper's test itself varies w_trans with w_map = w_energy = 1.
BASE_WEIGHTS = {"w_trans": 10.0, "w_map": 1.0, "w_energy": 1.0}


def weight_sensitivity(df: pd.DataFrame, weights=range(1, 21), group: str = "topology",
                       vary: str = "w_trans") -> pd.DataFrame:
    """Rows: the values of the weight `vary` (w_trans or w_energy), the others at BASE_WEIGHTS; columns:
    groups; values: the group's mean normalised score under those weights (the input of the paper's Friedman
    rank-stability test)."""
    rows = {}
    for w in weights:
        scores = score_with_weights(df, **{**BASE_WEIGHTS, vary: w})
        norm = Normalisation.fit(scores)
        rows[w] = pd.Series(norm.apply(scores), index=df.index).groupby(df[group]).mean()
    table = pd.DataFrame(rows).T
    table.index.name = vary
    return table


def submetric_orderings(df: pd.DataFrame, group: str = "topology") -> dict[str, list[str]]:
    """Groups ordered best first by each sub-metric's mean alone: more boxes, more map, less energy."""
    means = df.groupby(group)[["transport", "map_accuracy", "energy_j"]].mean()
    return {"transport": means["transport"].sort_values(ascending=False, kind="stable").index.tolist(),
            "map_accuracy": means["map_accuracy"].sort_values(ascending=False, kind="stable").index.tolist(),
            "energy_j": means["energy_j"].sort_values(kind="stable").index.tolist()}


def collapse_point(levels, performance, baseline: float | None = None, fraction: float = 0.5) -> float:
    """The smallest perturbation level where performance falls below `fraction` of the baseline (the
    unperturbed level's by default), linearly interpolated between the sampled levels; NaN if it never does
    (paper 4.10). Levels need not be given sorted."""
    levels = np.asarray(levels, dtype=float)
    performance = np.asarray(performance, dtype=float)
    order = np.argsort(levels)
    levels, performance = levels[order], performance[order]
    if baseline is None:
        baseline = performance[0]
    threshold = fraction * baseline
    below = np.flatnonzero(performance < threshold)
    if len(below) == 0:
        return float("nan")
    k = int(below[0])
    if k == 0:
        return float(levels[0])
    x0, x1, y0, y1 = levels[k - 1], levels[k], performance[k - 1], performance[k]
    return float(x0 + (threshold - y0) * (x1 - x0) / (y1 - y0))


def drop_against_noise(df: pd.DataFrame, kind: str, metric: str, z: float = 3.0) -> dict:
    """Whether the sweep's largest drop of the raw metric (unperturbed level mean minus the lowest level mean)
    stands out of the run-to-run noise: more than z standard errors of a difference of two level means, the
    standard error pooled from the replicates within levels. Min-max normalisation stretches any curve to
    0-100, so a collapse point of a curve that only wobbles within noise says nothing; None: too few
    replicates to tell. Scale-free: the same on a metric and on its min-max normalisation."""
    groups = df.groupby(kind)[metric]
    means, sds, counts = groups.mean().sort_index(), groups.std(ddof=1), groups.count()
    drop = float(means.iloc[0] - means.min())
    usable = counts >= 2
    if not usable.any():
        return {"raw_drop": drop, "drop_stderr": None, "drop_resolved": None}
    pooled_var = float(((counts[usable] - 1) * sds[usable] ** 2).sum() / (counts[usable] - 1).sum())
    stderr = math.sqrt(pooled_var * 2.0 / float(counts.mean()))
    return {"raw_drop": drop, "drop_stderr": stderr, "drop_resolved": bool(drop > z * stderr)}


def within_noise(drop_resolved) -> bool:
    """True only where drop_against_noise said the drop is not resolved (None or NaN: could not tell)."""
    return drop_resolved is not None and drop_resolved == drop_resolved and not bool(drop_resolved)


def collapse_points(df: pd.DataFrame, level: str, value: str = "score_norm", group: str = "topology",
                    fraction: float = 0.5) -> pd.DataFrame:
    """Per group: mean performance at each level (over its runs), the collapse point against that group's
    unperturbed (lowest) level, and whether its largest drop stands out of the noise (drop_against_noise)."""
    rows = []
    for key, part in df.groupby(group):
        curve = part.groupby(level)[value].mean().sort_index()
        rows.append({group: key, "baseline": float(curve.iloc[0]),
                     "collapse_point": collapse_point(curve.index, curve.values, fraction=fraction),
                     "drop_resolved": drop_against_noise(part, level, value)["drop_resolved"],
                     "curve": {float(k): float(v) for k, v in curve.items()}})
    return pd.DataFrame(rows)
