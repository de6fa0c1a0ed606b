"""Normalisation per experiment, composite scores under other weights, and collapse points of perturbation sweeps."""

from __future__ import annotations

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


def weight_sensitivity(df: pd.DataFrame, weights=range(1, 21), group: str = "topology") -> pd.DataFrame:
    """Rows: w_trans; columns: groups; values: the group's mean normalised score under that weight (the
    input of the paper's Friedman rank-stability test)."""
    rows = {}
    for w in weights:
        scores = score_with_weights(df, w)
        norm = Normalisation.fit(scores)
        rows[w] = pd.Series(norm.apply(scores), index=df.index).groupby(df[group]).mean()
    table = pd.DataFrame(rows).T
    table.index.name = "w_trans"
    return table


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


def collapse_points(df: pd.DataFrame, level: str, value: str = "score_norm", group: str = "topology",
                    fraction: float = 0.5) -> pd.DataFrame:
    """Per group: mean performance at each level (over its runs) and the collapse point against that group's
    unperturbed (lowest) level."""
    rows = []
    for key, part in df.groupby(group):
        curve = part.groupby(level)[value].mean().sort_index()
        rows.append({group: key, "baseline": float(curve.iloc[0]),
                     "collapse_point": collapse_point(curve.index, curve.values, fraction=fraction),
                     "curve": {float(k): float(v) for k, v in curve.items()}})
    return pd.DataFrame(rows)
