"""Benchmark smoke check: every bench/*.py --quick exits 0 and prints one JSON object with the keys it declares.

Usage: python bench/smoke.py [--timeout 120] [--jobs 2] [--dir bench] [SCRIPT ...]; exits 1 if any script failed.
"""

# A bench script declares its keys in a module-level literal `KEYS = ("key", ...)`, read here without importing
# it, and prints only that JSON object on stdout (progress goes to stderr). A script that declares no keys
# fails too, so a new benchmark cannot skip the check.

from __future__ import annotations

import argparse
import ast
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import IO

HERE = Path(__file__).resolve().parent
GRACE_S = 20.0  # for a fleet launcher to stop its fleet after Ctrl-C
STDERR_TAIL_LINES = 20
# The bench runs under this: SIGINT back to Python's handler, since a shell that starts the checker in the
# background ignores it, the bench would inherit that, and a Ctrl-C from stop() would then do nothing. (Not a
# preexec_fn: those are unsafe where threads start processes, and --jobs does.)
LAUNCH = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
          "sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')")


def declared_keys(script: Path) -> tuple[str, ...] | None:
    """The script's module-level `KEYS` literal (a non-empty tuple or list of strings), None if it has none."""
    for node in ast.parse(script.read_text(), str(script)).body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "KEYS" for t in node.targets):
            try:
                keys = ast.literal_eval(node.value)
            except (ValueError, TypeError):  # not a literal: computed keys cannot be read without running
                return None
            ok = isinstance(keys, tuple | list) and len(keys) > 0 and all(isinstance(k, str) for k in keys)
            return tuple(keys) if ok else None
    return None


def _group(pgid: int) -> list[int]:
    """The processes in process group `pgid` (Linux: from /proc)."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                if os.getpgid(int(entry)) == pgid:
                    pids.append(int(entry))
            except ProcessLookupError:
                pass
    return pids


def _signal(pids: list[int], sig: int) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


def _read(file: IO[str]) -> str:
    file.seek(0)
    return file.read()


def stop(proc: subprocess.Popen) -> None:
    """Stop a bench that ran over its time, and what it started. Ctrl-C goes to its children first: a fleet
    launcher stops its fleet on Ctrl-C, but a bench interrupted inside subprocess.run kills its launcher 0.25 s
    later, leaving the fleet behind. Then the bench itself; whatever is left of its group after that is killed."""
    for targets in ([p for p in _group(proc.pid) if p != proc.pid], [proc.pid]):
        if targets and proc.poll() is None:
            _signal(targets, signal.SIGINT)
            try:
                proc.wait(GRACE_S)
            except subprocess.TimeoutExpired:
                pass
    _signal(_group(proc.pid), signal.SIGKILL)


def check(script: Path, timeout_s: float) -> str | None:
    """Run `script --quick`; None if it passed, else what went wrong (one line; the stderr tail of a bench that
    failed or ran over its time goes to stderr first)."""
    try:
        keys = declared_keys(script)
    except SyntaxError as exc:
        return f"does not parse ({exc})"
    if keys is None:
        return "declares no KEYS (a module-level tuple of the JSON keys it prints)"
    # Its own process group, so that a timeout can stop the bench and everything it started; output to files,
    # not pipes, which a process left behind would hold open.
    with tempfile.TemporaryFile("w+") as out_f, tempfile.TemporaryFile("w+") as err_f:
        proc = subprocess.Popen([sys.executable, "-c", LAUNCH, str(script), "--quick"], cwd=script.parent.parent,
                                stdout=out_f, stderr=err_f, start_new_session=True)
        try:
            proc.wait(timeout_s)
            problem = None
        except subprocess.TimeoutExpired:
            stop(proc)
            problem = f"timed out after {timeout_s:g} s"
        out, err = _read(out_f), _read(err_f)
    tail = err.strip().splitlines()[-STDERR_TAIL_LINES:]
    if problem is None and proc.returncode != 0:
        problem = f"exited {proc.returncode}" + (f": {tail[-1]}" if tail else "")
    if problem is not None:
        print("\n".join(f"  | {line}" for line in tail), file=sys.stderr)
        return problem
    left = _group(proc.pid)
    if left:
        _signal(left, signal.SIGKILL)
        return f"left {len(left)} process{'es' if len(left) > 1 else ''} of its own running (killed now)"
    try:
        result = json.loads(out)
    except json.JSONDecodeError as exc:
        return f"printed no parseable JSON on stdout ({exc}; stdout starts {out[:80]!r})"
    if not isinstance(result, dict):
        return f"printed JSON that is not an object ({type(result).__name__})"
    missing = [k for k in keys if k not in result]
    if missing:
        return f"JSON lacks key{'s' if len(missing) > 1 else ''} {', '.join(map(repr, missing))}"
    return None


def scripts(bench_dir: Path) -> list[Path]:
    """Every bench script: each *.py in bench_dir but this checker."""
    return [p for p in sorted(bench_dir.glob("*.py")) if p.name != Path(__file__).name]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("names", nargs="*", help="only these scripts (default: all)")
    parser.add_argument("--dir", type=Path, default=HERE, help="the bench folder")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per script")
    parser.add_argument("--jobs", type=int, default=2, help="scripts at once (a quick bench mostly waits on "
                        "processes starting)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, not {args.jobs}")
    todo = scripts(args.dir)
    if args.names:
        todo = [p for p in todo if p.name in args.names or p.stem in args.names]
    if not todo:
        print(f"bench-smoke: no bench scripts in {args.dir} (matching {args.names})", file=sys.stderr)
        return 1

    def timed(script: Path) -> tuple[str | None, float]:
        t0 = time.perf_counter()
        return check(script, args.timeout), time.perf_counter() - t0

    failed = 0
    started = time.perf_counter()
    with ThreadPoolExecutor(args.jobs) as pool:
        futures = {pool.submit(timed, script): script for script in todo}
        for future in as_completed(futures):  # told as each finishes
            script, (problem, wall) = futures[future], future.result()
            if problem is None:
                print(f"bench-smoke: {script.name}: ok ({wall:.1f} s)", flush=True)
            else:
                failed += 1
                print(f"bench-smoke: {script.name}: FAILED: {problem} ({wall:.1f} s)", file=sys.stderr,
                      flush=True)
    print(f"bench-smoke: {len(todo) - failed}/{len(todo)} passed in {time.perf_counter() - started:.1f} s",
          file=sys.stderr if failed else sys.stdout)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
