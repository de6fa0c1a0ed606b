"""Percolation thresholds and robustness curves on the 10-robot presets and small generic graphs."""

from __future__ import annotations

import json
import time

import networkx as nx
import numpy as np
import pytest

from zenfleet.topologies.graphs import edges_of, from_edges, fully_connected, modular_hierarchical, ring, watts_strogatz
from zenfleet.topologies.percolation import (
    half_point,
    half_point_error,
    largest_component_curve,
    molloy_reed,
    nonbacktracking,
    percolation_summary,
    removal_at_half,
)

K10, C10, MH = fully_connected(10), ring(10), modular_hierarchical(10, 2)
GRID = np.linspace(0.0, 1.0, 101)


def star(n: int) -> np.ndarray:
    return from_edges(n, [(0, i) for i in range(1, n)])


def hashimoto_radius(a: np.ndarray) -> float:
    """Spectral radius of the explicit 2m x 2m non-backtracking matrix: dart u->v feeds v->w for w != u."""
    darts = [(i, j) for i, j in edges_of(a)] + [(j, i) for i, j in edges_of(a)]
    index = {d: k for k, d in enumerate(darts)}
    b = np.zeros((len(darts), len(darts)))
    for (u, v), k in index.items():
        for w in np.nonzero(a[v])[0]:
            if w != u:
                b[k, index[(v, int(w))]] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(b)))) if len(darts) else 0.0


def test_the_paper_mh_preset_is_two_k5_and_bridge_3_8():
    k5 = edges_of(fully_connected(5))
    assert edges_of(MH) == sorted(k5 + [(i + 5, j + 5) for i, j in k5] + [(3, 8)])


@pytest.mark.parametrize(
    ("a", "kappa", "f_c"), [(K10, 9.0, 0.875), (C10, 2.0, 0.0), (MH, 89 / 21, 1 - 1 / (89 / 21 - 1))]
)
def test_molloy_reed_presets(a, kappa, f_c):
    mr = molloy_reed(a)
    assert mr["kappa"] == pytest.approx(kappa, abs=1e-12) and mr["f_c"] == pytest.approx(f_c, abs=1e-12)


def test_molloy_reed_mh_rounded():
    mr = molloy_reed(MH)
    assert mr["kappa"] == pytest.approx(4.238, abs=1e-3) and mr["f_c"] == pytest.approx(0.691, abs=1e-3)


def test_molloy_reed_degenerate_graphs_give_zero():
    assert molloy_reed(np.zeros((5, 5), dtype=bool))["f_c"] == 0.0
    one_link = from_edges(4, [(0, 1)])  # kappa = 1: nothing to lose
    assert molloy_reed(one_link)["kappa"] == 1.0 and molloy_reed(one_link)["f_c"] == 0.0
    path = from_edges(5, [(i, i + 1) for i in range(4)])  # kappa < 2: raw threshold negative, clamped
    assert molloy_reed(path)["f_c_raw"] < 0.0 and molloy_reed(path)["f_c"] == 0.0


@pytest.mark.parametrize(("a", "lam", "f_c"), [(K10, 8.0, 0.875), (C10, 1.0, 0.0), (MH, 3.224, 1 - 1 / 3.224)])
def test_nonbacktracking_presets(a, lam, f_c):
    nb = nonbacktracking(a)
    assert nb["lambda_max"] == pytest.approx(lam, abs=1e-3) and nb["f_c"] == pytest.approx(f_c, abs=1e-3)
    assert nb["p_c"] == pytest.approx(min(1.0, 1.0 / lam), abs=1e-3)


@pytest.mark.parametrize(
    "a",
    [
        K10,
        C10,
        MH,
        modular_hierarchical(12, 3),
        watts_strogatz(12, 4, 0.3, seed=1),
        from_edges(7, [(0, 1), (1, 2), (2, 0), (2, 3), (3, 4), (3, 5)]),  # unicyclic with a tree hanging off: 1
        from_edges(8, [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2), (4, 5)]),  # disconnected, one component cyclic
        star(6),
    ],
)
def test_nonbacktracking_matches_explicit_hashimoto_matrix(a):
    assert nonbacktracking(a)["lambda_max"] == pytest.approx(hashimoto_radius(a), abs=1e-8)


@pytest.mark.parametrize("a", [star(8), from_edges(9, [(0, 1), (0, 2), (1, 3), (1, 4), (2, 5), (5, 6), (6, 7)])])
def test_trees_have_no_bond_threshold(a):
    nb = nonbacktracking(a)
    assert nb["lambda_max"] <= 1.0 and nb["f_c"] == 0.0 and nb["p_c"] == 1.0


def brute_force_site_sums(a: np.ndarray) -> np.ndarray:
    """Sum of largest-component fractions over all subsets with k nodes removed, one networkx call per subset."""
    n = len(a)
    g, sums = nx.from_numpy_array(a.astype(int)), np.zeros(n + 1)
    for mask in range(2**n):
        alive = [i for i in range(n) if not mask >> i & 1]
        sums[n - len(alive)] += max((len(c) for c in nx.connected_components(g.subgraph(alive))), default=0) / n
    return sums


