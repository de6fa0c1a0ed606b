"""Run metrics (paper 4.8): transport, map accuracy, energy, the composite score and its normalisation.

Map accuracy (SPEC): over every cell of the ground-truth grid (the arena and its wall border), the fraction a
robot's map classifies as the ground truth does (free as free, occupied as occupied; unknown counts as
wrong). The fleet figure averages the active robots; the union figure scores the maps fused by taking, cell
by cell, the most confident robot's value."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zenfleet.config.schema import MappingConfig, ScoreConfig


def truth_classes(ground_truth: np.ndarray) -> np.ndarray:
    """(cells,) int8 classes of the ground-truth grid: +1 occupied, -1 free (never unknown)."""
    occupied = np.ascontiguousarray(ground_truth, dtype=bool).reshape(-1)
    return occupied.view(np.int8) * np.int8(2) - np.int8(1)


def map_accuracy(classes: np.ndarray, ground_truth: np.ndarray) -> np.ndarray:
    """(R,) accuracy in [0, 1] of class maps (R, cells) of +1 occupied / -1 free / 0 unknown."""
    truth = truth_classes(ground_truth)
    agree = np.atleast_2d(classes) == truth
    # row by row: count_nonzero of a whole array is several times faster than with axis=
    counts = np.array([np.count_nonzero(row) for row in agree], dtype=np.int64)
    return counts.reshape(np.shape(classes)[:-1]) / truth.size


def union_classes(logodds: np.ndarray, cfg: MappingConfig) -> np.ndarray:
    """Fused (cells,) classes: per cell the value of the most confident map."""
    pick = np.abs(logodds).argmax(axis=0)
    fused = logodds[pick, np.arange(logodds.shape[1])]
    return (fused > cfg.class_threshold).astype(np.int8) - (fused < -cfg.class_threshold).astype(np.int8)


def composite_score(transport: float, map_accuracy_pct: float, energy_j: float, w: ScoreConfig) -> float:
    """score = transport x w_trans + map x w_map - energy x w_energy (defaults: the paper's 10, 1, 1)."""
    return transport * w.w_trans + map_accuracy_pct * w.w_map - energy_j * w.w_energy


@dataclass(frozen=True)
class Normalisation:
    """Min-max rescaling to 0-100 with the constants of one experiment, stored with its results."""

    score_min: float
    score_max: float

    @classmethod
    def fit(cls, scores) -> Normalisation:
        scores = np.asarray(scores, dtype=float)
        return cls(float(scores.min()), float(scores.max()))

    def apply(self, scores) -> np.ndarray:
        span = self.score_max - self.score_min
        scores = np.asarray(scores, dtype=float)
        if span == 0:
            return np.full_like(scores, 50.0)
        return (scores - self.score_min) / span * 100.0

    def to_dict(self) -> dict:
        return {"score_min": self.score_min, "score_max": self.score_max}


def fleet_metrics(cfg, *, tick: int, seed: int, topology: str, box_colours, delivered: np.ndarray,
                  logodds: np.ndarray, ground_truth: np.ndarray, ledger, rejected: dict, alive: np.ndarray,
                  adjacency: np.ndarray) -> dict:
    """The metrics of one fleet run (metrics.json), computed the same way by the twin and the world server
    from the robots' maps (N, cells) and the message ledger."""
    from zenfleet.topologies import graph_stats

    alive = np.asarray(alive, dtype=bool)
    classes = (logodds > cfg.mapping.class_threshold).astype(np.int8) - (logodds < -cfg.mapping.class_threshold)
    acc = map_accuracy(classes, ground_truth)
    union = map_accuracy(union_classes(logodds[alive], cfg.mapping)[None], ground_truth)[0] if alive.any() else 0.0
    transport = int(np.sum(delivered))
    fleet_pct = float(acc[alive].mean() * 100) if alive.any() else 0.0
    energy_per_robot = ledger.received_by() * cfg.comm.energy_per_message_j
    energy = float(ledger.delivered.sum() * cfg.comm.energy_per_message_j)
    totals = ledger.totals()
    return {
        "tick": int(tick),
        "sim_time_s": float(tick) * cfg.world.ctrl_dt_s,
        "seed": int(seed),
        "topology": topology,
        "transport": transport,
        "delivered_boxes": [c for c, d in zip(box_colours, delivered, strict=True) if d],
        "map_accuracy": fleet_pct,
        "map_accuracy_union": float(union * 100),
        "map_accuracy_per_robot": [round(float(a) * 100, 3) for a in acc],
        "energy_j": energy,
        "energy_j_per_robot": [round(float(e), 4) for e in energy_per_robot],
        "score": composite_score(transport, fleet_pct, energy, cfg.score),
        "score_weights": {"w_trans": cfg.score.w_trans, "w_map": cfg.score.w_map, "w_energy": cfg.score.w_energy},
        "messages": {"sent": totals["sent"], "delivered": totals["delivered"],
                     "dropped": totals["dropped_fault"] + totals["dropped_invalid"],
                     "dropped_fault": totals["dropped_fault"], "dropped_invalid": totals["dropped_invalid"],
                     "lost_in_flight": totals["lost_in_flight"],
                     "bytes_sent": totals["bytes_sent"], "bytes_delivered": totals["bytes_delivered"],
                     "rejected": dict(rejected)},
        "ledger_ok": ledger.check(),
        "alive": [int(i) for i in np.flatnonzero(alive)],
        "graph": {k: v for k, v in graph_stats(adjacency, np.flatnonzero(alive)).items() if k != "degrees"},
    }


TIMELINE_COLUMNS = ("tick", "sim_time_s", "transport", "map_accuracy", "map_accuracy_union", "energy_j", "score",
                    "messages_sent", "messages_delivered", "messages_dropped", "alive")


def timeline_row(cfg, *, tick: int, logodds: np.ndarray, ground_truth: np.ndarray, alive: np.ndarray,
                 delivered: np.ndarray, ledger) -> dict:
    """One row of timeline.csv: the run's metrics at a tick, the same way in the twin and the fleet."""
    alive = np.asarray(alive, dtype=bool)
    th = cfg.mapping.class_threshold
    classes = (logodds > th).astype(np.int8) - (logodds < -th)
    acc = map_accuracy(classes, ground_truth)
    fleet = float(acc[alive].mean() * 100) if alive.any() else 0.0
    union = 0.0
    if alive.any():
        union = float(map_accuracy(union_classes(logodds[alive], cfg.mapping)[None], ground_truth)[0] * 100)
    energy = float(ledger.delivered.sum() * cfg.comm.energy_per_message_j)
    transport = int(np.sum(delivered))
    dropped = int(ledger.dropped_fault.sum() + ledger.dropped_invalid.sum())
    return {"tick": int(tick), "sim_time_s": round(tick * cfg.world.ctrl_dt_s, 6), "transport": transport,
            "map_accuracy": round(fleet, 6), "map_accuracy_union": round(union, 6), "energy_j": round(energy, 6),
            "score": round(composite_score(transport, fleet, energy, cfg.score), 6),
            "messages_sent": int(ledger.sent.sum()), "messages_delivered": int(ledger.delivered.sum()),
            "messages_dropped": dropped, "alive": int(alive.sum())}
