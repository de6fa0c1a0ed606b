"""Random-effects (DerSimonian-Laird) meta-analysis of Cohen's d computed from summary statistics."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats as st

from zenfleet.analysis.stats import Result


def cohens_d(mean1: float, sd1: float, n1: int, mean2: float, sd2: float, n2: int) -> tuple[float, float]:
    """(d, sampling variance): d = (mean1 - mean2) / pooled SD, var = (n1+n2)/(n1 n2) + d^2 / (2 (n1+n2))."""
    if n1 < 2 or n2 < 2:
        raise ValueError(f"each group needs n >= 2, got {n1} and {n2}")
    pooled = math.sqrt(((n1 - 1) * sd1**2 + (n2 - 1) * sd2**2) / (n1 + n2 - 2))
    if pooled == 0:
        raise ValueError("pooled SD is 0: d is undefined")
    d = (mean1 - mean2) / pooled
    return d, (n1 + n2) / (n1 * n2) + d**2 / (2 * (n1 + n2))


@dataclass(frozen=True)
class MetaResult(Result):
    k: int
    estimate: float  # random-effects pooled effect
    se: float
    ci: tuple[float, float]
    z: float
    p: float
    tau2: float
    q: float  # Cochran's Q about the fixed-effect mean
    q_df: int
    q_p: float
    i2: float  # fraction in [0, 1] (multiply by 100 for the usual %)
    prediction_interval: tuple[float, float]  # for a new study's true effect; NaN for k < 3
    fixed_estimate: float
    fixed_se: float
    effects: list[float]
    variances: list[float]
    weights: list[float]  # random-effects weights, normalised to sum 1


def random_effects(effects: Sequence[float] | np.ndarray, variances: Sequence[float] | np.ndarray,
                   alpha: float = 0.05) -> MetaResult:
    """DerSimonian-Laird random-effects pooling with a normal (z) CI at level 1 - alpha.

    tau^2 = max(0, (Q - (k-1)) / (sum w - sum w^2 / sum w)) with w = 1/v; I^2 = max(0, (Q - (k-1)) / Q).
    Prediction interval (Higgins, Thompson & Spiegelhalter 2009): estimate +- t(k-2) sqrt(tau^2 + SE^2)."""
    y, v = np.asarray(effects, float).ravel(), np.asarray(variances, float).ravel()
    if y.shape != v.shape or len(y) == 0:
        raise ValueError(f"need as many variances as effects (>= 1), got {len(y)} and {len(v)}")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(v)) and np.all(v > 0)):
        raise ValueError("effects must be finite and variances finite and > 0")
    k = len(y)
    w = 1.0 / v
    fixed = float(w @ y / w.sum())
    q = float(w @ (y - fixed) ** 2)
    df = k - 1
    # With one study C = 0; there is no between-study information, so tau^2 is 0 by definition
    c = float(w.sum() - (w**2).sum() / w.sum())
    tau2 = max(0.0, (q - df) / c) if c > 0 else 0.0
    w_re = 1.0 / (v + tau2)
    est = float(w_re @ y / w_re.sum())
    se = math.sqrt(1.0 / w_re.sum())
    zcrit = float(st.norm.ppf(1 - alpha / 2))
    z = est / se
    half = float(st.t.ppf(1 - alpha / 2, k - 2)) * math.sqrt(tau2 + se**2) if k >= 3 else math.nan
    return MetaResult(
        k=k, estimate=est, se=se, ci=(est - zcrit * se, est + zcrit * se), z=z, p=float(2 * st.norm.sf(abs(z))),
        tau2=tau2, q=q, q_df=df, q_p=float(st.chi2.sf(q, df)) if df > 0 else math.nan,
        i2=max(0.0, (q - df) / q) if q > 0 else 0.0, prediction_interval=(est - half, est + half),
        fixed_estimate=fixed, fixed_se=math.sqrt(1.0 / w.sum()), effects=y.tolist(), variances=v.tolist(),
        weights=(w_re / w_re.sum()).tolist(),
    )


SUMMARY_COLUMNS = ("mean1", "sd1", "n1", "mean2", "sd2", "n2")


def pooled_cohens_d(summary: pd.DataFrame, columns: Sequence[str] = SUMMARY_COLUMNS,
                    alpha: float = 0.05) -> MetaResult:
    """Cohen's d of every row of a summary table (one row per study / comparison; `columns` name mean1, sd1, n1,
    mean2, sd2, n2 in that order), pooled by DerSimonian-Laird. Positive d: group 1 above group 2."""
    if len(columns) != 6:
        raise ValueError(f"need the 6 summary columns {SUMMARY_COLUMNS}, got {tuple(columns)}")
    rows = summary[list(columns)].to_numpy(float)
    pairs = [cohens_d(m1, s1, int(n1), m2, s2, int(n2)) for m1, s1, n1, m2, s2, n2 in rows]
    return random_effects([d for d, _ in pairs], [v for _, v in pairs], alpha=alpha)
