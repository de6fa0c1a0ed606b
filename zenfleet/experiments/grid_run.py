"""One run of a grid as a process: how it is started, what became of it, and what the grid records beside it."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from zenfleet.run_record import write_json_atomic

GRID_RUN = "grid_run.json"  # in each run folder: the arguments the grid gave it, and where it ran
STOP_GRACE_S = 20.0  # a stopped run's process group gets SIGKILL after this


@dataclass(frozen=True)
class RunOutcome:
    """What became of one run."""

    returncode: int | None  # None: it never finished (its node was lost past the retries, or it was cancelled)
    stderr: str
    node: str  # the address of the cluster node it ran on ("": this machine, without a cluster)
    copied: bool  # its folder came back through the cluster (the node does not share the driver's filesystem)


def start_run(argv: list[str], stdout: int | IO, stderr: int | IO,
              preexec_fn: Callable[[], None] | None = None) -> subprocess.Popen:
    """`python -m zenfleet ARGV` in its own process group (stopped as a group), one BLAS thread."""
    return subprocess.Popen([sys.executable, "-m", "zenfleet", *argv], stdout=stdout, stderr=stderr, text=True,
                            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}, start_new_session=True,
                            preexec_fn=preexec_fn)


def write_grid_run(folder: Path, argv: list[str], node: str, copied: bool) -> None:
    """The grid's note in a run folder: the arguments it gave the run (what resumption compares), where it ran."""
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / GRID_RUN, {"argv": argv, "node": node, "copied": copied})