@pytest.mark.parametrize("a", [C10, MH])
def test_exact_site_enumeration_matches_networkx(a):
    curve = largest_component_curve(a, GRID, "site")
    assert curve["method"] == "exact"
    np.testing.assert_allclose(curve["by_removed_sum"], brute_force_site_sums(a), atol=1e-9)


# Half points in this code's model (each element removed independently with probability f), exact or MC with
# seed 0; the table's values (K10 0.50 / 0.88, ring 0.28 / 0.40, MH 0.35 / 0.68) match these for bond but, for
# site, match the fixed-count model (exactly f*N robots removed) checked below, not the binomial one.
@pytest.mark.parametrize(("a", "expected"), [(K10, 0.5), (C10, 0.3133), (MH, 0.3631)])
def test_site_half_points_binomial(a, expected):
    assert removal_at_half(a, "site") == pytest.approx(expected, abs=1e-3)


@pytest.mark.parametrize(("a", "table"), [(K10, 0.50), (C10, 0.28), (MH, 0.35)])
def test_site_half_points_fixed_count_match_table(a, table):
    assert removal_at_half(a, "site", ensemble="fixed") == pytest.approx(table, abs=0.015)


@pytest.mark.parametrize(("a", "table"), [(K10, 0.88), (C10, 0.40), (MH, 0.68)])
def test_bond_half_points_match_table(a, table):
    curve = largest_component_curve(a, np.linspace(0.3, 0.95, 66), "bond", samples=2000)
    x = half_point(curve)
    assert x == pytest.approx(table, abs=0.015)
    assert half_point_error(curve) < 0.005  # MC (K10, MH) resolves the crossing well inside the tolerance


@pytest.mark.parametrize("mode", ["site", "bond"])
@pytest.mark.parametrize("ensemble", ["binomial", "fixed"])
def test_exact_and_monte_carlo_agree_within_error(mode, ensemble):
    grid = np.linspace(0.0, 1.0, 21)
    exact = largest_component_curve(C10, grid, mode, method="exact", ensemble=ensemble)
    mc = largest_component_curve(C10, grid, mode, method="mc", samples=2000, seed=3, ensemble=ensemble)
    assert exact["method"] == "exact" and mc["method"] == "mc" and (exact["stderr"] == 0).all()
    if ensemble == "binomial":  # fixed counts can pin a point (one link off a ring never splits it): stderr 0
        assert (mc["stderr"][1:-1] > 0).all()
    assert (np.abs(exact["mean"] - mc["mean"]) <= 4 * mc["stderr"] + 1e-9).all()


@pytest.mark.parametrize("method", ["exact", "mc"])
@pytest.mark.parametrize("a", [K10, C10, MH])
def test_site_curve_is_one_intact_and_zero_when_all_removed(a, method):
    curve = largest_component_curve(a, [0.0, 1.0], "site", method=method, samples=50)
    np.testing.assert_allclose(curve["mean"], [1.0, 0.0], atol=1e-12)


def test_complete_graph_site_curve_is_the_survivors():
    exact = largest_component_curve(K10, GRID, "site")
    np.testing.assert_allclose(exact["mean"], 1.0 - GRID, atol=1e-12)
    np.testing.assert_allclose(exact["by_removed"], (10 - np.arange(11)) / 10, atol=1e-12)
    # MC on K_n: each draw's largest component is exactly its survivors, so the mean is their mean fraction.
    mc = largest_component_curve(fully_connected(30), [0.25, 0.5], "site", samples=300, seed=5)
    uniforms = np.random.default_rng(5).random((300, 30))
    np.testing.assert_allclose(mc["mean"], [(uniforms >= f).mean() for f in (0.25, 0.5)], atol=1e-12)


def test_half_point_edges():
    assert np.isnan(half_point({"fraction": [0.0, 1.0], "mean": [1.0, 0.6]}))
    assert half_point({"fraction": [0.0, 1.0], "mean": [0.4, 0.1]}) == 0.0
    assert half_point({"fraction": [0.0, 0.5, 1.0], "mean": [1.0, 0.7, 0.3]}) == pytest.approx(0.75)
    with pytest.raises(ValueError):
        largest_component_curve(K10, GRID, "edge")


def test_summary_is_plain_json_and_fast_for_50_robots():
    for a in (ring(50), modular_hierarchical(50, 5)):
        start = time.perf_counter()
        summary = percolation_summary(a, samples=400, seed=0)
        assert time.perf_counter() - start < 4.0
        assert summary["site_method"] == summary["bond_method"] == "mc"
        assert 0.0 < summary["site_half"] < 1.0 and 0.0 < summary["bond_half"] < 1.0
        assert json.loads(json.dumps(summary, allow_nan=False)) == summary
    preset = percolation_summary(MH)
    assert preset["site_method"] == "exact" and preset["site_half_err"] == 0.0 and preset["bond_method"] == "mc"
    assert all(type(v) in (int, float, str) for v in preset.values())
