"""Cohen's d from summary statistics and DerSimonian-Laird pooling: hand-computed examples and statsmodels."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from statsmodels.stats.meta_analysis import combine_effects

from zenfleet.analysis.meta import cohens_d, pooled_cohens_d, random_effects


def test_cohens_d_equal_groups():
    d, var = cohens_d(10.0, 2.0, 10, 8.0, 2.0, 10)
    assert d == pytest.approx(1.0)
    assert var == pytest.approx(20 / 100 + 1 / 40)  # (n1+n2)/(n1 n2) + d^2/(2(n1+n2))


def test_cohens_d_pooled_sd_unequal_groups():
    # pooled variance (3*1 + 6*4) / 9 = 3
    d, var = cohens_d(5.0, 1.0, 4, 3.0, 2.0, 7)
    assert d == pytest.approx(2 / math.sqrt(3))
    assert var == pytest.approx(11 / 28 + (4 / 3) / 22)
    d_rev, var_rev = cohens_d(3.0, 2.0, 7, 5.0, 1.0, 4)
    assert d_rev == pytest.approx(-d) and var_rev == pytest.approx(var)


def test_cohens_d_rejects_degenerate_input():
    with pytest.raises(ValueError):
        cohens_d(1.0, 1.0, 1, 0.0, 1.0, 5)
    with pytest.raises(ValueError):
        cohens_d(1.0, 0.0, 5, 0.0, 0.0, 5)


def test_dl_hand_example_equal_variances():
    # w = 1; FE = 2; Q = 8; C = 3 - 1 = 2; tau^2 = (8 - 2)/2 = 3; w* = 1/4; SE = sqrt(4/3); I^2 = 6/8
    r = random_effects([0.0, 2.0, 4.0], [1.0, 1.0, 1.0])
    assert (r.fixed_estimate, r.q, r.tau2, r.estimate) == pytest.approx((2.0, 8.0, 3.0, 2.0))
    assert r.se == pytest.approx(math.sqrt(4 / 3))
    assert r.i2 == pytest.approx(0.75)
    assert r.ci == pytest.approx((2 - 1.959964 * math.sqrt(4 / 3), 2 + 1.959964 * math.sqrt(4 / 3)), rel=1e-6)


def test_dl_hand_example_unequal_variances():
    # w = 1, 2, 4; FE = 14/7 = 2; Q = 4 + 2 + 4 = 10; C = 7 - 21/7 = 4; tau^2 = 8/4 = 2;
    # w* = 1/3, 2/5, 4/9 (sum 53/45); RE = (2/5 + 4/3) / (53/45) = 78/53; I^2 = 8/10
    r = random_effects(np.array([0.0, 1.0, 3.0]), np.array([1.0, 0.5, 0.25]))
    assert r.fixed_estimate == pytest.approx(2.0) and r.fixed_se == pytest.approx(math.sqrt(1 / 7))
    assert (r.q, r.q_df, r.tau2, r.i2) == pytest.approx((10.0, 2, 2.0, 0.8))
    assert r.estimate == pytest.approx(78 / 53)
    assert r.se == pytest.approx(math.sqrt(45 / 53))
    assert r.weights == pytest.approx([15 / 53, 18 / 53, 20 / 53])
    assert r.q_p == pytest.approx(math.exp(-5))  # chi2(2) survival = exp(-q/2)
    # k - 2 = 1 df: t quantile 12.7062; sqrt(tau^2 + SE^2) = sqrt(2 + 45/53)
    half = 12.706205 * math.sqrt(2 + 45 / 53)
    assert r.prediction_interval == pytest.approx((78 / 53 - half, 78 / 53 + half), rel=1e-6)


def test_matches_statsmodels_combine_effects():
    rng = np.random.default_rng(3)
    v = rng.uniform(0.02, 0.2, 9)
    y = 0.6 + rng.normal(0, 0.4, 9) + rng.normal(0, np.sqrt(v))
    r = random_effects(y, v)
    ref = combine_effects(y, v, method_re="dl")
    frame = ref.summary_frame()
    assert r.tau2 > 0  # the example is heterogeneous, so the random-effects path is exercised
    assert r.estimate == pytest.approx(ref.mean_effect_re)
    assert r.se == pytest.approx(ref.sd_eff_w_re)
    assert r.fixed_estimate == pytest.approx(ref.mean_effect_fe)
    assert (r.tau2, r.q, r.i2) == pytest.approx((ref.tau2, ref.q, ref.i2))
    assert r.ci == pytest.approx(tuple(frame.loc["random effect", ["ci_low", "ci_upp"]]))


def test_homogeneous_effects_truncate_tau2_at_zero():
    r = random_effects([0.50, 0.52, 0.49, 0.51], [0.04, 0.05, 0.03, 0.04])
    assert r.q < r.q_df
    assert r.tau2 == 0.0 and r.i2 == 0.0
    assert r.estimate == pytest.approx(r.fixed_estimate) and r.se == pytest.approx(r.fixed_se)


def test_single_study_and_validation():
    r = random_effects([0.3], [0.04])
    assert (r.estimate, r.se, r.tau2, r.i2) == pytest.approx((0.3, 0.2, 0.0, 0.0))
    assert math.isnan(r.q_p) and math.isnan(r.prediction_interval[0])
    with pytest.raises(ValueError):
        random_effects([0.1, 0.2], [0.1])
    with pytest.raises(ValueError):
        random_effects([0.1, 0.2], [0.1, 0.0])


def test_pooled_cohens_d_from_summary_table_is_json_serialisable():
    table = pd.DataFrame({"mean1": [10.0, 9.0, 11.0], "sd1": [2.0, 1.5, 3.0], "n1": [12, 20, 8],
                          "mean2": [8.0, 8.5, 7.0], "sd2": [2.5, 1.8, 2.0], "n2": [12, 18, 9]})
    r = pooled_cohens_d(table)
    d, v = zip(*(cohens_d(*row) for row in table.itertuples(index=False)), strict=True)
    assert r.effects == pytest.approx(list(d)) and r.variances == pytest.approx(list(v))
    assert r.estimate == pytest.approx(random_effects(d, v).estimate)
    out = json.loads(json.dumps(r.to_dict()))
    assert out["estimate"] == pytest.approx(r.estimate) and len(out["ci"]) == 2 and out["k"] == 3
    renamed = table.rename(columns={"mean1": "m_fc"})
    assert pooled_cohens_d(renamed, ("m_fc", "sd1", "n1", "mean2", "sd2", "n2")).estimate == pytest.approx(r.estimate)
    with pytest.raises(ValueError):
        pooled_cohens_d(table, ("mean1", "sd1"))
