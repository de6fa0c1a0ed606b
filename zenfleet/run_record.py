"""The run folder: resolved config, manifest, event log and metrics, written so a killed run stays readable."""

from __future__ import annotations

import json
import os
import platform
import secrets
import signal
import socket
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from zenfleet import __version__
from zenfleet.config import Config, config_to_dict, dumps_toml

MANIFEST = "manifest.json"
EVENTS = "events.jsonl"
METRICS = "metrics.json"
CONFIG = "config.toml"


def new_run_id(command: str, seed: int) -> str:
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{command}-s{seed}-{secrets.token_hex(2)}"


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON via a temporary file and rename, so readers never see a half-written file."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=_jsonable) + "\n")
    os.replace(tmp, path)


class RunRecord:
    """Creates `root/run_id/` with config.toml and a manifest (status "running") before anything runs.

    Events are appended and flushed one line at a time; metrics are replaced atomically whenever written;
    `finish` stamps the final status. A SIGKILLed run thus leaves a manifest saying "running", every event
    up to the kill, and the last metrics snapshot."""

    def __init__(self, root: str | Path, command: str, cfg: Config, argv: list[str], run_id: str | None = None):
        self.run_id = run_id or new_run_id(command, cfg.seed)
        self.path = Path(root) / self.run_id
        self.path.mkdir(parents=True, exist_ok=False)
        (self.path / CONFIG).write_text(dumps_toml(config_to_dict(cfg)))
        self.manifest: dict[str, Any] = {
            "run_id": self.run_id, "command": command, "argv": argv, "seed": cfg.seed, "status": "running",
            "started_at": _now(), "zenfleet_version": __version__, "python": platform.python_version(),
            "host": socket.gethostname(), "pid": os.getpid(), "packages": _package_versions(),
        }
        write_json_atomic(self.path / MANIFEST, self.manifest)
        self._events = open(self.path / EVENTS, "a", buffering=1)  # noqa: SIM115  # line-buffered, closed in finish
        self.n_events = 0

    def event(self, kind: str, **fields: Any) -> None:
        record = {"kind": kind, "wall_time": _now(), **fields}
        self._events.write(json.dumps(record, sort_keys=True, default=_jsonable) + "\n")
        self.n_events += 1

    def write_metrics(self, metrics: dict[str, Any]) -> None:
        write_json_atomic(self.path / METRICS, metrics)

    def finish(self, status: str, **extra: Any) -> None:
        if self._events.closed:
            return
        self.event("run_finished", status=status)
        self._events.close()
        self.manifest.update(status=status, finished_at=_now(), **extra)
        write_json_atomic(self.path / MANIFEST, self.manifest)

    def __enter__(self) -> RunRecord:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finish("completed")
        elif issubclass(exc_type, KeyboardInterrupt):
            self.finish("interrupted")
        else:
            self.finish("failed", error=f"{exc_type.__name__}: {exc}")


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

