"""Real-Zenoh test helpers: a router process with a compiled ACL, client buses per subject, and collectors.

`acl_router(run, adjacency, tmp_dir)` writes the run's credentials and router config exactly as the launcher
does (write_run_credentials, router_config(endpoint, compile_acl(run, A), passwords.txt)), starts
`python -m zenfleet router --config <run_dir>/zenoh/router.json5` in its own session, waits for its READY line
and, on exit, closes every bus it opened and stops the router's process group (SIGTERM, then SIGKILL).

Start-up is synchronised on the READY line and, for data paths, on probe messages (`until_linked`): a sender
repeats a probe until every receiver that should hear it did, so no test sleeps to wait for subscriptions to
propagate. Absence is asserted after a short settle time (SETTLE_S).
"""

from __future__ import annotations

import contextlib
import os
import selectors
import signal
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from zenfleet.comm.acl import compile_acl, subjects
from zenfleet.comm.credentials import pems, read_credentials, write_router_config, write_run_credentials
from zenfleet.comm.zenoh_session import Bus, Message, client_config, client_config_for, router_config
from zenfleet.proc import free_port

REPO_ROOT = Path(__file__).resolve().parents[2]
READY_TIMEOUT_S = 20.0
STOP_GRACE_S = 3.0
DELIVERY_TIMEOUT_S = 10.0  # bound on waiting for messages that must arrive
SETTLE_S = 0.3  # extra wait before asserting that nothing else arrived


def bus_for(endpoint: str, user: str | None, password: str | None) -> Bus:
    """A client Bus of one router (client_config: multicast and gossip scouting off)."""
    return Bus(client_config(endpoint, user, password))


@dataclass
class RouterHandle:
    run: str
    run_dir: Path
    endpoint: str
    adjacency: np.ndarray
    credentials: dict[str, dict]  # subject -> {user, password, connect, run, subject}
    credential_files: dict[str, Path]
    proc: subprocess.Popen
    log_path: Path
    buses: list[Bus] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.adjacency)

    def bus(self, subject: str) -> Bus:
        """A session authenticated as `subject` (closed with the router)."""
        return self.track(Bus(client_config_for(self.credentials[subject])))

    def track(self, bus: Bus) -> Bus:
        self.buses.append(bus)
        return bus

    def close_buses(self) -> None:
        while self.buses:
            bus = self.buses.pop()
            with contextlib.suppress(Exception):
                bus.close()

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""


def _stop_group(proc: subprocess.Popen, grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM to the process group, SIGKILL after grace_s; always reaps the process."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError, PermissionError):  # the group's stragglers, if any
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    if proc.stdout:
        proc.stdout.close()


def _wait_ready(proc: subprocess.Popen, log_path: Path, timeout_s: float) -> str:
    """The READY line of the router (RuntimeError if it exits first or is late)."""
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    buf = b""
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RuntimeError(f"router not READY within {timeout_s} s; stdout {buf!r}; log:\n"
                                   f"{log_path.read_text(errors='replace')}")
            if not sel.select(min(left, 0.5)):
                if proc.poll() is not None:
                    raise RuntimeError(f"router exited with {proc.returncode} before READY; log:\n"
                                       f"{log_path.read_text(errors='replace')}")
                continue
            chunk = os.read(proc.stdout.fileno(), 4096)
            if not chunk:
                proc.wait(5)
                raise RuntimeError(f"router closed stdout (exit {proc.returncode}) before READY; log:\n"
                                   f"{log_path.read_text(errors='replace')}")
            buf += chunk
            for line in buf.decode(errors="replace").splitlines():
                if line.startswith("READY router "):
                    return line
    finally:
        sel.close()


@contextlib.contextmanager
def acl_router(run: str, adjacency, tmp_dir: Path, n_robots: int | None = None,
               access_control: dict | None = None, auth: str = "usrpwd") -> Iterator[RouterHandle]:
    """A real router process enforcing compile_acl(run, adjacency) (or `access_control`, a hand-edited ACL),
    with credentials for every subject: passwords (`usrpwd`) or certificates over mutual TLS (`tls`)."""
    a = np.asarray(adjacency, dtype=bool)
    n = len(a) if n_robots is None else n_robots
    run_dir = Path(tmp_dir) / f"run-{run}"
    run_dir.mkdir(parents=True, exist_ok=True)
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]),
                        "PYTHONUNBUFFERED": "1", "OPENBLAS_NUM_THREADS": "1"}
    last_error: Exception | None = None
    for _attempt in range(3):  # free_port can race with another process binding it first
        endpoint = f"{'tls' if auth == 'tls' else 'tcp'}/127.0.0.1:{free_port()}"
        files = write_run_credentials(run_dir, run, n, endpoint, auth)
        acl = compile_acl(run, a, auth) if access_control is None else access_control
        if auth == "tls":
            cfg = router_config(endpoint, acl, tls=pems(run_dir / "zenoh" / "tls", "router"))
        else:
            cfg = router_config(endpoint, acl, str((run_dir / "zenoh" / "passwords.txt").resolve()))
        config_path = write_router_config(run_dir, cfg)
        log_path = run_dir / "router.log"
        with open(log_path, "ab") as log:
            proc = subprocess.Popen([sys.executable, "-m", "zenfleet", "router", "--config", str(config_path)],
                                    stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL, env=env,
                                    cwd=str(REPO_ROOT), start_new_session=True)
        try:
            line = _wait_ready(proc, log_path, READY_TIMEOUT_S)
        except RuntimeError as exc:
            _stop_group(proc)
            last_error = exc
            continue
        except BaseException:
            _stop_group(proc)
            raise
        assert line == f"READY router {endpoint}", line
        handle = RouterHandle(run, run_dir, endpoint, a, {s: read_credentials(p) for s, p in files.items()},
                              files, proc, log_path)
        try:
            yield handle
        finally:
            handle.close_buses()
            _stop_group(proc)
        return
    raise RuntimeError(f"router did not start: {last_error}")


