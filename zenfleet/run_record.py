"""The run folder: resolved config, manifest, event log and metrics, written so a killed run stays readable."""

from __future__ import annotations

import json
import math
import os
import platform
import secrets
import signal
import socket
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from zenfleet import __version__
from zenfleet.comm.keys import check_run_id
from zenfleet.config import Config, ConfigError, config_to_dict, dumps_toml

MANIFEST = "manifest.json"
EVENTS = "events.jsonl"
METRICS = "metrics.json"
CONFIG = "config.toml"
TRAJECTORY = "trajectory.csv"
TIMELINE = "timeline.csv"
MAPS = "maps.npz"
METRICS_EVERY_TICKS = 50  # partial metrics snapshot period
TRAJECTORY_COLUMNS = ("tick", "robot", "x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps", "action")


def new_run_id(command: str, seed: int) -> str:
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{command}-s{seed}-{secrets.token_hex(2)}"


def run_location(command: str, seed: int, root: str | Path = "runs", run_id: str | None = None,
                 path: str | Path | None = None) -> tuple[str, Path]:
    """(run id, folder) from --run-id, --out and --runs-dir, writing nothing: the id is --run-id, else the
    last part of --out, else a new one; ConfigError naming the flag if it is not a valid run id."""
    if run_id is not None:
        key = "--run-id"
    elif path is not None:
        key, run_id = "--out", Path(path).name
    else:
        key, run_id = "--run-id", new_run_id(command, seed)
    try:
        check_run_id(run_id)
    except ValueError as exc:
        raise ConfigError(key, str(exc)) from None
    return run_id, Path(path) if path is not None else Path(root) / run_id


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON via a temporary file and rename, so readers never see a half-written file."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=_jsonable) + "\n")
    os.replace(tmp, path)


class RunFiles:
    """Appending writers for an existing run folder: events.jsonl (one JSON object per line with at least
    `tick` and `kind`, flushed as it happens), trajectory.csv (one row per robot per tick, flushed every
    tick) and metrics.json (replaced atomically). The world server writes these in a fleet run."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._events = open(self.path / EVENTS, "a", buffering=1)  # noqa: SIM115  # line-buffered, closed in close
        self._trajectory = None
        self._timeline = None
        self.n_events = 0
        self.last_tick = 0

    def event(self, kind: str, tick: int, **fields: Any) -> None:
        self.last_tick = max(self.last_tick, int(tick))
        record = {"kind": kind, "tick": int(tick), "wall_time": _now(), **fields}
        self._events.write(json.dumps(record, sort_keys=True, default=_jsonable) + "\n")
        self.n_events += 1

    def trajectory(self, tick: int, poses, velocities, actions) -> None:
        """One row per robot: true pose, velocity and the action it took at this tick."""
        if self._trajectory is None:
            self._trajectory = open(self.path / TRAJECTORY, "w")  # noqa: SIM115  # closed in close
            self._trajectory.write(",".join(TRAJECTORY_COLUMNS) + "\n")
        # Python floats, not numpy scalars: formatting them is several times cheaper (every tick, every robot)
        rows = [f"{tick},{i},{p[0]:.5f},{p[1]:.5f},{p[2]:.5f},{v[0]:.5f},{v[1]:.5f},{v[2]:.5f},{int(a)}"
                for i, (p, v, a) in enumerate(zip(np.asarray(poses).tolist(), np.asarray(velocities).tolist(),
                                                  np.asarray(actions).tolist(), strict=True))]
        self._trajectory.write("\n".join(rows) + "\n")
        self._trajectory.flush()

    def write_metrics(self, metrics: dict[str, Any]) -> None:
        write_json_atomic(self.path / METRICS, metrics)

    def timeline(self, row: dict[str, Any]) -> None:
        """A row of timeline.csv (metrics over time, every fleet.report_every_ticks), flushed."""
        if self._timeline is None:
            self._timeline = open(self.path / TIMELINE, "w")  # noqa: SIM115  # closed in close
            self._timeline.write(",".join(row) + "\n")
        self._timeline.write(",".join(str(v) for v in row.values()) + "\n")
        self._timeline.flush()

    def save_maps(self, logodds, ground_truth, grid, alive) -> None:
        """maps.npz: every robot's final log-odds map, the ground truth and the grid."""
        import numpy as np

        tmp = self.path / f".{MAPS}.tmp"
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, logodds=logodds, ground_truth=ground_truth, alive=alive,
                                grid=np.array([grid.cell_m, grid.x0_m, grid.y0_m, grid.nx, grid.ny]))
        os.replace(tmp, self.path / MAPS)

    @property
    def closed(self) -> bool:
        return self._events.closed

    def close(self) -> None:
        self._events.close()
        for fh in (self._trajectory, self._timeline):
            if fh is not None:
                fh.close()


