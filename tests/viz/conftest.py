"""Helpers of the viz tests: the CLI in a child process, a real Rerun gRPC hub, a small saved recording."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.conftest import REPO, run_zenfleet  # noqa: F401  # REPO: the viz tests' too
from tests.fleet.fleet_helpers import wait_for  # noqa: F401  # the viz tests' too
from zenfleet.proc import free_port
from zenfleet.viz.rrd import grpc_url, rerun_binary, wait_listening

zenfleet = run_zenfleet  # the viz tests' name for it
NO_DISPLAY = ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")


def headless_env(**extra: str) -> dict[str, str]:
    """This environment without a display (whatever the machine has), plus `extra`."""
    return {k: v for k, v in os.environ.items() if k not in NO_DISPLAY} | extra


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the process group `proc` leads (a stopped process dies of it too) and reap it."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(30)


@dataclass
class Hub:
    proc: subprocess.Popen
    url: str


@pytest.fixture
def rerun_hub(tmp_path) -> Iterator[Hub]:
    """A real Rerun gRPC server (the viewer binary, `--serve-grpc`, no window) on 127.0.0.1, listening."""
    port = free_port()
    log = open(tmp_path / "hub.log", "wb")  # noqa: SIM115  # closed below
    proc = subprocess.Popen([rerun_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)],
                            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        why = wait_listening(proc, port, 60)
        assert why is None, f"the Rerun hub: {why}"
        yield Hub(proc, grpc_url(port))
    finally:
        kill_group(proc)
        log.close()


def tiny_recording(path: Path) -> Path:
    """A saved recording of three ticks (what `zenfleet view` needs to get past finding its input)."""
    from zenfleet.viz.recorder import RobotRecorder

    rec = RobotRecorder("tiny", 1, 0, save_path=path)
    for tick in range(3):
        rec.at(tick, tick * 0.2)
        rec.received(tick, tick * 0.2, delivered=1, dropped=0)
    rec.close()
    return path
