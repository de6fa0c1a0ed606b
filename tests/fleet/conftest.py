"""Fixtures of the fleet tests: `zenfleet run` launched in the background, real Zenoh routers and collectors."""

from __future__ import annotations

import contextlib
import json
import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from zenfleet.comm import keys
from zenfleet.comm.acl import compile_acl, robot_subject
from zenfleet.comm.credentials import pems, read_credentials, write_router_config, write_run_credentials
from zenfleet.comm.zenoh_session import Bus, Message, client_config_for, router_config
from zenfleet.config import load_config
from zenfleet.proc import free_port
from zenfleet.topologies import build_topology

# --- a fleet run in the background (the `fleet` fixture) --------------------------------------------------


def _started(run: Path) -> bool:
    try:
        return any(json.loads(line)["kind"] == "fleet_started" for line in (run / "events.jsonl").open())
    except (OSError, ValueError):
        return False


def _tick(run: Path) -> int:
    try:
        return json.loads((run / "metrics.json").read_text()).get("tick", 0)
    except (OSError, ValueError):
        return 0


def _events(run: Path) -> list[dict]:
    try:
        return [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines() if line.strip()]
    except OSError:
        return []


class Launch:
    """`zenfleet run` in the background, in its own process group, always torn down."""

    def __init__(self, fleet: Fleet, run: Path, *args: str):
        self.fleet, self.run = fleet, run
        self.proc = subprocess.Popen([sys.executable, "-m", "zenfleet", "run", "--out", str(run), "--quiet", *args],
                                     cwd=fleet.repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)

    def manifest(self) -> dict:
        return json.loads((self.run / "manifest.json").read_text())

    def wait_started(self, timeout_s: float = 60) -> dict:
        self.fleet.wait_for(lambda: _started(self.run), timeout_s, "the fleet to start", self.proc)
        return self.manifest()["processes"]

    def __enter__(self) -> Launch:
        return self

    def __exit__(self, *exc) -> None:
        self.fleet.stop_group(self.proc)
        for pid in self.pids():
            if self.fleet.alive(pid):
                os.killpg(pid, signal.SIGKILL)

    def pids(self) -> list[int]:
        """Every process this run started (respawns included)."""
        try:
            manifest = self.manifest()
        except (OSError, ValueError):
            return []
        return sorted({*manifest.get("processes", {}).values(), *(p["pid"] for p in manifest.get("all_processes", []))})


@dataclass(frozen=True)
class Fleet:
    """What the fleet tests do with a run: launch it, wait on its run folder (readiness, never sleeps), finish it."""

    repo: Path
    wait_for: Callable[..., None]
    alive: Callable[[int], bool]
    stop_group: Callable[..., None]

    # A run that is still going when the test acts on it: random actions deliver no boxes, so the episode cannot
    # end early (the baseline delivers all four with 3 robots by ~tick 1550, ~13 s here, less than a loaded
    # machine may take to reach the kill).
    LONG_RUN: ClassVar[tuple[str, ...]] = ("--seconds", "2000", "--set", "world.n_robots=3",
                                           "--set", 'policy.kind="random"')
    started = staticmethod(_started)
    tick = staticmethod(_tick)
    events = staticmethod(_events)

    def launch(self, run: Path, *args: str) -> Launch:
        return Launch(self, run, *args)

    @staticmethod
    def finish(launch: Launch) -> tuple[int, dict]:
        code = launch.proc.wait(90)
        return code, launch.manifest()


@pytest.fixture(scope="session")
def fleet(repo, wait_for, alive, stop_group) -> Fleet:
    return Fleet(repo, wait_for, alive, stop_group)


def _netns_problem(euid: int, ip: str | None, probe) -> str | None:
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


@pytest.fixture(scope="session")
def netns_problem() -> Callable[..., str | None]:
    """netns_problem(euid, ip, probe): why the multi-host tests' network namespaces cannot be made, or None."""
    return _netns_problem


