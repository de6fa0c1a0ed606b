"""PNG figures of a finished run, from its folder: trajectories, final maps, metrics over time (matplotlib)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from zenfleet.config import load_config
from zenfleet.config.schema import PALETTE
from zenfleet.run_record import CONFIG, MAPS, TIMELINE, TRAJECTORY

FIGURES = "figures"


def write_figures(run_dir: str | Path) -> list[Path]:
    """figures/trajectories.png, figures/maps.png, figures/metrics.png (each only if its data exists)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    cfg = load_config(run_dir / CONFIG)
    out_dir = run_dir / FIGURES
    out_dir.mkdir(exist_ok=True)
    written = []
    if (run_dir / TRAJECTORY).is_file():
        written.append(_trajectories(plt, cfg, run_dir / TRAJECTORY, out_dir / "trajectories.png"))
    if (run_dir / MAPS).is_file():
        written.append(_maps(plt, run_dir / MAPS, out_dir / "maps.png"))
    if (run_dir / TIMELINE).is_file():
        written.append(_metrics(plt, run_dir / TIMELINE, out_dir / "metrics.png"))
    plt.close("all")
    return written


def _arena(ax, cfg) -> None:
    w = cfg.world
    half = w.arena.size_m / 2
    ax.add_patch(_rect(-half, -half, 2 * half, 2 * half, fill=False, lw=2, ec="0.3"))
    for ob in w.obstacles:
        import matplotlib.patches as mp

        ax.add_patch(mp.Circle((ob.x_m, ob.y_m), ob.radius_m, color="0.35"))
    for z in w.goal_zones:
        ax.add_patch(_rect(z.x_m - z.width_m / 2, z.y_m - z.height_m / 2, z.width_m, z.height_m,
                           color=PALETTE[z.colour], alpha=0.3))
    x0, x1, y0, y1 = w.start_zone.bounds
    ax.add_patch(_rect(x0, y0, x1 - x0, y1 - y0, fill=False, ls="--", ec="0.5"))
    ax.set_xlim(-half - 0.3, half + 0.3)
    ax.set_ylim(-half - 0.3, half + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _rect(x, y, w, h, **kw):
    import matplotlib.patches as mp

    return mp.Rectangle((x, y), w, h, **kw)


def _trajectories(plt, cfg, path: Path, out: Path) -> Path:
    rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    fig, ax = plt.subplots(figsize=(7, 7))
    _arena(ax, cfg)
    cmap = plt.get_cmap("tab10")
    for i in np.unique(rows[:, 1]).astype(int):
        r = rows[rows[:, 1] == i]
        ax.plot(r[:, 2], r[:, 3], lw=0.8, color=cmap(i % 10), label=f"robot {i}")
        ax.plot(r[0, 2], r[0, 3], "o", ms=3, color=cmap(i % 10))
        ax.plot(r[-1, 2], r[-1, 3], "s", ms=4, color=cmap(i % 10))
    ax.set_title(f"trajectories ({int(rows[:, 0].max()) + 1} ticks; o start, square end)")
    ax.legend(fontsize=7, loc="upper center", ncol=5, bbox_to_anchor=(0.5, -0.08))
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return out


def _maps(plt, path: Path, out: Path) -> Path:
    with np.load(path) as z:
        logodds, gt, alive, grid = z["logodds"], z["ground_truth"], z["alive"], z["grid"]
    nx, ny = int(grid[3]), int(grid[4])
    extent = (grid[1], grid[1] + grid[0] * nx, grid[2], grid[2] + grid[0] * ny)
    n = len(logodds)
    cols = min(6, n + 1)
    rows = int(np.ceil((n + 1) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.4 * cols, 2.5 * rows), squeeze=False)
    panels = [("ground truth", np.where(gt, 1.0, -1.0).reshape(ny, nx))]
    panels += [(f"robot {i}{'' if alive[i] else ' (gone)'}", np.tanh(logodds[i].reshape(ny, nx) / 2))
               for i in range(n)]
    for ax, (title, img) in zip(axes.ravel(), panels, strict=False):
        ax.imshow(-img, origin="lower", cmap="gray", vmin=-1, vmax=1, extent=extent)
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    fig.suptitle("final occupancy maps (white free, black occupied, grey unknown)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return out


def _metrics(plt, path: Path, out: Path) -> Path:
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["sim_time_s"]) for r in rows])

    def col(name):
        return np.array([float(r[name]) for r in rows])

    fig, axes = plt.subplots(2, 2, figsize=(9, 6))
    axes[0, 0].plot(t, col("transport"), drawstyle="steps-post")
    axes[0, 0].set_ylabel("boxes delivered")
    axes[0, 1].plot(t, col("map_accuracy"), label="fleet mean")
    axes[0, 1].plot(t, col("map_accuracy_union"), label="union map")
    axes[0, 1].set_ylabel("map accuracy (%)")
    axes[0, 1].legend(fontsize=8)
    axes[1, 0].plot(t, col("energy_j"))
    axes[1, 0].set_ylabel("energy (J)")
    axes[1, 1].plot(t, col("messages_delivered"), label="delivered")
    axes[1, 1].plot(t, col("messages_dropped"), label="dropped")
    axes[1, 1].set_ylabel("messages (cumulative)")
    axes[1, 1].legend(fontsize=8)
    for ax in axes.ravel():
        ax.set_xlabel("sim time (s)")
        ax.grid(alpha=0.3)
    fig.suptitle("metrics over time")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return out
