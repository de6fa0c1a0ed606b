"""Hypothesis tests and models of the paper on tidy run tables: Kruskal-Dunn, LMM LRTs, ANOVA, Friedman, hinge fit."""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import patsy
import scikit_posthocs as sp
import statsmodels.api as sm
import statsmodels.formula.api as smf
from scipy import optimize
from scipy import stats as st


def _builtin(obj: Any) -> Any:
    """numpy scalars / tuples -> Python floats / lists so json.dumps works (NaN stays NaN, json writes it)."""
    if isinstance(obj, dict):
        return {str(k): _builtin(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_builtin(v) for v in obj]
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    return obj


class Result:
    """Mixin of the frozen result dataclasses: `to_dict()` gives plain JSON-serialisable values."""

    def to_dict(self) -> dict[str, Any]:
        return _builtin(dataclasses.asdict(self))


# ---------------------------------------------------------------- Kruskal-Wallis + Dunn


@dataclass(frozen=True)
class KruskalDunnResult(Result):
    h: float
    df: int
    p: float
    n: dict[str, int]
    dunn_p: dict[str, float]  # "a|b" with a < b in sorted label order, Bonferroni-adjusted
    notes: tuple[str, ...] = ()


def kruskal_dunn(df: pd.DataFrame, value: str, group: str) -> KruskalDunnResult:
    """Kruskal-Wallis H across the groups and Dunn's pairwise tests (tie-corrected), Bonferroni-adjusted."""
    data = df[[value, group]].dropna()
    data = data.assign(**{group: data[group].astype(str)})
    labels = sorted(data[group].unique())
    samples = [data.loc[data[group] == g, value].to_numpy(float) for g in labels]
    n = {g: len(s) for g, s in zip(labels, samples, strict=True)}
    pairs = [f"{a}|{b}" for i, a in enumerate(labels) for b in labels[i + 1:]]
    nan_pairs = dict.fromkeys(pairs, math.nan)
    k = len(labels)
    if k < 2:
        return KruskalDunnResult(math.nan, max(k - 1, 0), math.nan, n, nan_pairs, ("fewer than 2 groups",))
    # All values tied: H is 0/0 (scipy warns and returns NaN); say so instead
    if np.ptp(data[value].to_numpy(float)) == 0:
        return KruskalDunnResult(math.nan, k - 1, math.nan, n, nan_pairs, ("all values identical",))
    h, p = st.kruskal(*samples)
    table = sp.posthoc_dunn(data, val_col=value, group_col=group, p_adjust="bonferroni")
    dunn = {f"{a}|{b}": float(table.loc[a, b]) for a, b in (pair.split("|") for pair in pairs)}
    return KruskalDunnResult(float(h), k - 1, float(p), n, dunn)


# ---------------------------------------------------------------- linear mixed model


@dataclass(frozen=True)
class LRT(Result):
    chi2: float
    df: int
    p: float


@dataclass(frozen=True)
class LmmFit(Result):
    llf: float
    r2_marginal: float
    r2_conditional: float
    r2_marginal_ci: tuple[float, float]
    block_var: float
    resid_var: float
    method: str  # statsmodels optimiser of the accepted fit ("default", "nm", "powell") or "profile"


@dataclass(frozen=True)
class MixedModelResult(Result):
    lrt_topology: LRT  # null (random intercept only) -> + topology
    lrt_scale: LRT  # topology -> topology + scale
    models: dict[str, LmmFit]  # "null", "topology", "scale", "full"
    block_var: float  # of the full model
    resid_var: float
    n_boot: int
    notes: tuple[str, ...] = field(default=())


@dataclass
class _Fit:
    llf: float
    fixed: np.ndarray  # fixed-effect predictions X beta
    block_var: float
    resid_var: float
    method: str
    notes: list[str]


# The default chain is bfgs -> lbfgs -> cg; in statsmodels 0.15 lbfgs raised "Singular matrix" on a
# well-posed model (which aborts the whole default fit), so we go on with derivative-free optimisers.
_METHODS: tuple[str | None, ...] = (None, "nm", "powell")


def _fit_lmm(y: np.ndarray, exog: np.ndarray, groups: np.ndarray) -> _Fit:
    """statsmodels ML fit of y ~ exog + (1 | groups), optimisers in turn; the exact profile fit if none converges."""
    notes: list[str] = []
    for method in _METHODS:
        name = method or "default"
        # Boundary / singular-covariance warnings are expected when a day effect is absent (a 1x1 covariance
        # that is 0); `converged` already reflects the last optimiser of the chain, so it alone decides.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                res = sm.MixedLM(y, exog, groups=groups).fit(reml=False, method=method)
            except (np.linalg.LinAlgError, ValueError) as exc:
                notes.append(f"{name} optimiser raised: {exc}")
                continue
        if res.converged and np.isfinite(res.llf):
            return _Fit(float(res.llf), exog @ np.asarray(res.fe_params), float(np.asarray(res.cov_re)[0, 0]),
                        float(res.scale), name, notes)
        grad = [str(w.message) for w in caught if "|grad|" in str(w.message)]
        notes.append(f"{name} optimiser did not converge" + (f" ({grad[-1]})" if grad else ""))
    fit = _profile_fit(y, exog, pd.factorize(groups)[0])
    fit.notes[:0] = [*notes, "no statsmodels fit converged; used the exact profile-likelihood fit"]
    return fit


def _profile_fit(y: np.ndarray, exog: np.ndarray, index: np.ndarray) -> _Fit:
    """Exact ML of the random-intercept model: maximise the profile log-likelihood over gamma = block var /
    residual var; within a block V = s2 (I + gamma 11'), whose inverse and determinant are closed-form.
    Fast and warning-free, so the bootstrap refits use it; gamma = 0 (OLS) is included."""
    n, m = len(y), np.bincount(index).astype(float)
    sx = np.zeros((len(m), exog.shape[1]))
    np.add.at(sx, index, exog)
    sy = np.bincount(index, weights=y)
    xtx, xty, yty = exog.T @ exog, exog.T @ y, float(y @ y)

    def solve(u: float) -> tuple[float, np.ndarray, float]:
        gamma = math.exp(u) if u > -np.inf else 0.0
        c = gamma / (1 + gamma * m)  # V_j^-1 = (I - c_j 11') / s2
        a, b = xtx - (sx * c[:, None]).T @ sx, xty - sx.T @ (c * sy)
        beta = np.linalg.lstsq(a, b, rcond=None)[0]
        s2 = max((yty - float(c @ sy**2) - float(b @ beta)) / n, 1e-300)
        return -0.5 * n * (math.log(2 * math.pi * s2) + 1) - 0.5 * float(np.log1p(gamma * m).sum()), beta, s2

    grid = np.linspace(-12.0, 12.0, 49)
    i = int(np.argmax([solve(u)[0] for u in grid]))
    res = optimize.minimize_scalar(lambda u: -solve(u)[0], bounds=(grid[max(i - 1, 0)], grid[min(i + 1, 48)]),
                                   method="bounded")
    best = max((float(res.x), float(grid[i]), -np.inf), key=lambda u: solve(u)[0])
    llf, beta, s2 = solve(best)
    return _Fit(llf, exog @ beta, (math.exp(best) if best > -np.inf else 0.0) * s2, s2, "profile", [])


def _r2(fit: _Fit) -> tuple[float, float]:
    """Nakagawa-Schielzeth marginal and conditional R^2 (population variance of the fixed predictions)."""
    vf = float(np.var(fit.fixed))
    total = vf + fit.block_var + fit.resid_var
    return (vf / total, (vf + fit.block_var) / total) if total > 0 else (math.nan, math.nan)


def _lrt(small: _Fit, big: _Fit, df: int) -> LRT:
    chi2 = max(0.0, 2.0 * (big.llf - small.llf))  # clip optimiser noise below 0
    return LRT(chi2, df, float(st.chi2.sf(chi2, df)))


def _ci(values: list[float]) -> tuple[float, float]:
    arr = np.asarray(values, float)
    arr = arr[np.isfinite(arr)]
    if len(arr) < 2:
        return (math.nan, math.nan)
    lo, hi = np.percentile(arr, [2.5, 97.5])
    return (float(lo), float(hi))


def mixed_model_lrt(df: pd.DataFrame, value: str = "score", topology: str = "topology", scale: str = "log2h",
                    block: str = "block", n_boot: int = 200, seed: int = 0) -> MixedModelResult:
    """LMM value ~ C(topology) + scale + (1 | block), ML fits; LRTs topology vs null and scale on top of topology;
    marginal R^2 of the topology-only, scale-only and full models.

    `scale` must be numeric (the caller passes log2(H)). R^2 CIs: parametric bootstrap, i.e. for each model,
    `n_boot` responses simulated from its own fit (fixed part + N(0, block var) per block + N(0, residual var)),
    refitted by exact profile-likelihood ML (the same estimate statsmodels converges to, without its optimiser
    failures), 2.5/97.5 percentiles (seeded by `seed`). `notes` lists optimiser fallbacks and boundary fits."""
    data = df[[value, topology, scale, block]].dropna()
    data = pd.DataFrame({"y": data[value].to_numpy(float), "topo": data[topology].astype(str).to_numpy(),
                         "scale": data[scale].to_numpy(float), "blk": data[block].astype(str).to_numpy()})
    y, groups = data["y"].to_numpy(), data["blk"].to_numpy()
    n_levels = data["topo"].nunique()
    formulas = {"null": "y ~ 1", "topology": "y ~ C(topo)", "scale": "y ~ scale", "full": "y ~ C(topo) + scale"}
    designs = {name: np.asarray(patsy.dmatrix(f.split("~")[1], data)) for name, f in formulas.items()}
    fits = {name: _fit_lmm(y, x, groups) for name, x in designs.items()}
    notes = [f"{name}: {n}" for name, fit in fits.items() for n in fit.notes]
    index, block_codes = pd.factorize(groups)

    rng = np.random.default_rng(seed)
    models: dict[str, LmmFit] = {}
    for name, fit in fits.items():
        r2m, r2c = _r2(fit)
        boot: list[float] = []
        for _ in range(n_boot if name != "null" else 0):  # the null model has no fixed variance: R^2 = 0
            u = rng.normal(0.0, math.sqrt(max(fit.block_var, 0.0)), len(block_codes))
            y_star = fit.fixed + u[index] + rng.normal(0.0, math.sqrt(fit.resid_var), len(y))
            boot.append(_r2(_profile_fit(y_star, designs[name], index))[0])
        if fit.block_var <= 1e-4 * (fit.block_var + fit.resid_var):
            notes.append(f"{name}: block variance estimated ~0 (on the boundary)")
        ci = (0.0, 0.0) if name == "null" else _ci(boot)
        models[name] = LmmFit(fit.llf, r2m, r2c, ci, fit.block_var, fit.resid_var, fit.method)

    full = fits["full"]
    return MixedModelResult(_lrt(fits["null"], fits["topology"], n_levels - 1), _lrt(fits["topology"], full, 1),
                            models, full.block_var, full.resid_var, n_boot, tuple(notes))


# ---------------------------------------------------------------- two-way ANOVA


@dataclass(frozen=True)
class AnovaTerm(Result):
    ss: float
    df: float
    f: float
    p: float
    partial_eta2: float


@dataclass(frozen=True)
class AnovaResult(Result):
    terms: dict[str, AnovaTerm]  # keyed a, b and "a:b"
    residual_ss: float
    residual_df: float


def two_way_anova(df: pd.DataFrame, value: str, a: str, b: str) -> AnovaResult:
    """Type-II two-way ANOVA value ~ C(a) * C(b) (both categorical, with interaction); partial eta^2 = SS/(SS+SSE)."""
    data = df[[value, a, b]].dropna()
    # Internal column names keep arbitrary user names out of the formula
    data = pd.DataFrame({"y": data[value].to_numpy(float), "fa": data[a].astype(str).to_numpy(),
                         "fb": data[b].astype(str).to_numpy()})
    table = sm.stats.anova_lm(smf.ols("y ~ C(fa) * C(fb)", data).fit(), typ=2)
    sse, dfe = float(table.loc["Residual", "sum_sq"]), float(table.loc["Residual", "df"])
    terms = {}
    for key, row in ((a, "C(fa)"), (b, "C(fb)"), (f"{a}:{b}", "C(fa):C(fb)")):
        ss = float(table.loc[row, "sum_sq"])
        terms[key] = AnovaTerm(ss, float(table.loc[row, "df"]), float(table.loc[row, "F"]),
                               float(table.loc[row, "PR(>F)"]), ss / (ss + sse) if ss + sse > 0 else math.nan)
    return AnovaResult(terms, sse, dfe)


# ---------------------------------------------------------------- Friedman rank stability


@dataclass(frozen=True)
class FriedmanResult(Result):
    statistic: float
    p: float
    kendall_w: float
    n_conditions: int
    n_treatments: int
    mean_rank: dict[str, float]  # rank 1 = largest value in a row
    ordering: list[str]  # treatments by mean rank, best first
    identical_ordering: bool  # every row ranks the treatments the same way


def friedman_rank_stability(table: pd.DataFrame) -> FriedmanResult:
    """Friedman test over rows = conditions (blocks, e.g. weights) x columns = treatments (e.g. topologies);
    Kendall's W = chi2 / (n (k - 1)) from the tie-corrected statistic. NaN statistic/W if every row is all ties."""
    table = table.dropna()
    n, k = table.shape
    if k < 3 or n < 2:
        raise ValueError(f"Friedman needs >= 3 treatments and >= 2 conditions, got {k} and {n}")
    ranks = table.rank(axis=1, ascending=False, method="average")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-tied rows give 0/0; reported as NaN
        stat, p = st.friedmanchisquare(*(table[c].to_numpy(float) for c in table.columns))
    mean_rank = {str(c): float(v) for c, v in ranks.mean().items()}
    ordering = sorted(mean_rank, key=lambda c: mean_rank[c])
    identical = bool((ranks.to_numpy() == ranks.to_numpy()[0]).all())
    return FriedmanResult(float(stat), float(p), float(stat) / (n * (k - 1)), n, k, mean_rank, ordering, identical)


# ---------------------------------------------------------------- piecewise (hinge) regression


@dataclass(frozen=True)
class PiecewiseResult(Result):
    breakpoint: float  # in the units of x (log2 H: the caller converts back with 2 ** breakpoint)
    breakpoint_ci: tuple[float, float]
    intercept: float
    slope_before: float
    se_before: float
    slope_after: float
    se_after: float
    p_after: float  # t-test of slope_after = 0, df n - 4
    rss: float
    n: int
    f_vs_line: float  # (RSS_line - RSS_hinge)/2 over RSS_hinge/(n-4); approximate (breakpoint is estimated)
    p_vs_line: float
    bic_hinge: float
    bic_line: float
    n_boot: int


def _design(x: np.ndarray, c: float) -> np.ndarray:
    return np.column_stack([np.ones_like(x), x, np.maximum(x - c, 0.0)])


def _rss_grid(x: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """RSS of the hinge fit at every candidate breakpoint at once (batched normal equations)."""
    xs = np.stack([_design(x, c) for c in grid])  # (G, n, 3)
    xtx, xty = np.einsum("gni,gnj->gij", xs, xs), np.einsum("gni,n->gi", xs, y)
    beta = np.linalg.solve(xtx, xty[..., None])[..., 0]
    return ((y[None, :] - np.einsum("gni,gi->gn", xs, beta)) ** 2).sum(axis=1)


def _rss_at(x: np.ndarray, y: np.ndarray, c: float) -> float:
    beta, *_ = np.linalg.lstsq(_design(x, c), y, rcond=None)
    return float(((y - _design(x, c) @ beta) ** 2).sum())


def _breakpoint(x: np.ndarray, y: np.ndarray, grid: np.ndarray) -> float:
    """Grid search, then bounded Brent/golden refinement between the neighbours of the best grid point."""
    i = int(np.argmin(_rss_grid(x, y, grid)))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    res = optimize.minimize_scalar(lambda c: _rss_at(x, y, c), bounds=(lo, hi), method="bounded",
                                   options={"xatol": 1e-6 * max(grid[-1] - grid[0], 1e-12)})
    return float(res.x) if res.fun <= _rss_at(x, y, grid[i]) else float(grid[i])


def piecewise_regression(x: np.ndarray, y: np.ndarray, n_boot: int = 200, seed: int = 0,
                         n_grid: int = 200) -> PiecewiseResult:
    """Continuous two-segment fit y = b0 + b1 x + b2 max(x - c, 0), c between the 2nd and second-to-last
    distinct x; slope after c = b1 + b2. SEs are conditional on c (sigma^2 = RSS/(n-4)). Breakpoint 95% CI:
    residual bootstrap (fitted + resampled residuals inflated by sqrt(n/(n-4)), refit c), percentiles."""
    x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    distinct = np.unique(x)
    n = len(x)
    if len(distinct) < 4 or n < 5:
        raise ValueError(f"piecewise fit needs >= 4 distinct x and >= 5 points, got {len(distinct)} and {n}")
    grid = np.linspace(distinct[1], distinct[-2], n_grid)
    c = _breakpoint(x, y, grid)
    design = _design(x, c)
    beta, *_ = np.linalg.lstsq(design, y, rcond=None)
    fitted = design @ beta
    resid = y - fitted
    rss, dfe = float(resid @ resid), n - 4
    cov = rss / dfe * np.linalg.inv(design.T @ design)
    se_before = math.sqrt(cov[1, 1])
    slope_after = float(beta[1] + beta[2])
    se_after = math.sqrt(max(cov[1, 1] + cov[2, 2] + 2 * cov[1, 2], 0.0))
    p_after = float(2 * st.t.sf(abs(slope_after / se_after), dfe)) if se_after > 0 else math.nan

    line = np.column_stack([np.ones_like(x), x])
    rss_line = float(((y - line @ np.linalg.lstsq(line, y, rcond=None)[0]) ** 2).sum())
    f_stat = ((rss_line - rss) / 2) / (rss / dfe) if rss > 0 else math.inf
    tiny = 1e-300  # log of an exact fit's RSS

    def bic(r: float, k: int) -> float:  # k counts sigma too
        return n * math.log(max(r, tiny) / n) + k * math.log(n)

    rng = np.random.default_rng(seed)
    scaled = (resid - resid.mean()) * math.sqrt(n / dfe)
    boot = [_breakpoint(x, fitted + rng.choice(scaled, n, replace=True), grid) for _ in range(n_boot)]
    return PiecewiseResult(c, _ci(boot), float(beta[0]), float(beta[1]), se_before, slope_after, se_after, p_after,
                           rss, n, float(f_stat), float(st.f.sf(f_stat, 2, dfe)), bic(rss, 5), bic(rss_line, 3),
                           n_boot)
