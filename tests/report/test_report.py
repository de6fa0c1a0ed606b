"""`zenfleet report` on a small fixture table: every section, figure and the paper-vs-ours table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from zenfleet.report.cli import build
from zenfleet.report.html import to_html

REPO = Path(__file__).resolve().parents[2]


def test_the_report_has_the_papers_figures_and_numbers(tmp_path, results_table):
    lossy = results_table[(results_table["experiment"] == "loss") & (results_table["topology"] == "ring")]
    ring_at_20 = lossy[lossy["loss"] == 0.2][["transport", "map_accuracy"]].mean()
    summary = build(results_table, tmp_path / "r", n_boot=20)
    assert summary["experiments"] == {"paper": "main", "loss": "loss", "scale": "scale"}
    assert set(summary["figures"]) == {"paper_fig2b.png", "paper_fig2c.png", "paper_fig3b.png", "paper_fig3c.png",
                                       "scale_fig2d.png", "loss_fig4a.png", "fig4c.png"}
    for name in summary["figures"]:
        assert (tmp_path / "r" / "figures" / name).stat().st_size > 5000
    md = (tmp_path / "r" / "report.md").read_text()
    for text in ("Kruskal-Wallis", "Linear mixed model", "Two-way ANOVA", "Friedman", "Hinge fit",
                 "collapse point", "The paper's numbers and ours", "Discussion"):
        assert text in md
    numbers = json.loads((tmp_path / "r" / "analysis.json").read_text(),
                         parse_constant=lambda c: pytest.fail(f"{c} in analysis.json"))
    main = numbers["sections"]["paper: topology and scale (Fig. 2c)"]
    # the fixture's topology effect is strong and its scale effect nil
    assert main["mixed_model"]["lrt_topology"]["p"] < 1e-6 and main["mixed_model"]["lrt_scale"]["p"] > 0.01
    scale = numbers["sections"]["scale: scale sweep (Fig. 2d)"]["piecewise"]
    assert abs(2 ** scale["breakpoint"] - 1024) < 300  # the fixture plateaus at H = 1024
    # the sweep's raw parts per size beside the normalised fit
    sweep = results_table[results_table["experiment"] == "scale"]
    per = numbers["sections"]["scale: scale sweep (Fig. 2d)"]["per_hidden"]
    h64 = sweep[sweep["hidden"] == 64]
    assert [r["hidden"] for r in per] == [32, 64, 128, 256, 512, 1024, 2048, 4096] and per[1]["runs"] == 3
    assert per[1]["transport_mean"] == pytest.approx(h64["transport"].mean())
    assert per[1]["score_std"] == pytest.approx(h64["score"].std())
    assert f"{h64['score'].mean():.1f} +- {h64['score'].std():.1f}" in md
    line = numbers["sections"]["scale: scale sweep (Fig. 2d)"]["linear_per_doubling"]["transport"]
    slope, _ = np.polyfit(np.log2(sweep["hidden"]), sweep["transport"], 1)
    assert line["slope"] == pytest.approx(slope) and line["se"] > 0
    loss = numbers["sections"]["loss: robustness to packet loss (Fig. 4a)"]["collapse_points"]
    fc = next(r for r in loss if r["topology"] == "fc")
    assert 0.1 < fc["collapse_point"] < 0.3  # FC's baseline is lowest: it collapses first
    # beside the composite, what the robots did at each level (its means, not the normalised score)
    subs = numbers["sections"]["loss: robustness to packet loss (Fig. 4a)"]["sub_metrics"]
    ring = next(r for r in subs if r["topology"] == "ring" and r["loss"] == 0.2)
    assert ring["transport"] == pytest.approx(ring_at_20["transport"])
    assert ring["map_accuracy"] == pytest.approx(ring_at_20["map_accuracy"])
    assert len(subs) == 16 and f"{ring_at_20['transport']:.1f} / {ring_at_20['map_accuracy']:.1f}" in md
    weights = numbers["sections"]["paper: sensitivity to the transport weight"]
    assert sorted(weights["energy_weight_sensitivity"], key=float) == [str(round(0.1 * k, 1)) for k in range(11)]
    assert set(weights["submetric_orderings"]) == {"transport", "map_accuracy", "energy_j"}
    assert "Ranking by each sub-metric alone" in md and "w_energy from 0 to 1" in md
    rows = {r["quantity"]: r for r in numbers["comparison"]}
    assert rows["ordering at H = 128"]["paper"] == "MH > SW > RING > FC"
    assert rows["highest specialisation"]["ours"] == "MH"
    html = (tmp_path / "r" / "report.html").read_text()
    assert html.count("<img") == 7 and html.count("<table>") == 7 and "<li>" in html


def test_html_renders_the_markdown_subset():
    md = "# T\n\nsome `code` **bold**\n\n| a | b |\n| --- | --- |\n| 1 | <2> |\n\n- x\n- y\n\n![f](f.png)\n"
    page = to_html(md, "T")
    assert "<h1>T</h1>" in page and "<code>code</code>" in page and "<strong>bold</strong>" in page
    assert "<td>&lt;2&gt;</td>" in page and "<li>y</li>" in page and '<img alt="f" src="f.png">' in page
    assert "<td>---</td>" not in page


def test_the_cli_writes_the_report_and_rejects_a_foreign_table(tmp_path, results_table):
    table = tmp_path / "results.csv"
    results_table.query("experiment == 'paper'").to_csv(table, index=False)
    done = subprocess.run([sys.executable, "-m", "zenfleet", "report", str(table), "--out", str(tmp_path / "r"),
                           "--bootstrap", "10", "--json"], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["experiments"] == {"paper": "main"}
    pd.DataFrame({"x": [1]}).to_csv(tmp_path / "other.csv", index=False)
    bad = subprocess.run([sys.executable, "-m", "zenfleet", "report", str(tmp_path / "other.csv")],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert bad.returncode == 2 and "missing columns" in bad.stderr
    missing = subprocess.run([sys.executable, "-m", "zenfleet", "report", str(tmp_path / "nowhere")],
                             capture_output=True, text=True, cwd=REPO, timeout=120)
    assert missing.returncode == 2 and "no results table" in missing.stderr
