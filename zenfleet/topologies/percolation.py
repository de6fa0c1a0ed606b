"""Percolation theory of a communication graph: Molloy-Reed and non-backtracking thresholds, robustness curves."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

# Cap on (copies x (nodes + links)) handled in one sparse graph, so memory stays ~tens of MB at any N.
_BLOCK_ELEMENTS = 1 << 22
# Above this many nodes the dense 2N x 2N eigen-solve gets slow; switch to a sparse Arnoldi solve.
_DENSE_EIG_LIMIT = 200


def _undirected(adjacency: np.ndarray) -> np.ndarray:
    """Either direction counts as a link; self loops are dropped (they never carry a message to anyone else)."""
    a = np.asarray(adjacency, dtype=bool)
    sym = a | a.T
    np.fill_diagonal(sym, False)
    return sym


def _edge_list(sym: np.ndarray) -> np.ndarray:
    """(M, 2) int array of undirected links i < j."""
    return np.argwhere(np.triu(sym, 1))


def molloy_reed(adjacency: np.ndarray) -> dict:
    """Molloy-Reed ratio kappa = <k^2>/<k> and the random-node-removal threshold f_c = 1 - 1/(kappa - 1).

    Cohen et al. (2000): a giant component survives random removal of a fraction f < f_c of the nodes in the
    configuration-model ensemble with this degree sequence. f_c is clamped to [0, 1]; `f_c_raw` keeps the value
    before clamping (negative when kappa < 2, i.e. no giant component even intact)."""
    degrees = _undirected(adjacency).sum(axis=1).astype(float)
    mean_k = float(degrees.mean()) if len(degrees) else 0.0
    if mean_k == 0.0:
        return {"mean_degree": 0.0, "mean_degree_sq": 0.0, "kappa": 0.0, "f_c": 0.0, "f_c_raw": 0.0}
    mean_k2 = float((degrees**2).mean())
    kappa = mean_k2 / mean_k
    # kappa <= 1 makes 1/(kappa - 1) undefined or negative-infinite in spirit: nothing to remove, f_c = 0.
    f_c_raw = 1.0 - 1.0 / (kappa - 1.0) if kappa > 1.0 else 0.0
    return {
        "mean_degree": mean_k,
        "mean_degree_sq": mean_k2,
        "kappa": kappa,
        "f_c": float(min(1.0, max(0.0, f_c_raw))),
        "f_c_raw": float(f_c_raw),
    }


def _cycle_excess(sym: np.ndarray) -> np.ndarray:
    """Links minus nodes of each connected component: -1 a tree, 0 exactly one cycle, > 0 more."""
    n_comp, labels = connected_components(csr_matrix(sym), directed=False)
    links = np.bincount(labels[_edge_list(sym)[:, 0]], minlength=n_comp)
    return links - np.bincount(labels, minlength=n_comp)


def nonbacktracking(adjacency: np.ndarray) -> dict:
    """Leading eigenvalue of the non-backtracking (Hashimoto) matrix and the bond-percolation thresholds it gives.

    Uses the 2N x 2N Ihara-Bass matrix [[A, I - D], [I, 0]], whose spectrum is the non-backtracking spectrum
    plus/minus trivial +-1s, so its spectral radius equals lambda_max once some component has two independent
    cycles (then lambda_max > 1); graphs with at most one cycle per component (lambda_max 1, or 0 for a forest)
    are decided without the eigen-solve. Message-passing (Karrer, Newman, Zdeborova 2014) puts the
    bond-percolation threshold at occupation p_c = 1/lambda_max, i.e. removal f_c = 1 - p_c; lambda_max <= 1
    means no extensive component to lose, f_c = 0 (p_c clamped to 1)."""
    sym = _undirected(adjacency)
    n = len(sym)
    excess = _cycle_excess(sym) if n else np.array([-1])
    if excess.max() <= 0:
        # Every component has at most one cycle: lambda_max is exactly 1 (a cycle) or 0 (a forest, nilpotent
        # Hashimoto matrix). Decided combinatorially because Ihara-Bass has a defective +-1 there, which an
        # eigen-solver only resolves to ~1e-8, and because a forest would still show the trivial 1.
        lam = 1.0 if excess.max() == 0 else 0.0
    else:
        a = sym.astype(float)
        eye = np.eye(n)
        if n <= _DENSE_EIG_LIMIT:
            ihara = np.block([[a, eye - np.diag(a.sum(axis=1))], [eye, np.zeros((n, n))]])
            lam = float(np.max(np.abs(np.linalg.eigvals(ihara))))
        else:
            from scipy.sparse import bmat, diags, identity
            from scipy.sparse.linalg import eigs

            ident = identity(n, format="csr")
            ihara = bmat([[csr_matrix(a), ident - diags(a.sum(axis=1))], [ident, None]], format="csr")
            lam = float(np.max(np.abs(eigs(ihara, k=1, which="LM", return_eigenvectors=False))))
    p_c = 1.0 / lam if lam > 1.0 else 1.0
    return {"lambda_max": lam, "p_c": float(p_c), "f_c": float(min(1.0, max(0.0, 1.0 - p_c)))}


def _largest_fraction(edges: np.ndarray, n: int, removed: np.ndarray, mode: str) -> np.ndarray:
    """Largest-component size / N for each row of `removed` (one percolated copy of the graph per row).

    All copies go into one block-diagonal sparse graph, so a single C-level connected_components call labels
    every copy at once instead of a Python loop per draw."""
    rows = len(removed)
    u, v = edges[:, 0], edges[:, 1]
    if mode == "site":
        node_alive = ~removed
        alive = node_alive[:, u] & node_alive[:, v]  # a link lives only while both its robots do
    else:
        node_alive, alive = np.ones((rows, n), dtype=bool), ~removed
    r, e = np.nonzero(alive)
    # Row-major nonzero and (i, j)-sorted edges make the source ids nondecreasing: build CSR directly, no COO sort.
    src = r * n + u[e]
    indptr = np.zeros(rows * n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=rows * n), out=indptr[1:])
    graph = csr_matrix((np.ones(len(src), dtype=np.int8), r * n + v[e], indptr), shape=(rows * n, rows * n))
    n_comp, labels = connected_components(graph, directed=False)
    # Removed nodes are singleton components of weight 0: they belong to no component.
    sizes = np.bincount(labels, weights=node_alive.ravel(), minlength=n_comp)
    comp_row = np.empty(n_comp, dtype=np.int64)
    comp_row[labels] = np.arange(rows * n) // n
    best = np.zeros(rows)
    np.maximum.at(best, comp_row, sizes)
    return best / n


def _percolate(sym: np.ndarray, removed: np.ndarray, mode: str) -> np.ndarray:
    """Largest-component fraction for each row of `removed` (rows x removable elements), in memory-bounded blocks."""
    n = len(sym)
    edges = _edge_list(sym)
    block = max(1, _BLOCK_ELEMENTS // (n + len(edges)))
    out = np.empty(len(removed))
    for start in range(0, len(removed), block):
        chunk = removed[start : start + block]
        out[start : start + len(chunk)] = _largest_fraction(edges, n, chunk, mode)
    return out


def _bernstein(by_removed_sum: np.ndarray, f: np.ndarray) -> np.ndarray:
    """sum_k c_k f^k (1 - f)^(M - k): the expected value when each of M elements goes independently."""
    m = len(by_removed_sum) - 1
    k = np.arange(m + 1)
    f = np.asarray(f, dtype=float)[..., None]
    return (by_removed_sum * f**k * (1.0 - f) ** (m - k)).sum(axis=-1)


def largest_component_curve(
    adjacency: np.ndarray,
    fractions: np.ndarray | list[float],
    mode: str = "site",
    method: str = "auto",
    samples: int = 400,
    seed: int = 0,
    exact_limit: int = 2**16,
    ensemble: str = "binomial",
) -> dict:
    """Expected largest-component size / original N after removing each node (site) or link (bond) with prob. f.

    "exact" enumerates all 2^M removal subsets (M = nodes or links) and returns the curve as a polynomial in f,
    so `stderr` is 0 and `by_removed[k]` is the mean over subsets with exactly k removed. "mc" draws `samples`
    seeded copies; the same uniforms are reused at every f (common random numbers), which keeps the curve
    monotone in f while each point is still a mean of `samples` independent draws. "auto" = exact when
    2^M <= exact_limit. ensemble="fixed" removes exactly f*M elements instead (a uniformly random subset, the
    sequential random-failure curve), linearly interpolated between neighbouring integer counts."""
    if mode not in ("site", "bond"):
        raise ValueError(f"mode must be 'site' or 'bond', not {mode!r}")
    if method not in ("auto", "exact", "mc"):
        raise ValueError(f"method must be 'auto', 'exact' or 'mc', not {method!r}")
    if ensemble not in ("binomial", "fixed"):
        raise ValueError(f"ensemble must be 'binomial' or 'fixed', not {ensemble!r}")
    sym = _undirected(adjacency)
    n = len(sym)
    fractions = np.asarray(fractions, dtype=float)
    m = n if mode == "site" else int(sym.sum() // 2)
    if method == "auto":
        method = "exact" if 2**m <= exact_limit else "mc"
    out: dict = {"fraction": fractions, "mode": mode, "method": method, "ensemble": ensemble, "n_removable": m}
    if n == 0:
        return out | {"mean": np.zeros_like(fractions), "stderr": np.zeros_like(fractions)}
    if method == "exact":
        if m > 24:
            raise ValueError(f"exact enumeration of 2^{m} subsets is not feasible; use method='mc'")
        # Subsets in blocks so the bit-mask table never outgrows memory; bit b of the mask = element b removed.
        sums = np.zeros(m + 1)
        step = 1 << 16
        for start in range(0, 2**m, step):
            masks = np.arange(start, min(start + step, 2**m), dtype=np.int64)
            removed = ((masks[:, None] >> np.arange(m)) & 1).astype(bool)
            sums += np.bincount(removed.sum(axis=1), weights=_percolate(sym, removed, mode), minlength=m + 1)
        by_removed = sums / np.array([math.comb(m, i) for i in range(m + 1)], dtype=float)
        if ensemble == "binomial":
            mean = _bernstein(sums, fractions)
        else:
            mean = np.interp(fractions * m, np.arange(m + 1), by_removed)
        stderr = np.zeros_like(fractions)
        return out | {"mean": mean, "stderr": stderr, "by_removed": by_removed, "by_removed_sum": sums}
    rng = np.random.default_rng(seed)
    uniforms = rng.random((samples, m))
    if ensemble == "fixed":
        # Rank order = one random failure sequence per draw; a non-integer f*M rounds up with probability equal
        # to its fractional part, so the expectation is the linear interpolation between neighbouring counts.
        ranks = np.argsort(np.argsort(uniforms, axis=1), axis=1)
        low = np.floor(fractions * m)
        count = low[:, None] + (rng.random((len(fractions), samples)) < (fractions * m - low)[:, None])
    lcc = np.empty((len(fractions), samples))
    # A few fractions at a time, so the removal masks stay bounded for big graphs yet tiny graphs batch together.
    per = max(1, _BLOCK_ELEMENTS // (samples * (n + m + 1)))
    for lo in range(0, len(fractions), per):
        hi = min(lo + per, len(fractions))
        if ensemble == "binomial":
            removed = uniforms[None, :, :] < fractions[lo:hi, None, None]
        else:
            removed = ranks[None, :, :] < count[lo:hi, :, None]
        lcc[lo:hi] = _percolate(sym, removed.reshape(-1, m), mode).reshape(hi - lo, samples)
    stderr = lcc.std(axis=1, ddof=1) / np.sqrt(samples) if samples > 1 else np.zeros(len(fractions))
    return out | {"mean": lcc.mean(axis=1), "stderr": stderr, "samples": samples, "seed": seed}


def _first_crossing(f: np.ndarray, y: np.ndarray, level: float) -> tuple[float, int]:
    """Chord estimate of where y first drops below level, and the grid index just after it (-1: never)."""
    below = np.nonzero(y < level)[0]
    if len(below) == 0:
        return float("nan"), -1
    i = int(below[0])
    if i == 0:
        return float(f[0]), 0
    return float(f[i - 1] + (y[i - 1] - level) / (y[i - 1] - y[i]) * (f[i] - f[i - 1])), i


def half_point(curve: dict, level: float = 0.5) -> float:
    """Removal fraction where the expected largest-component fraction first falls below `level`.

    Linear interpolation on the curve's grid. Exact curves are then refined: a binomial curve by a root finder on
    its polynomial, a fixed-count curve on its own knots k/M (it is piecewise linear there, so that is exact).
    NaN if the curve never falls below `level` on its grid."""
    f, mean = np.asarray(curve["fraction"], dtype=float), np.asarray(curve["mean"], dtype=float)
    guess, i = _first_crossing(f, mean, level)
    if i <= 0 or curve.get("method") != "exact" or "by_removed" not in curve:
        return guess
    if curve.get("ensemble", "binomial") == "fixed":
        m = int(curve["n_removable"])
        knots = np.arange(m + 1) / m
        inside = (knots > f[i - 1]) & (knots < f[i])  # knots between the bracketing grid points sharpen the chord
        fk = np.concatenate([[f[i - 1]], knots[inside], [f[i]]])
        return _first_crossing(fk, np.interp(fk * m, np.arange(m + 1), curve["by_removed"]), level)[0]
    poly = curve["by_removed_sum"]
    g0, g1 = float(_bernstein(poly, f[i - 1])) - level, float(_bernstein(poly, f[i])) - level
    if g0 >= 0.0 > g1:  # a true sign change on the bracket; the exact polynomial root replaces the chord
        return float(brentq(lambda x: float(_bernstein(poly, x)) - level, f[i - 1], f[i], xtol=1e-12))
    return guess


def half_point_error(curve: dict, level: float = 0.5) -> float:
    """Rough 1-sigma error of `half_point`: the curve's stderr at the crossing divided by the local slope.

    0 for exact curves (up to grid interpolation, which the polynomial root removes); NaN without a crossing."""
    x = half_point(curve, level)
    if not np.isfinite(x) or curve.get("method") == "exact":
        return 0.0 if np.isfinite(x) else float("nan")
    f, mean, err = (np.asarray(curve[key], dtype=float) for key in ("fraction", "mean", "stderr"))
    i = int(np.clip(np.searchsorted(f, x), 1, len(f) - 1))
    slope = (mean[i] - mean[i - 1]) / (f[i] - f[i - 1]) if f[i] > f[i - 1] else 0.0
    sigma = float(np.interp(x, f, err))
    return float(sigma / abs(slope)) if slope != 0.0 else float("inf")


def removal_at_half(adjacency: np.ndarray, mode: str = "site", points: int = 101, **curve_kwargs) -> float:
    """Convenience: `half_point` of a `largest_component_curve` on an even grid of `points` fractions over [0, 1]."""
    return half_point(largest_component_curve(adjacency, np.linspace(0.0, 1.0, points), mode=mode, **curve_kwargs))


def percolation_summary(
    adjacency: np.ndarray, samples: int = 400, seed: int = 0, points: int = 101, exact_limit: int = 2**16
) -> dict:
    """Every percolation figure for one graph as plain floats/strings (JSON-serialisable).

    Site and bond half points come from `largest_component_curve` on `points` fractions over [0, 1] (exact when
    2^M <= exact_limit, else Monte Carlo with `samples` draws); `*_half_err` is `half_point_error`."""
    sym = _undirected(adjacency)
    mr, nb = molloy_reed(sym), nonbacktracking(sym)
    grid = np.linspace(0.0, 1.0, points)
    out: dict = {
        "n": int(len(sym)),
        "links": int(sym.sum() // 2),
        "mean_degree": mr["mean_degree"],
        "kappa": mr["kappa"],
        "molloy_reed_f_c": mr["f_c"],
        "molloy_reed_f_c_raw": mr["f_c_raw"],
        "nb_lambda_max": nb["lambda_max"],
        "nb_p_c": nb["p_c"],
        "nb_f_c": nb["f_c"],
    }
    for mode in ("site", "bond"):
        curve = largest_component_curve(sym, grid, mode=mode, samples=samples, seed=seed, exact_limit=exact_limit)
        out[f"{mode}_half"] = half_point(curve)
        out[f"{mode}_half_err"] = half_point_error(curve)
        out[f"{mode}_method"] = str(curve["method"])
    return {key: float(v) if isinstance(v, np.floating) else v for key, v in out.items()}
