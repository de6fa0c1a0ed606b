"""`zenfleet stress percolation` and `zenfleet stress scale`: the comparison logic and small runs through the CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from zenfleet.stress.percolation import comparison_rows, empirical, family_adjacency
from zenfleet.stress.scale import growth_exponent

REPO = Path(__file__).resolve().parents[2]


def test_empirical_collapse_and_the_survivors_largest_component():
    df = pd.DataFrame({"status": "completed", "dropout": [0.0, 0.0, 0.2, 0.2, 0.4, 0.4],
                       "map_accuracy": [90.0, 90.0, 80.0, 80.0, 50.0, 50.0],
                       "largest_component": [10, 10, 6, 6, 2, 4]})
    e = empirical(df, "dropout", "map_accuracy", n=10)
    assert e["performance"] == [100.0, 75.0, 0.0]  # min-max over the sweep
    assert e["collapse_point"] == pytest.approx(0.2 + (50 - 75) / (0 - 75) * 0.2)
    assert e["largest_component"] == pytest.approx([1.0, 0.6, 0.3])
    assert e["lcc_half_point"] == pytest.approx(0.2 + (0.5 - 0.6) / (0.3 - 0.6) * 0.2)


def test_a_drop_within_the_replicates_noise_is_not_a_resolved_collapse():
    noisy = pd.DataFrame({"status": "completed", "loss": [0.0, 0.0, 0.1, 0.1, 0.2, 0.2],
                          "map_accuracy": [96.0, 96.4, 95.9, 96.3, 95.7, 96.1]})
    e = empirical(noisy, "loss", "map_accuracy", n=10)
    assert math.isfinite(e["collapse_point"])  # min-max stretches the wobble to 0-100 ...
    assert e["raw_drop"] == pytest.approx(0.3) and e["drop_stderr"] == pytest.approx(math.sqrt(0.08))
    assert e["drop_resolved"] is False  # ... but 0.3 is under 3 x 0.28
    clear = noisy.assign(map_accuracy=[96.0, 96.4, 80.0, 80.4, 50.0, 50.4])
    assert empirical(clear, "loss", "map_accuracy", n=10)["drop_resolved"] is True
    single = noisy.iloc[::2]
    assert empirical(single, "loss", "map_accuracy", n=10)["drop_resolved"] is None


def test_comparison_pairs_dropout_with_site_and_loss_with_bond():
    theory = [{"family": "ring", "n": 10, "molloy_reed_fc": 0.0, "nonbacktracking_fc": 0.0, "site_half": 0.31,
               "bond_half": 0.40}]
    results = {("ring", 10, "dropout"): {"collapse_point": 0.25, "lcc_half_point": 0.3},
               ("ring", 10, "loss"): {"collapse_point": math.nan}}
    rows = {r["perturbation"]: r for r in comparison_rows(theory, results)}
    assert rows["dropout"]["finite_size_half"] == 0.31 and rows["dropout"]["empirical_lcc_half"] == 0.3
    assert rows["loss"]["finite_size_half"] == 0.40 and math.isnan(rows["loss"]["empirical_collapse"])


def test_families_at_any_n():
    for family in ("ring", "fc", "sw", "mh", "rgg"):
        a = family_adjacency(family, 20)
        assert a.shape == (20, 20) and (a == a.T).all() and not a.diagonal().any()
    assert family_adjacency("fc", 20).sum() == 20 * 19


def test_growth_exponent_of_linear_and_quadratic_costs():
    assert growth_exponent([10, 20, 50], [1.0, 2.0, 5.0]) == pytest.approx(1.0)
    assert growth_exponent([10, 20, 50], [1.0, 4.0, 25.0]) == pytest.approx(2.0)


def test_a_small_percolation_stress_run_through_the_cli(tmp_path):
    out = tmp_path / "p"
    done = subprocess.run([sys.executable, "-m", "zenfleet", "stress", "percolation", "--families", "ring",
                           "--sizes", "20", "--dropout", "0", "0.5", "--loss", "0", "0.3", "--replicates", "1",
                           "--seconds", "2", "--samples", "100", "--out", str(out), "--quiet", "--json"],
                          capture_output=True, text=True, cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    (t,) = summary["theory"]
    assert t["family"] == "ring" and t["n"] == 20 and t["kappa"] == pytest.approx(2.0)
    assert {r["perturbation"] for r in summary["comparison"]} == {"dropout", "loss"}
    dropout = summary["empirical"]["ring_n20_dropout"]
    assert dropout["largest_component"][0] == 1.0 and dropout["largest_component"][1] < 0.5  # half the ring gone
    for name in ("theory.csv", "comparison.csv", "percolation.md", "percolation.json", "dropout.png", "loss.png"):
        assert (out / name).is_file(), name
    assert "not bond percolation" in (out / "percolation.md").read_text()
    table = pd.read_csv(out / "sweeps" / "ring_n20_dropout" / "results.csv")
    assert len(table) == 2 and set(table["status"]) == {"completed"}


def test_a_bad_metric_is_refused():
    done = subprocess.run([sys.executable, "-m", "zenfleet", "stress", "percolation", "--metric", "happiness"],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert done.returncode == 2 and "happiness" in done.stderr


@pytest.mark.slow
def test_a_fleet_of_20_robot_processes_runs_to_completion(tmp_path):
    done = subprocess.run([sys.executable, "-m", "zenfleet", "stress", "scale", "--sizes", "20", "--topologies",
                           "ring", "--seconds", "2", "--out", str(tmp_path / "s")],
                          capture_output=True, text=True, cwd=REPO, timeout=900)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    (run,) = result["runs"]  # processes: the router, the world, the robots' fork server and 20 robots
    assert run["status"] == "completed" and run["processes"] == 23 and run["ticks"] == 10 and run["ledger_ok"]
    assert result["tick_ms"]["ring"]["20"] > 0 and result["rss_mb"]["ring"]["20"] > 20 * 30
