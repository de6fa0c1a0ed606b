"""Shared fixtures: configs built through the real loader (so every test config is validated), the `zenfleet`
command in a child process, and waiting on and stopping child processes."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.robot_io.actions import Action

REPO = Path(__file__).resolve().parents[1]


def run_zenfleet(*args: str, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """`python -m zenfleet ARGS` from the repository root, its output captured."""
    return subprocess.run([sys.executable, "-m", "zenfleet", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=timeout, env=env)


@pytest.fixture(scope="session")
def zenfleet_cli() -> Callable[..., subprocess.CompletedProcess]:
    """run_zenfleet: `python -m zenfleet ARGS` from the repository root, its output captured."""
    return run_zenfleet


@pytest.fixture(scope="session")
def repo() -> Path:
    """The repository root (where child processes run `python -m zenfleet`)."""
    return REPO


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not reaped) is not alive
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.fixture(scope="session")
def alive() -> Callable[[int], bool]:
    """alive(pid): the process runs (a zombie does not)."""
    return _alive


def _cmdlines() -> list[tuple[int, bytes]]:
    """(pid, command line as NUL-separated bytes) of every process this user can see."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                found.append((int(entry), open(f"/proc/{entry}/cmdline", "rb").read()))
            except OSError:
                continue
    return found


@pytest.fixture(scope="session")
def cmdlines() -> Callable[[], list[tuple[int, bytes]]]:
    """cmdlines(): (pid, NUL-separated command line) of every running process, to find what a test started."""
    return _cmdlines


def _said(proc: subprocess.Popen) -> str:
    """What an exited process left on its pipes, if any can be read in a few seconds (a child that outlived
    it may hold them open)."""
    try:
        out, err = proc.communicate(timeout=5)
    except (subprocess.TimeoutExpired, ValueError):  # held open, or already read and closed
        return ""
    said = "\n".join(part.strip() for part in (out, err) if isinstance(part, str) and part.strip())
    return f": {said[-4000:]}" if said else ""


