"""The grid's tidy results table: one row per run, built from its run folder."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

from zenfleet.analysis.behaviour import run_behaviour
from zenfleet.experiments.spec import RunPlan
from zenfleet.topologies.graphs import module_blocks

METRIC_COLUMNS = ("status", "transport", "map_accuracy", "map_accuracy_union", "energy_j", "score", "score_norm",
                  "specialisation", "corr_intra", "corr_inter", "corr_m00", "corr_m01", "corr_m10", "corr_m11",
                  "messages_sent", "messages_delivered", "messages_dropped", "bytes_sent", "alive", "ledger_ok",
                  "ticks", "wall_time_s")


def read_run(folder: Path) -> dict | None:
    """The figures of a finished run folder (None if it has not completed)."""
    try:
        manifest = json.loads((folder / "manifest.json").read_text())
        metrics = json.loads((folder / "metrics.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    if manifest.get("status") != "completed":
        return None
    cfg = manifest["config"]
    modules = module_blocks(cfg["world"]["n_robots"], max(1, cfg["topology"]["modules"]))
    msgs = metrics["messages"]
    row = {"status": "completed", "transport": metrics["transport"], "map_accuracy": metrics["map_accuracy"],
           "map_accuracy_union": metrics["map_accuracy_union"], "energy_j": metrics["energy_j"],
           "score": metrics["score"], "messages_sent": msgs["sent"], "messages_delivered": msgs["delivered"],
           "messages_dropped": msgs["dropped"], "bytes_sent": msgs["bytes_sent"],
           "alive": len(metrics["alive"]), "ledger_ok": metrics["ledger_ok"], "ticks": metrics["tick"],
           "wall_time_s": metrics["wall_time_s"]}
    trajectory = folder / "trajectory.csv"
    if trajectory.is_file():
        row.update(run_behaviour(trajectory, modules, metrics["alive"]))
    return row


def results_row(plan: RunPlan, experiment: str, mode: str, figures: dict) -> dict:
    return {"experiment": experiment, "mode": mode, **plan.factors(), **figures}


def write_table(path: Path, rows: list[dict]) -> None:
    """CSV with every factor and metric column, written to a temporary file and renamed (a reader never sees
    half a table)."""
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(v) for k, v in row.items()})
    os.replace(tmp, path)


def _cell(value):
    if isinstance(value, float) and math.isnan(value):
        return ""
    return value