class RunRecord(RunFiles):
    """The run folder contract (docs/run-folders.md), written so that a killed run stays readable.

    Created before anything runs, with config.toml and manifest.json (run_id, resolved config, seed,
    versions, status "running"), then the RunFiles; `finish` stamps the final status. A SIGKILLed run thus
    leaves a manifest saying "running", every event and trajectory row up to the kill, and the last
    metrics."""

    def __init__(self, command: str, cfg: Config, argv: list[str], root: str | Path = "runs",
                 run_id: str | None = None, path: str | Path | None = None, extra: dict | None = None):
        run_id, path = run_location(command, cfg.seed, root, run_id, path)
        path.mkdir(parents=True, exist_ok=True)
        if any(path.iterdir()):
            raise FileExistsError(f"run folder {path} is not empty")
        self.run_id = run_id
        (path / CONFIG).write_text(dumps_toml(config_to_dict(cfg)))
        self.manifest: dict[str, Any] = {
            "run_id": run_id, "command": command, "argv": argv, "seed": cfg.seed, "status": "running",
            "started_at": _now(), "config": config_to_dict(cfg), "host": socket.gethostname(), "pid": os.getpid(),
            "versions": {"zenfleet": __version__, "python": platform.python_version(), **_package_versions()},
            **(extra or {}),
        }
        write_json_atomic(path / MANIFEST, self.manifest)
        super().__init__(path)

    @classmethod
    def reopen(cls, path: str | Path, argv: list[str]) -> RunRecord:
        """An existing run folder taken up again (a resumed training run): status back to "running", the
        resumption noted in the manifest, events appended."""
        self = cls.__new__(cls)
        path = Path(path)
        self.manifest = json.loads((path / MANIFEST).read_text())
        self.run_id = self.manifest["run_id"]
        resumed = [*self.manifest.get("resumed", []), {"at": _now(), "argv": argv, "pid": os.getpid()}]
        self.manifest.update(status="running", resumed=resumed)
        self.manifest.pop("finished_at", None)
        RunFiles.__init__(self, path)
        write_json_atomic(path / MANIFEST, self.manifest)
        return self

    def update_manifest(self, **fields: Any) -> None:
        self.manifest.update(fields)
        write_json_atomic(self.path / MANIFEST, self.manifest)

    def finish(self, status: str, **extra: Any) -> None:
        if self.closed:
            return
        self.event("run_finished", self.last_tick, status=status)
        self.close()
        self.update_manifest(status=status, finished_at=_now(), **extra)

    def __enter__(self) -> RunRecord:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finish("completed")
        elif issubclass(exc_type, KeyboardInterrupt):
            self.finish("interrupted")
        else:
            self.finish("failed", error=f"{exc_type.__name__}: {exc}")


def mark_manifest(path: str | Path, **fields: Any) -> None:
    """Stamp fields into an existing run folder's manifest (a child process saying what happened when the
    launcher that owns the manifest is gone)."""
    manifest_path = Path(path) / MANIFEST
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError):
        return
    manifest.update(fields, finished_at=_now())
    write_json_atomic(manifest_path, manifest)


def cpu_flags() -> list[str]:
    """The CPU's feature flags (bit-identical physics holds within one CPU class)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return sorted(line.split(":", 1)[1].split())
    except OSError:
        pass
    return []


def interrupt_on_sigterm() -> None:
    """Turn SIGTERM into KeyboardInterrupt in the main thread, so `finally` blocks and RunRecord close out."""

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, handler)


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def _package_versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for name in ("numpy", "mujoco", "eclipse-zenoh", "torch", "rerun-sdk", "msgpack", "networkx"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def _jsonable(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if hasattr(obj, "item"):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def strict_json(obj: Any) -> Any:
    """Plain JSON data with NaN and infinities as null (strict readers reject them), numpy scalars unwrapped."""
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict_json(v) for v in obj]
    return obj