def router_fixture(run: str, adjacency) -> Callable:
    """A module-scoped pytest fixture around acl_router (one router for all tests of a static ACL)."""

    @pytest.fixture(scope="module")
    def _fixture(tmp_path_factory):
        with acl_router(run, adjacency, tmp_path_factory.mktemp(run)) as handle:
            yield handle

    return _fixture


# --- collecting what arrives ------------------------------------------------------------------------------

class Inbox:
    """Everything a bus received so far (drained from its queue)."""

    def __init__(self, bus: Bus):
        self.bus = bus
        self.messages: list[Message] = []

    def drain(self, timeout_s: float = 0.0, limit: int = 10_000) -> int:
        """Move queued messages here (at most `limit`, so that a stream that never ends cannot keep a caller's
        deadline from being checked); wait up to timeout_s for the first one. Returns how many moved."""
        moved = 0
        first = self.bus.get(timeout_s) if timeout_s > 0 else self.bus.get(0.0001)
        while first is not None:
            self.messages.append(first)
            moved += 1
            if moved >= limit:
                break
            first = self.bus.get(0.0001)
        return moved

    def payloads(self, key: str | None = None, prefix: bytes = b"") -> list[bytes]:
        return [m.payload for m in self.messages if (key is None or m.key == key) and m.payload.startswith(prefix)]

    def keys(self) -> set[str]:
        return {m.key for m in self.messages}


def wait_until(inboxes: Iterable[Inbox], done: Callable[[], bool], timeout_s: float = DELIVERY_TIMEOUT_S,
               poke: Callable[[], None] | None = None, poke_every_s: float = 0.05) -> bool:
    """Drain the inboxes until done() (True) or the timeout (False). `poke` (e.g. re-send a probe) runs first
    and then every poke_every_s."""
    inboxes = list(inboxes)
    deadline = time.monotonic() + timeout_s
    next_poke = 0.0
    while True:
        now = time.monotonic()
        if poke is not None and now >= next_poke:
            poke()
            next_poke = now + poke_every_s
        for box in inboxes:
            box.drain()
        if done():
            return True
        if now > deadline:
            return False
        time.sleep(0.005)


def settle(inboxes: Iterable[Inbox], settle_s: float = SETTLE_S) -> None:
    inboxes = list(inboxes)
    end = time.monotonic() + settle_s
    while time.monotonic() < end:
        for box in inboxes:
            box.drain()
        time.sleep(0.01)
    for box in inboxes:
        box.drain()


def until_linked(pairs: Iterable[tuple[Inbox, str, Callable[[bytes], None]]], timeout_s: float = DELIVERY_TIMEOUT_S,
                 probe: bytes = b"probe") -> None:
    """For each (receiver inbox, key, put): repeat put(probe) until the receiver got a probe on key.
    AssertionError naming the links that never opened."""
    pairs = list(pairs)
    boxes = {id(b): b for b, _, _ in pairs}.values()

    def linked(box: Inbox, key: str) -> bool:
        return any(m.key == key and m.payload == probe for m in box.messages)

    def poke() -> None:
        senders = {}
        for box, key, put in pairs:
            if not linked(box, key):
                senders[key] = put
        for put in senders.values():
            put(probe)

    ok = wait_until(boxes, lambda: all(linked(b, k) for b, k, _ in pairs), timeout_s, poke)
    missing = [k for b, k, _ in pairs if not linked(b, k)]
    assert ok, f"links never opened (no probe arrived) for keys {sorted(set(missing))}"


def counts_by(inbox: Inbox, key_to_sender: dict[str, int], prefix: bytes = b"") -> dict[int, int]:
    out: dict[int, int] = defaultdict(int)
    for m in inbox.messages:
        if m.payload.startswith(prefix) and m.key in key_to_sender:
            out[key_to_sender[m.key]] += 1
    return dict(out)


__all__ = ["DELIVERY_TIMEOUT_S", "SETTLE_S", "Inbox", "RouterHandle", "acl_router", "bus_for", "counts_by",
           "router_fixture", "settle", "subjects", "until_linked", "wait_until"]
