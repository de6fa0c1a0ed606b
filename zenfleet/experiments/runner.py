"""Runs a grid's planned runs as `zenfleet run|sim` processes, several at once, skipping completed ones."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

import pandas as pd

from zenfleet.analysis.robustness import normalise
from zenfleet.config import config_to_dict, dumps_toml
from zenfleet.experiments.grid_run import GRID_RUN, STOP_GRACE_S, RunOutcome, start_run, write_grid_run
from zenfleet.experiments.spec import MAX_JOBS, GridConfig, RunPlan
from zenfleet.experiments.table import read_run, results_row, write_table
from zenfleet.proc import stop_groups
from zenfleet.run_record import write_json_atomic

RESULTS = "results.csv"
WAKE_S = 0.5  # the grid's main thread wakes this often, so that a signal's handler runs (see _as_completed)


class LocalRuns:
    """Each run as a child process of this one, in its own process group."""

    def __init__(self):
        self._procs: set[subprocess.Popen] = set()
        self._lock = threading.Lock()

    def run(self, name: str, argv: list[str], cpus: float) -> RunOutcome:
        proc = start_run(argv, subprocess.PIPE, subprocess.PIPE)
        with self._lock:
            self._procs.add(proc)
        try:
            _, stderr = proc.communicate()
        finally:
            with self._lock:
                self._procs.discard(proc)
        return RunOutcome(proc.returncode, stderr or "", "", False)

    def stop_all(self) -> None:
        with self._lock:
            procs = list(self._procs)
        stop_groups(procs, STOP_GRACE_S)


class GridConflict(RuntimeError):
    """The grid folder holds completed runs of another grid (other arguments under the same names)."""


class GridRunner:
    """One grid folder: grid.toml (the resolved grid), runs/<run>/ (each run's folder), results.csv (a row
    per run, rewritten after every run), normalisation.json and grid.json (progress and status)."""

    def __init__(self, grid: GridConfig, plans: list[RunPlan], out: Path, jobs: int = 0, progress: bool = True,
                 runs: LocalRuns | None = None, cpus: dict[str, float] | None = None, where: str = ""):
        """`runs` runs one run (default: a local process); `cpus` the CPUs each run asks for (by name), `where`
        says where they run (progress lines); with a cluster, `jobs` 0 means every run submitted at once."""
        self.grid, self.plans, self.out = grid, plans, Path(out)
        self.runs = runs or LocalRuns()
        self.cpus = cpus or {}
        self.where = where
        local = isinstance(self.runs, LocalRuns)
        self.jobs = max(1, jobs or grid.jobs or (os.cpu_count() if local else min(len(plans), MAX_JOBS)) or 1)
        self.progress = progress
        self.rows: dict[str, dict] = {}
        self._stopping = False

    def argv(self, plan: RunPlan) -> list[str]:
        command = "run" if self.grid.mode == "fleet" else "sim"
        args = [command, "--out", str(self.out / "runs" / plan.name), "--seed", str(plan.seed),
                "--topology", plan.topology, "--hidden", str(plan.hidden), "--policy", plan.policy,
                "--seconds", repr(self.grid.seconds), "--json", "--no-figures"]
        if self.grid.config:
            args += ["--config", self.grid.config]
        for override in plan.overrides:
            args += ["--set", override]
        return args + (["--quiet"] if command == "run" else [])

    def run(self) -> dict:
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "runs").mkdir(exist_ok=True)
        (self.out / "grid.toml").write_text(dumps_toml({"grid": config_to_dict(self.grid)}))
        todo, foreign = [], []
        for plan in self.plans:
            folder = self.out / "runs" / plan.name
            figures = read_run(folder)
            if figures is not None and self._same_argv(folder, plan):
                self.rows[plan.name] = results_row(plan, self.grid.name, self.grid.mode, figures)
            elif figures is not None:
                foreign.append(plan.name)
            else:  # unfinished: start it again
                shutil.rmtree(folder, ignore_errors=True)
                todo.append(plan)
        if foreign:  # a completed run is never thrown away: it may be hours of work
            raise GridConflict(f"{len(foreign)} completed runs in {self.out / 'runs'} were made with other "
                               f"arguments ({', '.join(foreign[:3])}{' ...' if len(foreign) > 3 else ''}): use "
                               "another --out, or delete them to rerun")
        skipped, started = len(self.plans) - len(todo), time.monotonic()
        self._status("running", skipped=skipped)
        at_once = f"{self.jobs} at once" if not self.where else f"on {self.where}, {self.jobs} submitted at once"
        self._say(f"grid {self.grid.name}: {len(self.plans)} runs ({skipped} done already), {self.grid.mode} mode, "
                  f"{at_once}")
        failed, done = [], 0
        previous = signal.signal(signal.SIGTERM, self._on_sigterm) if _main_thread() else None
        pool = ThreadPoolExecutor(self.jobs)
        try:
            futures = {pool.submit(self._run_one, plan): plan for plan in todo}
            for future in _as_completed(futures):
                plan = futures[future]
                ok, figures, node = future.result()
                done += 1
                if not ok:
                    failed.append(plan.name)
                self.rows[plan.name] = results_row(plan, self.grid.name, self.grid.mode, figures)
                self._write()
                elapsed = time.monotonic() - started
                eta = elapsed / done * (len(todo) - done)
                result = f"score {figures['score']:.1f}" if ok else figures["status"]
                result += f" on {node}" if node else ""
                self._say(f"[{skipped + done}/{len(self.plans)}] {plan.name}: {result}; "
                          f"{elapsed / done:.1f} s/run, ETA {_hms(eta)}")
        except KeyboardInterrupt:
            # Stop the running processes first: leaving the pool waits for its threads, and they for them.
            self._stop_all()
            pool.shutdown(wait=True, cancel_futures=True)
            self._write()
            self._status("interrupted", skipped=skipped, failed=failed)
            raise
        finally:
            pool.shutdown(wait=True)
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
        self._write()
        status = "completed" if not failed else "failed"
        summary = self._status(status, skipped=skipped, failed=failed, wall_s=round(time.monotonic() - started, 1),
                               ran=len(todo))
        return summary

    # --- one run --------------------------------------------------------------------------------------

    def _run_one(self, plan: RunPlan) -> tuple[bool, dict, str]:
        """(completed, the run's figures or its failure, the node it ran on: "" for this machine)."""
        folder = self.out / "runs" / plan.name
        if self._stopping:
            return False, {"status": "interrupted"}, ""
        argv = self.argv(plan)
        outcome = self.runs.run(plan.name, argv, self.cpus.get(plan.name, 1.0))
        if not (folder / GRID_RUN).is_file():  # a cluster node writes it before the folder is final
            write_grid_run(folder, argv, outcome.node, outcome.copied)
        figures = read_run(folder)
        if outcome.returncode == 0 and figures is not None:
            return True, figures, outcome.node
        (folder / "grid_stderr.txt").write_text(outcome.stderr)
        lines = outcome.stderr.strip().splitlines()
        return False, {"status": "interrupted" if self._stopping else "failed", "returncode": outcome.returncode,
                       "error": lines[-1] if lines else ""}, outcome.node

    def _same_argv(self, folder: Path, plan: RunPlan) -> bool:
        """The run was made by this plan: the arguments the grid gave it (grid_run.json; in folders of older
        grids, the run's own argv) match, the run folder compared as a resolved path."""
        def canonical(argv: list[str]) -> list[str]:
            out = list(argv)
            if "--out" in out:
                k = out.index("--out") + 1
                out[k] = str(Path(out[k]).resolve())
            return out

        given = folder / GRID_RUN
        source = given if given.is_file() else folder / "manifest.json"
        return canonical(json.loads(source.read_text()).get("argv", [])) == canonical(self.argv(plan))

    def _on_sigterm(self, signum, frame) -> None:
        raise KeyboardInterrupt

    def _stop_all(self) -> None:
        """Ctrl-C or SIGTERM: every run is stopped (its process group gets SIGTERM, and closes as interrupted)."""
        self._stopping = True
        self.runs.stop_all()

    # --- outputs --------------------------------------------------------------------------------------

    def _write(self) -> None:
        rows = [self.rows[p.name] for p in self.plans if p.name in self.rows]
        df = pd.DataFrame(rows)
        completed = df[df["status"] == "completed"] if len(df) else df
        constants = {}
        if len(completed):
            values, constants = normalise(completed)
            for index, value in values.items():
                rows[index]["score_norm"] = float(value)
        write_table(self.out / RESULTS, rows)
        write_json_atomic(self.out / "normalisation.json", {"experiment": self.grid.name, "column": "score",
                                                            "method": "min-max to 0-100 over completed runs",
                                                            **constants})

    def _status(self, status: str, **fields) -> dict:
        summary = {"grid": self.grid.name, "status": status, "runs": len(self.plans),
                   "completed": sum(1 for r in self.rows.values() if r.get("status") == "completed"), **fields,
                   "results": str(self.out / RESULTS)}
        write_json_atomic(self.out / "grid.json", summary)
        return summary

    def _say(self, line: str) -> None:
        if self.progress:
            print(line, file=sys.stderr, flush=True)


def _as_completed(futures: dict) -> Iterator:
    """The futures as they finish (in their order where several finish at once), waking each WAKE_S: a Ctrl-C
    that the kernel hands to another thread (Ray's own, say) only sets Python's flag, and its KeyboardInterrupt
    is raised here when this, the main thread, next runs, which a wait with no timeout could put off for the
    length of a run."""
    order = {future: k for k, future in enumerate(futures)}
    pending = set(futures)
    while pending:
        done, pending = wait(pending, timeout=WAKE_S, return_when=FIRST_COMPLETED)
        yield from sorted(done, key=order.__getitem__)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
