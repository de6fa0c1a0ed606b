"""Process helpers shared by the fleet's processes: a name `ps` shows, and free loopback ports."""

from __future__ import annotations

import ctypes
import json
import os
import resource
import signal
import socket
import sys

PR_SET_NAME = 15


def name_process(name: str) -> None:
    """Set the kernel's name of this process (what `ps -e`, `top` and `pkill` see; 15 bytes), Linux only.
    The command line keeps its `--id N` too, for `ps -f` (a robot forked by the launcher's fork server writes
    its own over the server's: zenfleet.fleet.forkserver)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None)
        libc.prctl(PR_SET_NAME, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` now (the router binds it a moment later; a clash fails loudly at start)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def memory_mb() -> dict[str, float]:
    """Current and peak resident memory of this process (VmRSS, VmHWM) and its proportional set size (PSS),
    where the kernel reports it. Not getrusage's ru_maxrss: after exec that can still hold the parent's peak."""
    out = {}
    try:
        for line in open("/proc/self/status"):
            if line.startswith(("VmRSS:", "VmHWM:")):
                key, value = line.split(":")
                out[{"VmRSS": "rss_mb", "VmHWM": "peak_rss_mb"}[key]] = round(int(value.split()[0]) / 1024, 1)
    except OSError:
        pass
    try:  # proportional share: pages shared with other processes (numba's, numpy's libraries) count in part
        for line in open("/proc/self/smaps_rollup"):
            if line.startswith("Pss:"):
                out["pss_mb"] = round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return out


def leave_now(code: int) -> None:
    """Exit at once with `code`, standard streams flushed (everything else written already): for a process
    whose last step, closing its Zenoh session, did not finish in time (zenoh_session.close_within)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def report_resources(name: str) -> None:
    """One RESOURCES line on stderr (the process log): CPU seconds and resident memory."""
    use = resource.getrusage(resource.RUSAGE_SELF)
    line = {"process": name, "cpu_user_s": round(use.ru_utime, 3), "cpu_system_s": round(use.ru_stime, 3),
            **memory_mb()}
    print(f"RESOURCES {json.dumps(line)}", file=sys.stderr, flush=True)


PR_SET_PDEATHSIG = 1
SUPERVISOR_ENV = "ZENFLEET_SUPERVISOR_PID"  # set by the launcher for its children (zenfleet.fleet.children)


def _load_prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


# Resolved at import: tie_to_parent also runs between fork and exec (preexec_fn), where loading a library is unsafe.
_PRCTL = _load_prctl()


def tie_to_parent(parent_pid: int, sig: int) -> None:
    """The kernel sends `sig` to this process when `parent_pid`, its parent, dies, by any signal, SIGKILL
    included (PR_SET_PDEATHSIG; Linux only). A parent already gone by the time this runs (the race
    PR_SET_PDEATHSIG leaves open) is the same as one dying now."""
    if _PRCTL is not None:
        _PRCTL(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), sig)


def die_with_supervisor(sig: int) -> int | None:
    """A fleet child's tie to its launcher (tie_to_parent). Returns the launcher's pid, or None when this
    process was not started by a launcher."""
    supervisor = os.environ.get(SUPERVISOR_ENV, "")
    if not supervisor.isdigit():
        return None
    tie_to_parent(int(supervisor), sig)
    return int(supervisor)


# The world's tie to its launcher: a signal of its own, so that it knows the launcher died (the kernel may send
# it once per launcher thread as they die, and the launcher may still be its parent at the first).
LAUNCHER_LOST = signal.SIGUSR1


class Stop(BaseException):
    """A signal to stop: end now, writing what there is. Not an Exception: a broad `except Exception`
    (message decoding) must not eat it."""


class StopSignals:
    """The signals that stop a fleet process. The first raises Stop in the main thread; later ones are ignored,
    so that a second cannot break the clean-up the first started. `signal` stays set: loops call `check()`,
    which raises again, should the first raise have landed in a binding that swallowed it."""

    def __init__(self, signals: list[int]):
        self.signal: int | None = None
        for sig in signals:
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        if self.signal is None:
            self.signal = signum
            raise Stop(f"signal {signal.Signals(signum).name}")

    def check(self) -> None:
        if self.signal is not None:
            raise Stop(f"signal {signal.Signals(self.signal).name}")


def signal_group(proc, sig: int) -> None:
    """`sig` to the process group led by `proc` (started with start_new_session), if it is still there."""
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop_groups(procs: list, grace_s: float) -> None:
    """SIGTERM to each process's group, then SIGKILL to those whose leader has not exited within grace_s (one
    deadline for all)."""
    import subprocess
    import time

    for proc in procs:
        signal_group(proc, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for proc in procs:
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            signal_group(proc, signal.SIGKILL)
            proc.wait()
