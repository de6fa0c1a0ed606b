"""Helpers of the fleet tests: `zenfleet` as a subprocess, a background launch always torn down, waits on
the run folder (readiness, never sleeps)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.conftest import REPO, run_zenfleet

zenfleet = run_zenfleet  # the fleet tests' name for it



def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not reaped) is not alive
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def wait_for(predicate, timeout_s: float, what, proc: subprocess.Popen | None = None) -> None:
    """Until predicate(); `what` says what for (a string, or a function giving one at the failure)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the process exited ({proc.returncode}) while waiting for "
                                 f"{what() if callable(what) else what}")
        assert time.monotonic() < deadline, f"timed out waiting for {what() if callable(what) else what}"
        time.sleep(0.05)


def started(run: Path) -> bool:
    try:
        return any(json.loads(line)["kind"] == "fleet_started" for line in (run / "events.jsonl").open())
    except (OSError, ValueError):
        return False


def tick(run: Path) -> int:
    try:
        return json.loads((run / "metrics.json").read_text()).get("tick", 0)
    except (OSError, ValueError):
        return 0


class Launch:
    """`zenfleet run` in the background, in its own process group, always torn down."""

    def __init__(self, run: Path, *args: str):
        self.run = run
        self.proc = subprocess.Popen([sys.executable, "-m", "zenfleet", "run", "--out", str(run), "--quiet", *args],
                                     cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)

    def manifest(self) -> dict:
        return json.loads((self.run / "manifest.json").read_text())

    def wait_started(self, timeout_s: float = 60) -> dict:
        wait_for(lambda: started(self.run), timeout_s, "the fleet to start", self.proc)
        return self.manifest()["processes"]

    def __enter__(self) -> Launch:
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.communicate(timeout=30)
        for pid in self.pids():
            if alive(pid):
                os.killpg(pid, signal.SIGKILL)

    def pids(self) -> list[int]:
        """Every process this run started (respawns included)."""
        try:
            manifest = self.manifest()
        except (OSError, ValueError):
            return []
        return sorted({*manifest.get("processes", {}).values(), *(p["pid"] for p in manifest.get("all_processes", []))})


# A run that is still going when the test acts on it: random actions deliver no boxes, so the episode cannot
# end early (the baseline delivers all four with 3 robots by ~tick 1550, ~13 s here, less than a loaded
# machine may take to reach the kill).
LONG_RUN = ("--seconds", "2000", "--set", "world.n_robots=3", "--set", 'policy.kind="random"')


def finish(launch: Launch) -> tuple[int, dict]:
    code = launch.proc.wait(90)
    return code, launch.manifest()




def events(run: Path) -> list[dict]:
    try:
        return [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines() if line.strip()]
    except OSError:
        return []


def netns_problem(euid: int, ip: str | None, probe) -> str | None:
    """Why network namespaces (the multi-host tests' hosts) cannot be made here, or None: they need root,
    iproute2, and a kernel and sandbox that allow `ip netns add` (`probe` tries it, raising on refusal)."""
    if euid != 0:
        return "needs root (network namespaces)"
    if ip is None:
        return "needs iproute2 (`ip netns`)"
    try:
        probe()
    except (subprocess.CalledProcessError, OSError) as exc:
        return f"`ip netns add` is not allowed here: {getattr(exc, 'stderr', None) or exc}"
    return None
