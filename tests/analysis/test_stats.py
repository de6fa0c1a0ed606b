"""Statistics on synthetic run tables: hand formulas, known simulation parameters and independent fits."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pandas as pd
import pytest
import statsmodels.api as sm
import statsmodels.formula.api as smf
from scipy import stats as st

from zenfleet.analysis.stats import (
    friedman_rank_stability,
    kruskal_dunn,
    mixed_model_lrt,
    piecewise_regression,
    two_way_anova,
)

# ---------------------------------------------------------------- Kruskal-Wallis + Dunn

GROUPS = {"a": [1.0, 4.0, 7.0, 10.5], "b": [2.0, 5.0, 8.0], "c": [3.3, 6.0, 9.0, 11.0, 12.0]}  # no ties


def tidy(groups: dict) -> pd.DataFrame:
    return pd.DataFrame([{"g": g, "v": v} for g, vals in groups.items() for v in vals])


def hand_ranks(groups: dict) -> dict[str, np.ndarray]:
    allv = np.concatenate([np.asarray(v) for v in groups.values()])
    rank_of = {v: i + 1 for i, v in enumerate(sorted(allv))}
    return {g: np.array([rank_of[v] for v in vals], float) for g, vals in groups.items()}


def test_kruskal_h_matches_rank_formula():
    ranks = hand_ranks(GROUPS)
    n = sum(len(r) for r in ranks.values())
    h = 12 / (n * (n + 1)) * sum(r.sum() ** 2 / len(r) for r in ranks.values()) - 3 * (n + 1)
    res = kruskal_dunn(tidy(GROUPS), "v", "g")
    assert res.h == pytest.approx(h)
    assert res.df == 2 and res.p == pytest.approx(st.chi2.sf(h, 2))
    assert res.n == {"a": 4, "b": 3, "c": 5}


def test_dunn_bonferroni_matches_hand_formula():
    ranks = hand_ranks(GROUPS)
    n = sum(len(r) for r in ranks.values())
    res = kruskal_dunn(tidy(GROUPS), "v", "g")
    assert set(res.dunn_p) == {"a|b", "a|c", "b|c"}
    for a, b in itertools.combinations(sorted(GROUPS), 2):
        ra, rb = ranks[a], ranks[b]
        z = abs(ra.mean() - rb.mean()) / math.sqrt(n * (n + 1) / 12 * (1 / len(ra) + 1 / len(rb)))
        assert res.dunn_p[f"{a}|{b}"] == pytest.approx(min(1.0, 3 * 2 * st.norm.sf(z)))


def test_dunn_applies_the_tie_correction():
    groups = {"a": [1.0, 2.0, 2.0, 3.0], "b": [2.0, 3.0, 3.0, 5.0], "c": [5.0, 5.0, 6.0, 7.0]}
    allv = pd.Series([v for vals in groups.values() for v in vals])
    ranks = allv.rank().to_numpy().reshape(3, 4)  # mid-ranks, group by group
    n, ties = 12, allv.value_counts().to_numpy()
    var = n * (n + 1) / 12 - (ties**3 - ties).sum() / (12 * (n - 1))
    res = kruskal_dunn(tidy(groups), "v", "g")
    for (i, a), (j, b) in itertools.combinations(enumerate("abc"), 2):
        z = abs(ranks[i].mean() - ranks[j].mean()) / math.sqrt(var * (1 / 4 + 1 / 4))
        assert res.dunn_p[f"{a}|{b}"] == pytest.approx(min(1.0, 3 * 2 * st.norm.sf(z)))


def test_kruskal_dunn_separates_shifted_groups():
    rng = np.random.default_rng(0)
    groups = {"fc": rng.normal(0, 1, 15), "ring": rng.normal(0.1, 1, 15), "mh": rng.normal(5, 1, 15)}
    res = kruskal_dunn(tidy(groups), "v", "g")
    assert res.p < 1e-4
    assert res.dunn_p["fc|mh"] < 1e-3 and res.dunn_p["fc|ring"] > 0.05


def test_kruskal_dunn_degenerate_inputs_give_nan():
    same = kruskal_dunn(tidy({"a": [1.0, 1.0], "b": [1.0, 1.0, 1.0]}), "v", "g")
    assert math.isnan(same.h) and math.isnan(same.p) and math.isnan(same.dunn_p["a|b"]) and same.notes
    one = kruskal_dunn(tidy({"a": [1.0, 2.0, 3.0]}), "v", "g")
    assert math.isnan(one.p) and one.dunn_p == {}
    json.dumps(same.to_dict())


def test_kruskal_dunn_integer_labels_and_nan_rows():
    df = pd.DataFrame({"g": [1, 1, 2, 2, 3, 3, 3], "v": [1.0, 2.0, 3.0, np.nan, 5.0, 6.0, 7.0]})
    res = kruskal_dunn(df, "v", "g")
    assert res.n == {"1": 2, "2": 1, "3": 3}
    assert set(res.dunn_p) == {"1|2", "1|3", "2|3"} and all(0 <= p <= 1 for p in res.dunn_p.values())
    assert json.loads(json.dumps(res.to_dict()))["h"] == pytest.approx(res.h)


# ---------------------------------------------------------------- linear mixed model

EFFECTS = {"fc": 0.0, "ring": 4.0, "sw": 8.0, "mh": 12.0}
BLOCK_VAR, RESID_VAR = 2.0, 4.0
# Balanced design: the fixed-effect variance is the population variance of the topology effects
R2_TOPOLOGY = np.var(list(EFFECTS.values())) / (np.var(list(EFFECTS.values())) + BLOCK_VAR + RESID_VAR)


def simulate(seed: int, scale_slope: float = 0.0, block_var: float = BLOCK_VAR, runs: int = 5,
             days: int = 20) -> pd.DataFrame:
    """4 topologies x H in (32, 128, 512) x `runs` runs over `days` blocks (the paper: 5 runs, 20 days)."""
    rng = np.random.default_rng(seed)
    day = rng.normal(0, math.sqrt(block_var), days)
    rows = []
    for i, (topo, h, _) in enumerate(itertools.product(EFFECTS, (32, 128, 512), range(runs))):
        score = EFFECTS[topo] + scale_slope * math.log2(h) + day[i % days] + rng.normal(0, math.sqrt(RESID_VAR))
        rows.append({"topology": topo, "H": h, "log2h": math.log2(h), "block": i % days, "score": score})
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def lmm_data():
    return simulate(11)


@pytest.fixture(scope="module")
def lmm(lmm_data):
    return mixed_model_lrt(lmm_data, n_boot=20, seed=5)


@pytest.fixture(scope="module")
def lmm_large():
    # 240 runs over 40 days: the marginal R^2 estimate has SD ~0.02 here (0.04 with the paper's 60 runs)
    return mixed_model_lrt(simulate(11, runs=20, days=40), n_boot=100, seed=5)


def test_lmm_detects_topology_but_not_absent_scale(lmm):
    assert lmm.lrt_topology.df == 3 and lmm.lrt_topology.p < 1e-6
    assert lmm.lrt_scale.df == 1 and lmm.lrt_scale.p > 0.01


def test_lmm_marginal_r2_near_population_value(lmm_large):
    topo, scale, full = (lmm_large.models[k] for k in ("topology", "scale", "full"))
    assert topo.r2_marginal == pytest.approx(R2_TOPOLOGY, abs=0.06)
    assert topo.r2_marginal_ci[0] <= R2_TOPOLOGY <= topo.r2_marginal_ci[1]
    assert scale.r2_marginal < 0.02
    assert full.r2_marginal >= topo.r2_marginal - 1e-6 and topo.r2_conditional >= topo.r2_marginal
    for fit in (topo, scale, full):
        lo, hi = fit.r2_marginal_ci
        assert 0 <= lo <= fit.r2_marginal <= hi <= 1
    assert lmm_large.block_var == pytest.approx(BLOCK_VAR, rel=0.6)
    assert lmm_large.resid_var == pytest.approx(RESID_VAR, rel=0.2)
    json.dumps(lmm_large.to_dict())


@pytest.mark.filterwarnings("ignore:The MLE may be on the boundary")
def test_lmm_lrt_matches_direct_statsmodels_fits(lmm_data, lmm):
    def llf(formula: str) -> float:
        return smf.mixedlm(formula, lmm_data, groups=lmm_data["block"]).fit(reml=False, method="nm").llf

    null, topo, full = llf("score ~ 1"), llf("score ~ C(topology)"), llf("score ~ C(topology) + log2h")
    assert lmm.lrt_topology.chi2 == pytest.approx(2 * (topo - null), abs=1e-2)
    assert lmm.lrt_scale.chi2 == pytest.approx(2 * (full - topo), abs=1e-2)


def test_lmm_detects_a_real_scale_effect():
    res = mixed_model_lrt(simulate(2, scale_slope=1.0), n_boot=0)
    assert res.lrt_scale.p < 1e-3 and res.models["scale"].r2_marginal > 0.05


def test_lmm_without_day_effect_flags_boundary():
    res = mixed_model_lrt(simulate(4, block_var=0.0), n_boot=0)
    assert any("boundary" in note for note in res.notes)
    assert all(np.isfinite([m.llf, m.r2_marginal, m.block_var, m.resid_var]).all() for m in res.models.values())
    assert res.lrt_topology.p < 1e-6


def test_lmm_skips_an_optimiser_that_raises(monkeypatch, lmm_data, lmm):
    # Mimic statsmodels 0.15's "Singular matrix" from lbfgs inside the default chain
    original = sm.MixedLM.fit

    def fit(self, *args, method=None, **kwargs):
        if method is None:
            raise np.linalg.LinAlgError("Singular matrix")
        return original(self, *args, method=method, **kwargs)

    monkeypatch.setattr(sm.MixedLM, "fit", fit)
    res = mixed_model_lrt(lmm_data, n_boot=0)
    assert {m.method for m in res.models.values()} == {"nm"}
    assert any("Singular matrix" in note for note in res.notes)
    assert res.lrt_topology.chi2 == pytest.approx(lmm.lrt_topology.chi2, abs=1e-2)
    assert res.lrt_scale.chi2 == pytest.approx(lmm.lrt_scale.chi2, abs=1e-2)


def test_lmm_falls_back_to_exact_profile_fit_when_every_optimiser_fails(monkeypatch, lmm_data, lmm):
    def fit(self, *args, **kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(sm.MixedLM, "fit", fit)
    res = mixed_model_lrt(lmm_data, n_boot=3)
    assert {m.method for m in res.models.values()} == {"profile"}
    assert any("profile-likelihood" in note for note in res.notes)
    # The closed-form profile likelihood reaches statsmodels' ML optimum
    for name, ref in lmm.models.items():
        got = res.models[name]
        assert got.llf == pytest.approx(ref.llf, abs=1e-3)
        assert (got.block_var, got.resid_var) == pytest.approx((ref.block_var, ref.resid_var), abs=1e-3)
    assert res.lrt_topology.chi2 == pytest.approx(lmm.lrt_topology.chi2, abs=1e-2)
    assert res.lrt_scale.chi2 == pytest.approx(lmm.lrt_scale.chi2, abs=1e-2)


# ---------------------------------------------------------------- two-way ANOVA


def test_anova_partial_eta2_matches_hand_sums_of_squares():
    rng = np.random.default_rng(7)
    a_eff, b_eff = {"fc": 0.0, "ring": 2.0, "sw": 3.0, "mh": 6.0}, {32: 0.0, 128: 0.5, 512: 1.0}
    rows = [{"topology": a, "H": b, "score": a_eff[a] + b_eff[b] + rng.normal(0, 1)}
            for a, b, _ in itertools.product(a_eff, b_eff, range(5))]
    df = pd.DataFrame(rows)
    grand = df["score"].mean()
    ma, mb = df.groupby("topology")["score"].mean(), df.groupby("H")["score"].mean()
    cell = df.groupby(["topology", "H"])["score"].mean()
    ss_a = 15 * ((ma - grand) ** 2).sum()
    ss_b = 20 * ((mb - grand) ** 2).sum()
    ss_ab = 5 * sum((cell[(a, b)] - ma[a] - mb[b] + grand) ** 2 for a, b in cell.index)
    ss_e = ((df["score"] - df.set_index(["topology", "H"]).index.map(cell)) ** 2).sum()

    res = two_way_anova(df, "score", "topology", "H")
    assert res.residual_df == 48 and res.residual_ss == pytest.approx(ss_e)
    for key, ss, dof in (("topology", ss_a, 3), ("H", ss_b, 2), ("topology:H", ss_ab, 6)):
        term = res.terms[key]
        f = (ss / dof) / (ss_e / 48)
        assert (term.ss, term.df, term.f) == pytest.approx((ss, dof, f))
        assert term.p == pytest.approx(st.f.sf(f, dof, 48))
        assert term.partial_eta2 == pytest.approx(ss / (ss + ss_e))
    assert res.terms["topology"].partial_eta2 > 0.5
    json.dumps(res.to_dict())


# ---------------------------------------------------------------- Friedman


def test_friedman_matches_hand_formula_without_ties():
    rng = np.random.default_rng(1)
    table = pd.DataFrame(rng.normal(size=(12, 4)) + [0.0, 0.3, 0.6, 0.9], columns=["fc", "ring", "sw", "mh"])
    n, k = table.shape
    rank_sums = table.rank(axis=1).sum()  # direction does not change the statistic
    chi2 = 12 / (n * k * (k + 1)) * (rank_sums**2).sum() - 3 * n * (k + 1)
    res = friedman_rank_stability(table)
    assert res.statistic == pytest.approx(chi2)
    assert res.p == pytest.approx(st.chi2.sf(chi2, k - 1))
    assert res.kendall_w == pytest.approx(chi2 / (n * (k - 1)))
    assert not res.identical_ordering


def test_friedman_identical_ordering_gives_w_one():
    rng = np.random.default_rng(2)
    table = pd.DataFrame(np.tile([1.0, 4.0, 2.0, 3.0], (20, 1)) + rng.normal(0, 0.01, (20, 4)),
                         columns=["fc", "ring", "sw", "mh"], index=range(1, 21))
    res = friedman_rank_stability(table)
    assert res.identical_ordering and res.kendall_w == pytest.approx(1.0)
    assert res.ordering == ["ring", "mh", "sw", "fc"] and res.mean_rank["ring"] == 1.0
    assert res.p < 1e-10
    json.dumps(res.to_dict())


def test_friedman_degenerate_inputs():
    assert math.isnan(friedman_rank_stability(pd.DataFrame(np.ones((5, 3)))).statistic)
    with pytest.raises(ValueError):
        friedman_rank_stability(pd.DataFrame(np.ones((5, 2))))


# ---------------------------------------------------------------- piecewise regression


def test_piecewise_recovers_known_breakpoint():
    rng = np.random.default_rng(0)
    x = np.repeat(np.arange(0.0, 21.0), 2)
    y = 10 * np.minimum(x, 10.0) + rng.normal(0, 1, len(x))
    res = piecewise_regression(x, y, n_boot=100, seed=1)
    assert res.breakpoint == pytest.approx(10.0, abs=0.3)
    assert res.breakpoint_ci[0] <= 10.0 <= res.breakpoint_ci[1]
    assert res.slope_before == pytest.approx(10.0, abs=0.3) and res.p_after > 0.05
    assert res.p_vs_line < 1e-6 and res.bic_hinge < res.bic_line
    json.dumps(res.to_dict())


def test_piecewise_noise_free_breakpoint_off_the_grid():
    x = np.arange(5.0, 13.0)  # log2 H for H = 32 .. 4096
    y = 3 + 10 * np.minimum(x, 10.37)
    res = piecewise_regression(x, y, n_boot=5)
    assert res.breakpoint == pytest.approx(10.37, abs=1e-4)
    assert (res.slope_before, res.slope_after) == pytest.approx((10.0, 0.0), abs=1e-5)


def test_piecewise_standard_errors_match_ols_at_the_breakpoint():
    rng = np.random.default_rng(5)
    x = np.repeat(np.arange(5.0, 13.0), 5)
    y = 2 * x + 1.5 * np.maximum(x - 9.0, 0) + rng.normal(0, 0.5, len(x))
    res = piecewise_regression(x, y, n_boot=0)
    design = np.column_stack([np.ones_like(x), x, np.maximum(x - res.breakpoint, 0)])
    ols = sm.OLS(y, design).fit()
    inflate = math.sqrt((len(x) - 3) / (len(x) - 4))  # ours counts the breakpoint as a 4th parameter
    after = ols.t_test([0, 1, 1])
    assert res.slope_after == pytest.approx(float(after.effect[0]))
    assert res.se_after == pytest.approx(float(after.sd[0, 0]) * inflate)
    assert res.se_before == pytest.approx(float(ols.bse[1]) * inflate)
    assert res.slope_after == pytest.approx(3.5, abs=0.5) and res.p_after < 1e-6


def test_piecewise_straight_line_prefers_line_and_validates():
    rng = np.random.default_rng(9)
    x = np.repeat(np.arange(5.0, 13.0), 5)
    res = piecewise_regression(x, 2 * x + rng.normal(0, 1, len(x)), n_boot=0)
    assert res.p_vs_line > 0.05 and res.bic_line < res.bic_hinge
    assert math.isnan(res.breakpoint_ci[0])  # no bootstrap asked for
    with pytest.raises(ValueError):
        piecewise_regression([1.0, 2.0, 3.0, 1.0, 2.0, 3.0], [1.0, 2.0, 3.0, 1.0, 2.0, 3.0])