def _wait_for(predicate, timeout_s: float, what, proc: subprocess.Popen | None = None) -> None:
    """Until predicate(); `what` says what for (a string, or a function giving one at the failure). If `proc`
    exits first, the failure says so, with what it printed."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the process exited ({proc.returncode}) while waiting for "
                                 f"{what() if callable(what) else what}{_said(proc)}")
        assert time.monotonic() < deadline, f"timed out waiting for {what() if callable(what) else what}"
        time.sleep(0.05)


@pytest.fixture(scope="session")
def wait_for() -> Callable[..., None]:
    """wait_for(predicate, timeout_s, what, proc=None): readiness, never sleeps; fails early if `proc` exits."""
    return _wait_for


def _stop_group(proc: subprocess.Popen, grace_s: float = 0.0) -> None:
    """Stop the process group `proc` leads and reap it: SIGTERM and up to grace_s to exit cleanly (if grace_s > 0),
    then SIGKILL to whatever of the group is left (a stopped process dies of it too); its pipes closed."""
    if grace_s > 0 and proc.poll() is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(grace_s)
    with contextlib.suppress(ProcessLookupError, PermissionError):  # the group's stragglers, if any
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(30)
    for pipe in (proc.stdin, proc.stdout, proc.stderr):
        if pipe:
            with contextlib.suppress(OSError):  # a broken pipe: nothing more to say to it
                pipe.close()


@pytest.fixture(scope="session")
def stop_group() -> Callable[..., None]:
    """stop_group(proc, grace_s=0.0): the process group `proc` leads stopped (SIGKILL, SIGTERM first with a grace
    time) and reaped, always (a test's teardown)."""
    return _stop_group


class Arena:
    """Placing robots and boxes where a world test needs them, and driving them (the `arena` fixture)."""

    @staticmethod
    def parked(n: int, start: int = 0) -> np.ndarray:
        """n robots' poses along the south wall, far from everything a test looks at."""
        return np.array([[-4.5 + 0.3 * (start + i), -4.7, np.pi / 2] for i in range(n)])

    @staticmethod
    def boxes_far(n_boxes: int = 4) -> np.ndarray:
        """Boxes out of the way along the north wall."""
        return np.array([[-1.5 + 0.8 * k, 4.5, 0.0] for k in range(n_boxes)])

    @staticmethod
    def run(world, actions, steps: int):
        """`steps` world steps with the same actions; the last step's result."""
        result = None
        for _ in range(steps):
            result = world.step(actions)
        return result

    @staticmethod
    def only(world, i: int, action) -> np.ndarray:
        """Robot i does `action`, everyone else stops."""
        acts = np.full(world.n_robots, int(Action.STOP))
        acts[i] = int(action)
        return acts


@pytest.fixture
def arena() -> type[Arena]:
    return Arena


def make_config(*overrides: str):
    return load_config(None, list(overrides))


@pytest.fixture
def quiet_world_cfg():
    """The default world with every sensor noise and drift switched off (exact geometry checks)."""
    return make_config(
        "world.lidar.noise_std_m=0.0", "world.odometry.wheel_scale_std=0.0",
        "world.odometry.noise_std_m_per_sqrt_m=0.0", "world.imu.gyro_noise_std_radps=0.0",
        "world.imu.gyro_bias_std_radps=0.0", "world.imu.accel_noise_std_mps2=0.0",
        "world.box_detector.range_noise_std_m=0.0", "world.box_detector.bearing_noise_std_rad=0.0",
    ).world


# Read once, at Ray's import, whichever test imports it first (so set for the session): without cluster support
# every node takes 127.0.0.1, not the host's address (the drivers the tests start inherit it); no usage reports.
RAY_TEST_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
os.environ.update(RAY_TEST_ENV)


class RayTestCluster:
    """A real Ray cluster on loopback, for tests: a head that only schedules (no CPUs) and worker nodes, each
    node its own processes (GCS, raylet, workers), started and stopped by the test that made it."""

    def __init__(self, worker_cpus: tuple[float, ...], private_fs: tuple[bool, ...] = ()):
        import tempfile

        from ray.cluster_utils import Cluster

        self.temp_dir = tempfile.mkdtemp(prefix="zf-ray-")  # short: Ray's socket paths live under it
        # Ray's Cluster writes the head's address to $RAY_TMPDIR/ray/ray_current_cluster whatever temp_dir says,
        # and fails where that folder does not exist (a fresh machine) or is another user's: keep it ours.
        self._ray_tmpdir = os.environ.get("RAY_TMPDIR")
        os.environ["RAY_TMPDIR"] = self.temp_dir
        os.makedirs(os.path.join(self.temp_dir, "ray"))
        loopback = {"node_ip_address": "127.0.0.1", "temp_dir": self.temp_dir}
        self.cluster = Cluster(initialize_head=True, shutdown_at_exit=True,
                               head_node_args={**loopback, "num_cpus": 0, "include_dashboard": False})
        self.workers = []
        for i, cpus in enumerate(worker_cpus):
            private = i < len(private_fs) and private_fs[i]
            if private:  # the node's processes inherit it: it copies run folders back as if it shared no disk
                os.environ["ZENFLEET_NODE_PRIVATE_FS"] = "1"
            try:
                self.workers.append(self.cluster.add_node(**loopback, num_cpus=cpus))
            finally:
                os.environ.pop("ZENFLEET_NODE_PRIVATE_FS", None)
        self.address = self.cluster.address
        self.env = {**os.environ, **RAY_TEST_ENV}

    def node_pids(self, node) -> set[int]:
        return {p.process.pid for procs in node.all_processes.values() for p in procs}

    def processes(self) -> list[int]:
        """Processes still running whose command line names this cluster's temporary folder."""
        return [pid for pid, cmdline in _cmdlines() if self.temp_dir.encode() in cmdline]

    def shutdown(self) -> None:
        import shutil

        self.cluster.shutdown()
        shutil.rmtree(self.temp_dir, ignore_errors=True)
        if self._ray_tmpdir is None:
            os.environ.pop("RAY_TMPDIR", None)
        else:
            os.environ["RAY_TMPDIR"] = self._ray_tmpdir



@pytest.fixture
def ray_cluster_factory():
    """Start RayTestCluster(worker_cpus, private_fs) clusters; each is shut down after the test, and the test
    fails if any of its processes outlives that."""
    import time

    started: list[RayTestCluster] = []

    def start(worker_cpus: tuple[float, ...], private_fs: tuple[bool, ...] = ()) -> RayTestCluster:
        started.append(RayTestCluster(worker_cpus, private_fs))
        return started[-1]

    yield start
    for c in started:
        c.shutdown()
    deadline = time.monotonic() + 30
    while any(c.processes() for c in started) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [pid for c in started for pid in c.processes()]
    assert not left, f"Ray processes outlived their cluster: {left}"