# --- real Zenoh: a router process with a compiled ACL, client buses per subject, collectors (`zenoh`) -------
#
# zenoh.router(run, adjacency, tmp_dir) writes the run's credentials and router config exactly as the launcher
# does (write_run_credentials, router_config(endpoint, compile_acl(run, A), passwords.txt)), starts
# `python -m zenfleet router --config <run_dir>/zenoh/router.json5` in its own session, waits for its READY line
# and, on exit, closes every bus it opened and stops the router's process group (SIGTERM, then SIGKILL).
#
# Start-up is synchronised on the READY line and, for data paths, on probe messages (`until_linked`): a sender
# repeats a probe until every receiver that should hear it did, so no test sleeps to wait for subscriptions to
# propagate. Absence is asserted after a short settle time (SETTLE_S).

READY_TIMEOUT_S = 20.0
STOP_GRACE_S = 3.0
DELIVERY_TIMEOUT_S = 10.0  # bound on waiting for messages that must arrive
SETTLE_S = 0.3  # extra wait before asserting that nothing else arrived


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


def _wait_until(inboxes: Iterable[Inbox], done: Callable[[], bool], timeout_s: float = DELIVERY_TIMEOUT_S,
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


def _settle(inboxes: Iterable[Inbox], settle_s: float = SETTLE_S) -> None:
    inboxes = list(inboxes)
    end = time.monotonic() + settle_s
    while time.monotonic() < end:
        for box in inboxes:
            box.drain()
        time.sleep(0.01)
    for box in inboxes:
        box.drain()


def _until_linked(pairs: Iterable[tuple[Inbox, str, Callable[[bytes], None]]], timeout_s: float = DELIVERY_TIMEOUT_S,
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

    ok = _wait_until(boxes, lambda: all(linked(b, k) for b, k, _ in pairs), timeout_s, poke)
    missing = [k for b, k, _ in pairs if not linked(b, k)]
    assert ok, f"links never opened (no probe arrived) for keys {sorted(set(missing))}"


@dataclass(frozen=True)
class Zenoh:
    """Real-Zenoh helpers: `router` (a router process enforcing an ACL), `Inbox`, and waits on inboxes."""

    repo: Path
    stop_group: Callable[..., None]

    Inbox: ClassVar[type[Inbox]] = Inbox
    wait_until = staticmethod(_wait_until)
    settle = staticmethod(_settle)
    until_linked = staticmethod(_until_linked)

    @contextlib.contextmanager
    def router(self, run: str, adjacency, tmp_dir: Path, n_robots: int | None = None,
               access_control: dict | None = None, auth: str = "usrpwd") -> Iterator[RouterHandle]:
        """A real router process enforcing compile_acl(run, adjacency) (or `access_control`, a hand-edited ACL),
        with credentials for every subject: passwords (`usrpwd`) or certificates over mutual TLS (`tls`)."""
        a = np.asarray(adjacency, dtype=bool)
        n = len(a) if n_robots is None else n_robots
        run_dir = Path(tmp_dir) / f"run-{run}"
        run_dir.mkdir(parents=True, exist_ok=True)
        env = os.environ | {"PYTHONPATH": os.pathsep.join([str(self.repo), os.environ.get("PYTHONPATH", "")]),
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
                                        cwd=str(self.repo), start_new_session=True)
            try:
                line = _wait_ready(proc, log_path, READY_TIMEOUT_S)
            except RuntimeError as exc:
                self.stop_group(proc, STOP_GRACE_S)
                last_error = exc
                continue
            except BaseException:
                self.stop_group(proc, STOP_GRACE_S)
                raise
            assert line == f"READY router {endpoint}", line
            handle = RouterHandle(run, run_dir, endpoint, a, {s: read_credentials(p) for s, p in files.items()},
                                  files, proc, log_path)
            try:
                yield handle
            finally:
                handle.close_buses()
                self.stop_group(proc, STOP_GRACE_S)
            return
        raise RuntimeError(f"router did not start: {last_error}")


@pytest.fixture(scope="session")
def zenoh(repo, stop_group) -> Zenoh:
    return Zenoh(repo, stop_group)


# --- the all-pairs check of the ACL tests (`acl_check`): who hears whom, counted --------------------------


def _data_payload(j: int, k: int) -> bytes:
    return b"data:%d:%d" % (j, k)


class AclCheck:
    """Every robot sends K payloads to everyone; the matrix of what arrived must be the adjacency, exactly."""

    N: ClassVar[int] = 10
    K: ClassVar[int] = 5  # distinct payloads each robot sends in the all-pairs check

    @staticmethod
    def topology(name: str, n: int = N):
        cfg = load_config(None, [f"topology.name={name}", f"world.n_robots={n}"])
        return build_topology(cfg.topology, n)

    @staticmethod
    def comm_matrix(router: RouterHandle, expected: np.ndarray, k: int = K):
        """Every robot subscribes to every other robot's comm key (one subscriber per key) and puts k distinct
        payloads on its own. Returns (data, everything): counts as [receiver, sender], `data` counting only the
        k payloads, `everything` also the probes used to open the expected links first."""
        run, n = router.run, router.n
        a = np.asarray(expected, dtype=bool)
        buses = [router.bus(robot_subject(i)) for i in range(n)]
        for i, bus in enumerate(buses):
            for j in range(n):
                if j != i:
                    bus.subscribe(keys.comm(run, j))
        boxes = [Inbox(b) for b in buses]
        sender_of = {keys.comm(run, j): j for j in range(n)}

        def putter(j: int):
            return lambda p: buses[j].put(keys.comm(run, j), p)

        _until_linked([(boxes[i], keys.comm(run, j), putter(j)) for i in range(n) for j in range(n) if a[i, j]])
        for seq in range(k):
            for j in range(n):
                buses[j].put(keys.comm(run, j), _data_payload(j, seq))

        def counts(data_only: bool) -> np.ndarray:
            c = np.zeros((n, n), dtype=int)
            for i, box in enumerate(boxes):
                for m in box.messages:
                    assert m.key in sender_of, f"robot {i} got a message on an unexpected key {m.key}"
                    if not data_only or m.payload.startswith(b"data:"):
                        c[i, sender_of[m.key]] += 1
            return c

        _wait_until(boxes, lambda: bool((counts(True)[a] >= k).all()))  # a shortfall is reported by assert_matrix
        _settle(boxes)
        for i, box in enumerate(boxes):  # what arrived on comm/j is what j sent, each payload once
            for j in range(n):
                got = box.payloads(keys.comm(run, j), prefix=b"data:")
                assert sorted(got) == sorted(set(got)), f"duplicates at {i} from {j}"
                assert set(got) <= {_data_payload(j, s) for s in range(k)}, f"foreign payload at {i} on comm/{j}"
        return counts(True), counts(False)

    @staticmethod
    def assert_matrix(data: np.ndarray, everything: np.ndarray, a: np.ndarray, k: int = K) -> None:
        n = len(a)
        leaks = [(i, j, int(everything[i, j])) for i in range(n) for j in range(n)
                 if i != j and not a[i, j] and everything[i, j]]
        short = [(i, j, int(data[i, j])) for i in range(n) for j in range(n) if a[i, j] and data[i, j] != k]
        assert not leaks, f"(receiver, sender, count) that the ACL must block: {leaks}"
        assert not short, f"(receiver, sender, delivered of {k}) on links that must deliver all: {short}"
        np.testing.assert_array_equal(data, k * a.astype(int))
        assert np.diag(everything).sum() == 0


@pytest.fixture(scope="session")
def acl_check() -> type[AclCheck]:
    return AclCheck
