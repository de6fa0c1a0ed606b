"""Child processes of a fleet run: spawned in their own process groups, logged, watched, torn down."""

from __future__ import annotations

import os
import selectors
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from zenfleet.fleet.forkserver import ForkedProcess, ForkServer, NoReply, can_fork
from zenfleet.proc import SUPERVISOR_ENV, signal_group

CHILD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


@dataclass
class Child:
    name: str
    proc: subprocess.Popen | ForkedProcess
    log_path: Path
    ready: bool = False
    lines: list[str] = field(default_factory=list)
    expected_exit: bool = False  # a planned stop (teardown, fault injection) is not a crash

    @property
    def pid(self) -> int:
        return self.proc.pid


class Children:
    """Spawns `python -m zenfleet <command> ...` children. Each child's stderr goes to logs/<name>.log; its
    stdout (READY / STARTED / PROGRESS / DONE lines) comes back here and is copied into the same log."""

    def __init__(self, log_dir: Path):
        self.log_dir = Path(log_dir)
        self.forkserver: ForkServer | None = None  # set once it is ready: robots are forked from it
        self._starting: ForkServer | None = None
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, Child] = {}
        self.selector = selectors.DefaultSelector()
        self._partial: dict[str, str] = {}

    def spawn(self, name: str, args: list[str]) -> Child:
        """Start a child (again, if `name` ran before: a respawn appends to its log)."""
        old = self.children.get(name)
        if old is not None and old.proc.stdout is not None:
            try:
                self.selector.unregister(old.proc.stdout)
            except (KeyError, ValueError):
                pass
        log_path = self.log_dir / f"{name}.log"
        log = open(log_path, "ab")  # noqa: SIM115  # the child owns it from here
        proc = None
        if self.forkserver is not None and args[0] == "robot":
            proc = self._fork(name, args, log)
        if proc is None:
            proc = subprocess.Popen([sys.executable, "-m", "zenfleet", *args], stdout=subprocess.PIPE, stderr=log,
                                    stdin=subprocess.DEVNULL, env=self.env(), start_new_session=True)
        log.close()
        os.set_blocking(proc.stdout.fileno(), False)
        child = Child(name, proc, log_path)
        self.children[name] = child
        self.selector.register(proc.stdout, selectors.EVENT_READ, child)
        self._partial[name] = ""
        return child

    @staticmethod
    def env() -> dict:
        # SUPERVISOR_ENV: the child ties its life to this process (zenfleet.proc.die_with_supervisor), so that
        # no child outlives a launcher killed by any signal.
        return os.environ | CHILD_ENV | {SUPERVISOR_ENV: str(os.getpid())}

    def start_forkserver(self) -> None:
        """Start the robots' fork server; it loads the robot stack (compiling the kernels into numba's cache the
        first time) while the caller starts other things, and serves once `await_forkserver` saw it ready."""
        if not can_fork():
            return
        try:
            self._starting = ForkServer.start(self.env(), self.log_dir / "forkserver.log")
        except OSError as exc:
            print(f"zenfleet run: no fork server ({exc}); robots start as plain processes", file=sys.stderr)

    @property
    def forkserver_pid(self) -> int | None:
        server = self.forkserver or self._starting
        return None if server is None else server.proc.pid

    def await_forkserver(self, timeout_s: float) -> None:
        """Until the fork server is ready; if it failed, robots start as plain processes (and say so)."""
        server = self._starting
        if server is None:
            return
        ready = server.wait_ready(timeout_s)  # interrupted here, it stays in _starting for stop_forkserver
        self._starting = None
        if ready:
            self.forkserver = server
        else:
            print(f"zenfleet run: the fork server did not start (see {self.log_dir / 'forkserver.log'}); robots "
                  f"start as plain processes", file=sys.stderr)

    def stop_forkserver(self) -> None:
        """Stop the fork server (robots it forked live on)."""
        for server in (self.forkserver, self._starting):
            if server is not None:
                server.close()
        self.forkserver = self._starting = None

    def _fork(self, name: str, args: list[str], log) -> ForkedProcess | None:
        """`args` forked from the fork server, or None if it is gone (then the caller spawns it plainly). A
        server that took the request and did not answer fails the run: a robot may exist that no one tracks,
        and a second one with the same credentials would confuse the run."""
        read_end, write_end = os.pipe()
        try:
            pid = self.forkserver.spawn(args, write_end, log.fileno())
        except ConnectionError as exc:
            os.close(read_end)
            print(f"zenfleet run: {exc}; {name} and later robots start as plain processes", file=sys.stderr)
            self.stop_forkserver()
            return None
        except BaseException as exc:
            os.close(read_end)
            self.stop_forkserver()
            if isinstance(exc, NoReply):
                raise ChildFailed(f"{name}: {exc}") from None
            raise
        finally:
            os.close(write_end)
        try:
            return ForkedProcess(pid, os.fdopen(read_end, "rb"))
        except OSError as exc:  # no pidfd after all: this robot cannot be watched, so it must not run
            os.close(read_end)
            _kill_and_reap(pid)
            raise ChildFailed(f"{name}: cannot watch a forked robot ({exc})") from None

    def poll_lines(self, timeout_s: float) -> list[tuple[Child, str]]:
        """Lines the children printed within timeout_s."""
        out = []
        for key, _ in self.selector.select(timeout_s):
            child: Child = key.data
            try:
                chunk = key.fileobj.read()
            except (BlockingIOError, ValueError):
                continue
            if not chunk:
                self.selector.unregister(key.fileobj)
                continue
            text = self._partial[child.name] + chunk.decode(errors="replace")
            *complete, self._partial[child.name] = text.split("\n")
            with open(child.log_path, "a") as log:
                for line in complete:
                    log.write(f"[stdout] {line}\n")
            for line in complete:
                if line.startswith("READY"):
                    child.ready = True
                child.lines.append(line)
                out.append((child, line))
        return out

    def wait_ready(self, names: list[str], timeout_s: float) -> None:
        """Until every named child printed READY; a child that exits first, or the timeout, is an error."""
        deadline = time.monotonic() + timeout_s
        while not all(self.children[n].ready for n in names):
            for n in names:
                c = self.children[n]
                if not c.ready and c.proc.poll() is not None:
                    raise ChildFailed(f"{n} exited with {c.proc.returncode} before it was ready (see {c.log_path})")
            if time.monotonic() > deadline:
                late = [n for n in names if not self.children[n].ready]
                raise ChildFailed(f"{late} not ready within {timeout_s} s")
            self.poll_lines(0.05)

    def exited(self) -> list[Child]:
        """Children that have exited, for any reason (exit 0 included), and that we did not stop or kill."""
        return [c for c in self.children.values() if not c.expected_exit and c.proc.poll() is not None]

    def signal(self, name: str, sig: int) -> None:
        """Send `sig` to a child's process group (fault injection: SIGKILL, SIGSTOP, SIGCONT)."""
        signal_group(self.children[name].proc, sig)

    def stop(self, name: str, grace_s: float = 3.0) -> None:
        """SIGTERM to the child's process group, SIGKILL after grace_s."""
        child = self.children[name]
        child.expected_exit = True
        signal_group(child.proc, signal.SIGTERM)
        try:
            child.proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            signal_group(child.proc, signal.SIGKILL)
            child.proc.wait()

    def stop_all(self, order: list[str] | None = None, grace_s: float = 3.0) -> None:
        names = order or list(self.children)
        live = [n for n in names if self.children[n].proc.poll() is None]
        for n in live:
            self.children[n].expected_exit = True
            signal_group(self.children[n].proc, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for n in live:
            proc = self.children[n].proc
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                signal_group(proc, signal.SIGKILL)
                proc.wait()
        for c in self.children.values():  # stragglers of any group (a child's own children)
            signal_group(c.proc, signal.SIGKILL)
            if c.proc.stdout:
                c.proc.stdout.close()


def _kill_and_reap(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):
        pass


def exit_status(returncode: int) -> dict:
    """How a process ended, for events.jsonl: {"exit_code": N} or {"signal": "SIGKILL"}."""
    if returncode < 0:
        try:
            return {"signal": signal.Signals(-returncode).name}
        except ValueError:
            return {"signal": str(-returncode)}
    return {"exit_code": returncode}


def describe_exit(returncode: int) -> str:
    status = exit_status(returncode)
    return f"killed by {status['signal']}" if "signal" in status else f"exit {status['exit_code']}"


class ChildFailed(RuntimeError):
    pass
