"""Fixtures of the viz tests: no display, a real Rerun gRPC hub, a small saved recording."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import pytest

from zenfleet.proc import free_port
from zenfleet.viz.rrd import grpc_url, rerun_binary, wait_listening


class Headless:
    """No display: the variables that would name one, and this environment without them (the `headless` fixture)."""

    NO_DISPLAY: ClassVar[tuple[str, ...]] = ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")

    @staticmethod
    def env(**extra: str) -> dict[str, str]:
        """This environment without a display (whatever the machine has), plus `extra`."""
        return {k: v for k, v in os.environ.items() if k not in Headless.NO_DISPLAY} | extra


@pytest.fixture(scope="session")
def headless() -> type[Headless]:
    return Headless


@dataclass
class Hub:
    proc: subprocess.Popen
    url: str


@pytest.fixture
def rerun_hub(tmp_path, stop_group) -> Iterator[Hub]:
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
        stop_group(proc)
        log.close()


def _tiny_recording(path: Path) -> Path:
    """A saved recording of three ticks (what `zenfleet view` needs to get past finding its input)."""
    from zenfleet.viz.recorder import RobotRecorder

    rec = RobotRecorder("tiny", 1, 0, save_path=path)
    for tick in range(3):
        rec.at(tick, tick * 0.2)
        rec.received(tick, tick * 0.2, delivered=1, dropped=0)
    rec.close()
    return path


@pytest.fixture(scope="session")
def tiny_recording() -> Callable[[Path], Path]:
    """tiny_recording(path): a saved recording of three ticks at `path`, returned."""
    return _tiny_recording
