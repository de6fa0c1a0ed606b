"""Where a run's Rerun data goes (`--viz none|save|spawn|connect URL|serve`) and the world-side logging."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from zenfleet.config.errors import ConfigError
from zenfleet.config.schema import Config
from zenfleet.proc import free_port
from zenfleet.viz import rrd
from zenfleet.viz.recorder import RobotRecorder, WorldRecorder

VIEWER_START_S = 30.0  # a cold viewer binary on a busy two-core machine takes a few seconds
LOG = "logs/rerun.log"  # the spawned viewer's or hub's output, in the run folder


class ViewerUnavailable(ConfigError):
    """The viewer a run asked for cannot be reached; the one-line message names the --viz mode and a way out.
    A ConfigError, so every command that checks its config first (VizPlan.check) reports it the same way."""

    def __init__(self, message: str):
        ValueError.__init__(self, message)
        self.key, self.message = "--viz", message


def viewer_problem(mode: str, url: str | None) -> str | None:
    """Why the viewer of `--viz MODE [URL]` cannot be reached from here, as a one-line message naming --viz
    (None: it can, as far as can be told before starting it)."""
    if mode in ("spawn", "serve"):
        try:
            rrd.rerun_binary()
        except FileNotFoundError as exc:
            return f"--viz {mode}: {exc}; use --viz save"
    if mode == "spawn" and (why := rrd.display_missing()):
        return (f"--viz spawn: {why} for the Rerun viewer window; use --viz save (then `zenfleet view RUN` where "
                "there is a display, or `zenfleet view RUN --web`), or --viz serve for the web viewer")
    if mode == "connect" and (why := rrd.unreachable(url or "")):
        return f"--viz connect: {why}; start a viewer there first (`rerun`), or use --viz spawn or --viz save"
    return None


class VizPlan:
    """A run's viz target. `save`: every process writes viz/<process>.rrd and `finish` merges them into
    recording.rrd (a single process writes recording.rrd itself); `spawn` starts a native viewer, `serve`
    a gRPC hub with the web viewer (both on 127.0.0.1), `connect` uses the given URL: processes stream to it.
    A viewer that cannot start is an error before the run (`check`, `start`); one that goes away during the
    run costs frames, never ticks, and `finish` says so (`lost`)."""

    def __init__(self, cfg: Config, run_dir: Path, single_process: bool = False):
        self.mode = cfg.viz.mode
        self.run_dir = Path(run_dir)
        self.single = single_process
        self.url = cfg.viz.url or None
        self.proc = None
        self.started = False
        self.lost: str | None = None  # after finish: why the viewer stopped taking frames during the run

    @property
    def enabled(self) -> bool:
        return self.mode != "none"

    @staticmethod
    def check(cfg: Config) -> None:
        """Before anything of the run exists (the config is enough): ViewerUnavailable where `--viz spawn` has no
        display or no viewer binary, or nothing listens at the URL of `--viz connect`."""
        if why := viewer_problem(cfg.viz.mode, cfg.viz.url):
            raise ViewerUnavailable(why)

    def start(self) -> None:
        """Start the viewer or hub the mode asks for and wait until it listens; ViewerUnavailable if it cannot."""
        if why := viewer_problem(self.mode, self.url):
            raise ViewerUnavailable(why)
        self.started = self.mode not in ("spawn", "serve")
        if self.started:
            return
        port, web, log = free_port(), free_port() if self.mode == "serve" else 0, self.run_dir / LOG
        self.proc = rrd.start_viewer(port, log) if self.mode == "spawn" else rrd.start_web_hub(port, web, log)
        why = rrd.wait_listening(self.proc, port, VIEWER_START_S)
        if why is not None:
            rrd.stop(self.proc)
            detail = rrd.last_words(log)
            raise ViewerUnavailable(f"--viz {self.mode}: the Rerun {self._what()} could not start: {why}"
                                    f"{': ' + detail if detail else ''}; use --viz save")
        self.url, self.started = rrd.grpc_url(port), True
        if self.mode == "serve":
            print(f"zenfleet: Rerun web viewer at http://127.0.0.1:{web}/?url={self.url}", file=sys.stderr)

    def _what(self) -> str:
        return "viewer" if self.mode == "spawn" else "hub"

    def target(self, process: str) -> dict:
        """Keyword arguments for a Recorder of `process` (e.g. "world", "robot_03")."""
        if self.mode == "save":
            path = self.run_dir / (rrd.RECORDING if self.single else f"{rrd.PARTS}/{process}.rrd")
            return {"save_path": path}
        return {"url": self.url}

    def cli_args(self, process: str) -> list[str]:
        """The flags that hand a child process its target."""
        if not self.enabled:
            return []
        t = self.target(process)
        return ["--viz-save", str(t["save_path"])] if "save_path" in t else ["--viz-url", t["url"]]

    def finish(self) -> Path | None:
        """After the run: one recording.rrd from the parts (save mode). Viewers and hubs are left running for
        the user to look at; one that went away during the run is reported (printed, and kept in `lost`)."""
        if self.started and self.mode in ("spawn", "serve", "connect"):
            self._report_lost()
        if self.mode != "save" or self.single:
            return self.run_dir / rrd.RECORDING if self.mode == "save" else None
        parts = sorted((self.run_dir / rrd.PARTS).glob("*.rrd"))
        out = self.run_dir / rrd.RECORDING
        rrd.merge(parts, out)
        for part in parts:
            part.unlink()
        (self.run_dir / rrd.PARTS).rmdir()
        return out

    def _report_lost(self) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            self.lost = f"the Rerun {self._what()} exited (exit {self.proc.returncode})"
        elif self.proc is None and self.url and rrd.unreachable(self.url):
            self.lost = f"the Rerun viewer at {self.url} went away"
        if self.lost:
            print(f"zenfleet: --viz {self.mode}: {self.lost} during the run: the frames after that were dropped "
                  "(the run went on without it)", file=sys.stderr)


class WorldViz:
    """The world-side logging of a run, fed plain arrays by the world server or the twin runner."""

    def __init__(self, cfg: Config, run_id: str, target: dict, ground_truth: np.ndarray, grid):
        self.cfg = cfg
        batch = 25 if "save_path" in target else 5  # a live viewer should not wait long
        self.rec = WorldRecorder(run_id, cfg.world, batch_ticks=batch, lidar_stride=cfg.viz.lidar_stride, **target)
        self.grid = grid
        self.rec.at(0, 0.0)
        self.rec.arena(ground_truth, grid.shape, grid.cell_m, grid.x0_m)

    def tick(self, tick: int, poses, box_poses, delivered, alive, lidar=None, edges=None) -> None:
        every = self.cfg.viz.lidar_every_ticks
        scan = lidar if lidar is not None and every and tick % every == 0 else None
        self.rec.tick(tick, tick * self.cfg.world.ctrl_dt_s, poses, box_poses, delivered, alive, scan, edges)

    def events(self, tick: int, events: list[dict], poses) -> None:
        """Task events as text; faults as warnings with a marker at the robot concerned."""
        self.rec.at(tick, tick * self.cfg.world.ctrl_dt_s)
        for e in events:
            kind = e.get("kind", "")
            robot = e.get("robot")
            details = [f"{k}={v}" for k, v in e.items() if k not in ("kind", "tick", "wall_time", "t_mono", "time_s")
                       and not (hasattr(v, "__len__") and not isinstance(v, str) and len(v) > 12)]
            text = " ".join([kind, *details])
            if kind.startswith("box_") or kind in ("episode_started", "fleet_started"):
                self.rec.event(text)
            else:
                position = tuple(poses[robot, :2]) if isinstance(robot, int) and robot < len(poses) else None
                self.rec.fault(text, position)

    def metrics(self, row: dict) -> None:
        self.rec.at(row["tick"], row["sim_time_s"])
        self.rec.scalars({k: float(row[k]) for k in ("transport", "map_accuracy", "map_accuracy_union", "energy_j",
                                                     "score", "messages_delivered", "messages_dropped")})

    def robot_map(self, robot: int, classes: np.ndarray) -> None:
        """Twin only (one process): what robot processes log themselves in a fleet run."""
        self.rec.robot_map(robot, classes, self.grid.shape)

    def close(self) -> None:
        self.rec.close()


__all__ = ["RobotRecorder", "ViewerUnavailable", "VizPlan", "WorldViz"]
