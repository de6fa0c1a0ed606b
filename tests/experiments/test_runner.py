"""zenfleet.experiments.runner: the grid's main thread hears a Ctrl-C wherever the kernel delivers it."""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

import pytest

from zenfleet.experiments.grid_run import RunOutcome
from zenfleet.experiments.runner import GridRunner
from zenfleet.experiments.spec import expand, load_grid

SMOKE = Path(__file__).resolve().parents[2] / "configs" / "grids" / "smoke.toml"


class RunsUntilStopped:
    """A grid's runs that last until stop_all (at most a minute): the interrupt, not a run's end, must end the
    grid."""

    def __init__(self):
        self.started, self.stopped = threading.Event(), threading.Event()

    def run(self, name: str, argv: list[str], cpus: float) -> RunOutcome:
        Path(argv[argv.index("--out") + 1]).mkdir(parents=True, exist_ok=True)
        self.started.set()
        self.stopped.wait(60)
        return RunOutcome(None, "stopped", "", False)

    def stop_all(self) -> None:
        self.stopped.set()


def test_a_ctrl_c_delivered_to_another_thread_still_stops_the_grid(tmp_path):
    """A process-wide SIGINT may reach any thread that does not block it (a Ray driver has many). Python then
    only flags it for the main thread, which must wake to raise it, not sleep until a run ends."""
    grid = load_grid(SMOKE)
    runs = RunsUntilStopped()

    def interrupt_from_here():  # a thread other than the main one takes the signal
        assert runs.started.wait(30)
        signal.pthread_kill(threading.get_ident(), signal.SIGINT)

    # Python's own Ctrl-C handler, as in `zenfleet grid` (tests before this one may have left another in place)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        threading.Thread(target=interrupt_from_here, daemon=True).start()
        began = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            GridRunner(grid, expand(grid, SMOKE.parent), tmp_path / "g", jobs=2, progress=False, runs=runs).run()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert time.monotonic() - began < 20, "the interrupt waited for a run to end"
    assert runs.stopped.is_set()
    assert json.loads((tmp_path / "g" / "grid.json").read_text())["status"] == "interrupted"
