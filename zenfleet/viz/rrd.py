"""Rerun files and processes: merging per-process recordings, reading them back, viewers and hubs."""

from __future__ import annotations

import importlib.util
import os
import re
import socket
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from urllib.parse import urlsplit

RECORDING = "recording.rrd"
PARTS = "viz"  # per-process recordings of a fleet run, merged into RECORDING at the end
ANSI = re.compile(r"\x1b\[[0-9;]*m")  # rerun colours its log lines even into a file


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


def grpc_address(url: str) -> tuple[str, int]:
    """(host, port) of a Rerun gRPC URL (rerun://, rerun+http://, rerun+https://; path /proxy); ValueError if
    it is not one."""
    parts = urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname or parts.path != "/proxy":
        raise ValueError(f"{url!r} is not a Rerun gRPC URL (like rerun+http://127.0.0.1:9876/proxy)")
    try:
        port = parts.port
    except ValueError as exc:
        raise ValueError(f"{url!r}: {exc}") from None
    return parts.hostname, port or (80 if parts.scheme == "rerun+http" else 443)


def unreachable(url: str, timeout_s: float = 2.0) -> str | None:
    """Why nothing would take a stream sent to `url` (None: something listens there). A TCP probe: rerun's
    own client would instead wait 5 s per process and then drop everything."""
    try:
        host, port = grpc_address(url)
    except ValueError as exc:
        return str(exc)
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        return f"nothing listens at {url} ({exc.strerror or exc})"
    return None


def display_missing(env: Mapping[str, str] | None = None) -> str | None:
    """Why a native viewer window cannot open here (None: it can, as far as the environment tells)."""
    env = os.environ if env is None else env
    if not sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")):
        return None  # macOS and Windows always have a window system
    if any(env.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")):
        return None
    return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"


def start_viewer(port: int, log: Path) -> subprocess.Popen:
    """A native viewer window listening for the run's processes on 127.0.0.1:port (needs a display)."""
    return start_logged([rerun_binary(), "--port", str(port), "--bind", "127.0.0.1", "--expect-data-soon"], log)


def start_web_hub(port: int, web_port: int, log: Path) -> subprocess.Popen:
    """A gRPC hub with the web viewer, bound to 127.0.0.1: the processes connect to port, a browser opens
    http://127.0.0.1:web_port."""
    return start_logged([rerun_binary(), "--serve-web", "--bind", "127.0.0.1", "--port", str(port),
                         "--web-viewer-port", str(web_port)], log)


def start_logged(cmd: list[str], log: Path) -> subprocess.Popen:
    """`cmd` in its own session (stopped by its group), its output appended to `log`."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "ab") as out:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)


def wait_listening(proc: subprocess.Popen, port: int, timeout_s: float) -> str | None:
    """Wait until `proc` accepts connections on 127.0.0.1:port; why not (it exited, or the time ran out)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return None
        except OSError:
            pass
        try:
            code = proc.wait(0.05)  # the pause between probes, cut short if the process ends
            return f"it exited at start (exit {code})"
        except subprocess.TimeoutExpired:
            pass
    return f"it did not listen on 127.0.0.1:{port} within {timeout_s:.0f} s"


def last_words(log: Path) -> str:
    """What a process log says went wrong: its last error or panic line (else its last line), uncoloured."""
    try:
        text = ANSI.sub("", Path(log).read_text(errors="replace"))
    except OSError:
        return ""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errors = [ln for ln in lines if "error" in ln.lower() or "panicked" in ln]
    return (errors or lines or [""])[-1][:300]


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
