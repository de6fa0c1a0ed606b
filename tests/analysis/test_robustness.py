"""Collapse points, normalisation per experiment and scores under other weights."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from zenfleet.analysis.robustness import (
    collapse_point,
    collapse_points,
    normalise,
    score_with_weights,
    submetric_orderings,
    weight_sensitivity,
    within_noise,
)


def test_collapse_point_interpolates_between_sampled_levels():
    # baseline 80: the threshold 40 is crossed between 0.1 (60) and 0.2 (20): 0.1 + (40 - 60) / (20 - 60) * 0.1
    assert collapse_point([0.0, 0.1, 0.2, 0.3], [80, 60, 20, 10]) == pytest.approx(0.15)


def test_collapse_point_never_reached_is_nan_and_unsorted_levels_are_sorted():
    assert math.isnan(collapse_point([0, 0.1, 0.2], [80, 70, 60]))
    assert collapse_point([0.2, 0.0, 0.1], [20, 80, 60]) == pytest.approx(0.15)


def test_collapse_point_at_the_first_perturbed_level_and_with_a_given_baseline():
    assert collapse_point([0, 10, 20], [80, 30, 10]) == pytest.approx(0 + (40 - 80) / (30 - 80) * 10)
    assert collapse_point([0, 10, 20], [80, 30, 10], baseline=100.0) == pytest.approx((50 - 80) / (30 - 80) * 10)


def test_collapse_points_per_topology_from_run_means():
    df = pd.DataFrame({"topology": ["a"] * 6 + ["b"] * 6, "loss": [0, 0, 0.1, 0.1, 0.2, 0.2] * 2,
                       "score_norm": [90, 70, 50, 30, 10, 10, 60, 60, 55, 55, 50, 50]})
    out = collapse_points(df, "loss").set_index("topology")
    assert out.loc["a", "baseline"] == 80
    assert out.loc["a", "collapse_point"] == pytest.approx(0.1)  # mean 40 at 0.1 is exactly 50 % of 80: not below
    assert math.isnan(out.loc["b", "collapse_point"])
    assert out.loc["a", "curve"] == {0.0: 80.0, 0.1: 40.0, 0.2: 10.0}
    assert out.loc["a", "drop_resolved"]  # a drop of 70 against a pooled standard error of 11.5
    wobble = df.assign(score_norm=[90, 70, 85, 65, 80, 60] * 2)  # a drop of 5 against the same noise
    assert within_noise(collapse_points(wobble, "loss").set_index("topology").loc["a", "drop_resolved"])
    assert not within_noise(None) and not within_noise(float("nan")) and not within_noise(True)


def test_normalise_min_max_and_by_group():
    df = pd.DataFrame({"score": [10.0, 20.0, 30.0, 5.0, 15.0], "g": ["x", "x", "x", "y", "y"]})
    values, constants = normalise(df)
    assert values.tolist() == pytest.approx([20, 60, 100, 0, 40])
    assert constants == {"score_min": 5.0, "score_max": 30.0}
    values, constants = normalise(df, by="g")
    assert values.tolist() == pytest.approx([0, 50, 100, 0, 100])
    assert constants["y"] == {"score_min": 5.0, "score_max": 15.0}


def test_scores_under_other_weights_and_the_sensitivity_table():
    df = pd.DataFrame({"topology": ["a", "b"], "transport": [5, 0], "map_accuracy": [50.0, 90.0],
                       "energy_j": [10.0, 1.0]})
    assert score_with_weights(df, 10).tolist() == [90.0, 89.0]
    table = weight_sensitivity(df, weights=[1, 20])
    assert table.loc[1].tolist() == [0.0, 100.0]  # w = 1: a scores 45, b 89
    assert table.loc[20].tolist() == [100.0, 0.0]  # w = 20: a 140, b 89: the order flips


def test_the_energy_weight_sensitivity_and_the_sub_metric_orderings():
    df = pd.DataFrame({"topology": ["fc", "ring", "mh"], "transport": [3, 1, 3], "map_accuracy": [90.0, 92.0, 91.0],
                       "energy_j": [1350.0, 300.0, 630.0]})
    table = weight_sensitivity(df, weights=[0.0, 1.0], vary="w_energy")
    assert table.index.name == "w_energy"
    # w_energy = 0: transport x 10 + map: fc 120, ring 102, mh 121; = 1: energy decides, ring first
    assert table.loc[0.0].idxmax() == "mh" and table.loc[0.0].idxmin() == "ring"
    assert table.loc[1.0].idxmax() == "ring" and table.loc[1.0].idxmin() == "fc"
    orders = submetric_orderings(df)
    assert orders["transport"][2] == "ring" and set(orders["transport"][:2]) == {"fc", "mh"}
    assert orders["map_accuracy"] == ["ring", "mh", "fc"]
    assert orders["energy_j"] == ["ring", "mh", "fc"]  # less is better
