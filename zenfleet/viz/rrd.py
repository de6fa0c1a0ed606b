"""Rerun files and processes: merging per-process recordings, reading them back, viewers and hubs."""

from __future__ import annotations

import importlib.util
import os
import subprocess
from pathlib import Path

RECORDING = "recording.rrd"
PARTS = "viz"  # per-process recordings of a fleet run, merged into RECORDING at the end


def rerun_binary() -> str:
    """The real viewer binary shipped in the wheel (the `rerun` console script is a wrapper: killing it
    would orphan the binary)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise FileNotFoundError("rerun-sdk's viewer binary (rerun_cli) is not installed")
    path = Path(spec.origin).parent / "rerun"
    if not path.is_file():
        raise FileNotFoundError(f"no rerun binary at {path}")
    return str(path)


def merge(parts: list[Path], out: Path) -> None:
    """One recording from the per-process files (a part cut short by a kill is taken as far as it goes)."""
    parts = [p for p in parts if p.is_file() and p.stat().st_size > 0]
    if not parts:
        raise FileNotFoundError("no per-process recordings to merge")
    result = subprocess.run([rerun_binary(), "rrd", "merge", "--continue-on-error", *map(str, parts), "-o", str(out)],
                            capture_output=True, text=True, timeout=300)
    if result.returncode != 0 or not out.is_file():
        raise RuntimeError(f"rerun rrd merge failed: {result.stderr.strip()[-500:]}")


def grpc_url(port: int) -> str:
    return f"rerun+http://127.0.0.1:{port}/proxy"


def start_viewer(port: int) -> subprocess.Popen:
    """A native viewer window listening for the run's processes on 127.0.0.1:port (needs a display)."""
    return subprocess.Popen([rerun_binary(), "--port", str(port), "--bind", "127.0.0.1", "--expect-data-soon"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def start_web_hub(port: int, web_port: int) -> subprocess.Popen:
    """A gRPC hub with the web viewer, bound to 127.0.0.1: the processes connect to port, a browser opens
    http://127.0.0.1:web_port."""
    return subprocess.Popen([rerun_binary(), "--serve-web", "--bind", "127.0.0.1", "--port", str(port),
                             "--web-viewer-port", str(web_port)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


def read_recording(path: str | Path):
    """rerun's reader of a saved recording (rerun.chunk.RrdReader)."""
    from rerun.chunk import RrdReader

    return RrdReader(str(path))


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, 15)
            proc.wait(5)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(proc.pid, 9)
            except ProcessLookupError:
                pass
            proc.wait()
