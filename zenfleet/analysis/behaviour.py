"""Behaviour measures of one run from its trajectory log: specialisation index, inter-module velocity correlation."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

N_ACTIONS = 5


def read_trajectory(path: str | Path) -> dict[str, np.ndarray]:
    """trajectory.csv as arrays of shape (ticks, robots): vx_mps, vy_mps, action (and tick, robot ids)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {"vx_mps": np.zeros((0, 0)), "vy_mps": np.zeros((0, 0)), "action": np.zeros((0, 0), dtype=int)}
    ticks = np.array([int(r["tick"]) for r in rows])
    robots = np.array([int(r["robot"]) for r in rows])
    t_index = {t: i for i, t in enumerate(np.unique(ticks))}
    shape = (len(t_index), int(robots.max()) + 1)
    out = {"vx_mps": np.full(shape, np.nan), "vy_mps": np.full(shape, np.nan), "action": np.full(shape, -1)}
    ti = np.array([t_index[t] for t in ticks])
    for name in ("vx_mps", "vy_mps"):
        out[name][ti, robots] = [float(r[name]) for r in rows]
    out["action"][ti, robots] = [int(r["action"]) for r in rows]
    return out


def action_frequencies(actions: np.ndarray, n_actions: int = N_ACTIONS) -> np.ndarray:
    """(robots, n_actions) share of each action in each robot's log (ticks, robots); -1 entries are ignored."""
    actions = np.asarray(actions)
    freq = np.zeros((actions.shape[1], n_actions))
    for i in range(actions.shape[1]):
        a = actions[:, i]
        a = a[(a >= 0) & (a < n_actions)]
        if len(a):
            freq[i] = np.bincount(a, minlength=n_actions) / len(a)
    return freq


def specialisation_index(actions: np.ndarray, robots=None, n_actions: int = N_ACTIONS) -> float:
    """S = mean over robots of sum_a p_{i,a}^2 (paper 4.14): 1/n_actions for uniform use of the actions, 1
    when every robot repeats one action. `robots` picks the robots counted (e.g. the live ones)."""
    freq = action_frequencies(actions, n_actions)
    idx = np.arange(freq.shape[0]) if robots is None else np.asarray(list(robots), dtype=int)
    idx = idx[freq[idx].sum(axis=1) > 0]
    return float(np.mean(np.sum(freq[idx] ** 2, axis=1))) if len(idx) else float("nan")


def velocity_correlation(vx: np.ndarray, vy: np.ndarray) -> np.ndarray:
    """(robots, robots) zero-lag Pearson correlation of planar velocity series, the mean of the x and the y
    components' correlations; NaN where a robot's component never varies (it stood still)."""
    corr = np.full((vx.shape[1], vx.shape[1]), np.nan)
    parts = []
    for v in (np.asarray(vx, float), np.asarray(vy, float)):
        centred = v - np.nanmean(v, axis=0)
        centred = np.nan_to_num(centred)
        norm = np.sqrt(np.sum(centred**2, axis=0))
        with np.errstate(invalid="ignore", divide="ignore"):
            c = (centred.T @ centred) / np.outer(norm, norm)
        c[(norm == 0)[:, None] | (norm == 0)[None, :]] = np.nan
        parts.append(c)
    stacked = np.stack(parts)
    valid = ~np.isnan(stacked)
    with np.errstate(invalid="ignore"):
        corr = np.where(valid.any(axis=0), np.nansum(stacked, axis=0) / np.maximum(valid.sum(axis=0), 1), np.nan)
    return corr


def module_correlation(vx: np.ndarray, vy: np.ndarray, modules: list[list[int]], robots=None) -> np.ndarray:
    """(M, M) means of the pairwise velocity correlations within (diagonal, pairs i != j) and between modules
    (paper Fig. 3c); `robots` restricts the pairs to those robots (e.g. the live ones)."""
    corr = velocity_correlation(vx, vy)
    keep = set(range(corr.shape[0]) if robots is None else robots)
    out = np.full((len(modules), len(modules)), np.nan)
    for a, ma in enumerate(modules):
        for b, mb in enumerate(modules):
            values = [corr[i, j] for i in ma for j in mb if i != j and i in keep and j in keep]
            values = [v for v in values if not np.isnan(v)]
            if values:
                out[a, b] = float(np.mean(values))
    return out


def run_behaviour(trajectory_csv: str | Path, modules: list[list[int]], robots=None) -> dict:
    """The behaviour columns of a run's results row, over `robots` (ids; e.g. the live ones at the end):
    specialisation and the inter-module correlation matrix (intra = mean of the diagonal, inter = mean off it)."""
    traj = read_trajectory(trajectory_csv)
    s = specialisation_index(traj["action"], robots)
    m = module_correlation(traj["vx_mps"], traj["vy_mps"], modules, robots)
    out = {"specialisation": s}
    if m.size:
        diag = np.diag(m)
        off = m[~np.eye(len(m), dtype=bool)]
        out["corr_intra"] = float(np.nanmean(diag)) if np.isfinite(diag).any() else float("nan")
        out["corr_inter"] = float(np.nanmean(off)) if np.isfinite(off).any() else float("nan")
        for a in range(len(m)):
            for b in range(len(m)):
                out[f"corr_m{a}{b}"] = float(m[a, b])
    return out
