"""Report fixtures: a small synthetic results table shaped like the grids' (known effects, seeded)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

EFFECT = {"fc": 0.0, "ring": 20.0, "sw": 40.0, "mh": 60.0}


def _row(rng, experiment, topology, hidden, replicate, block, **extra):
    m = 40 + EFFECT[topology] / 2 + rng.normal(0, 2)
    energy = {"fc": 90.0, "ring": 20.0, "sw": 20.0, "mh": 42.0}[topology]
    corr = rng.uniform(0, 0.3, 4)
    corr[[0, 3]] += 0.4 if topology == "mh" else 0.0
    return {"experiment": experiment, "mode": "twin", "run": f"{topology}_h{hidden}_r{replicate}",
            "topology": topology, "hidden": hidden, "replicate": replicate, "seed": 2000 + replicate,
            "block": block, **extra, "status": "completed", "transport": int(rng.integers(0, 3)),
            "map_accuracy": m, "energy_j": energy, "score": 0.0,
            "specialisation": 0.3 + EFFECT[topology] / 300 + rng.normal(0, 0.01),
            "corr_m00": corr[0], "corr_m01": corr[1], "corr_m10": corr[1], "corr_m11": corr[3]}


def _results_table(seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for t in EFFECT:
        for h in (32, 128, 512):
            for r in range(5):
                rows.append(_row(rng, "paper", t, h, r, (r * 3 + h) % 10))
        for loss in (0.0, 0.1, 0.2, 0.3):
            for r in range(3):
                rows.append(_row(rng, "loss", t, 128, r, r, loss=loss))
    for h in (32, 64, 128, 256, 512, 1024, 2048, 4096):
        for r in range(3):
            rows.append(_row(rng, "scale", "mh", h, r, 0))
    df = pd.DataFrame(rows)
    df["score"] = df["transport"] * 10 + df["map_accuracy"] - df["energy_j"]
    # loss lowers the score; the scale sweep rises then plateaus at H = 1024 (log2 = 10)
    lossy = df["experiment"] == "loss"
    df.loc[lossy, "score"] -= df.loc[lossy, "loss"].fillna(0) * 300
    scale = df["experiment"] == "scale"
    df.loc[scale, "score"] = 5 * np.minimum(np.log2(df.loc[scale, "hidden"]), 10) + rng.normal(0, 0.5, scale.sum())
    return df


@pytest.fixture
def results_table() -> pd.DataFrame:
    """The table of seed 0, a fresh copy for each test."""
    return _results_table(0)
