"""Ray, imported here only: the cluster connection, grid runs as tasks, rollout workers as actors."""

from __future__ import annotations

import hashlib
import io
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager, redirect_stdout
from dataclasses import dataclass
from pathlib import Path

from zenfleet.experiments.grid_run import STOP_GRACE_S, RunOutcome, start_run, write_grid_run
from zenfleet.proc import stop_groups, tie_to_parent

ADDRESS_HELP = "auto, local, ray://HOST:PORT (Ray Client) or HOST:PORT (the head's GCS)"
_HOST_PORT = re.compile(r"(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]{1,253}):(?P<port>[0-9]{1,5})")
TOKEN = ".cluster-token"  # in the grid folder: a node that reads the same token shares the driver's filesystem
PRIVATE_FS_ENV = "ZENFLEET_NODE_PRIVATE_FS"  # "1" on a node: treat it as sharing no files with the driver (copy)
RUN_RETRIES = 2  # a run whose node or worker died is started again elsewhere this many times
STOP_POLL_S = 1.0  # a running run asks the grid's stop flag this often
STOP_FORCE_S = 30.0  # runs not back this long after their grace once the grid stopped: their workers are killed
WORKER_START_S = 300.0  # rollout workers that have not all started by then cannot be placed


class ClusterError(RuntimeError):
    """The cluster cannot be reached or cannot take the work (a user-facing message, no traceback)."""


def check_address(address: str) -> str:
    """`address` if it is one of ADDRESS_HELP's forms, else ValueError naming what is wrong."""
    if address in ("auto", "local"):
        return address
    rest = address.removeprefix("ray://")
    match = _HOST_PORT.fullmatch(rest)
    if match is None or not 1 <= int(match["port"]) <= 65535:
        raise ValueError(f"{address!r} is not a Ray address: use {ADDRESS_HELP}")
    return address


def _reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast where nothing listens (ray.init would retry for minutes)."""
    match = _HOST_PORT.fullmatch(address.removeprefix("ray://"))
    host, port = match["host"].strip("[]"), int(match["port"])
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise ClusterError(f"nothing answers at {host}:{port} ({exc.strerror or exc}): is the Ray head running "
                           f"there (`ray start --head`)?") from None


@dataclass(frozen=True)
class ClusterInfo:
    """What the driver sees of the cluster when it joins."""

    nodes: int  # alive nodes
    cpus: float  # CPUs of all alive nodes
    largest_node_cpus: float


def _info() -> ClusterInfo:
    import ray

    alive = [n for n in ray.nodes() if n.get("Alive")]
    cpus = [float(n.get("Resources", {}).get("CPU", 0.0)) for n in alive]
    return ClusterInfo(len(alive), sum(cpus), max(cpus, default=0.0))


@contextmanager
def connect(address: str) -> Iterator[ClusterInfo]:
    """This process as a Ray driver of the cluster at `address` (`local`: a private one-node Ray on this machine,
    bound to loopback, with a CPU per core); disconnected (and `local` stopped) on leaving."""
    check_address(address)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage reports from a research tool
    if address == "local":
        # Read once, at Ray's import: without cluster support a node takes 127.0.0.1 rather than the host's address.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    elif address != "auto":
        _reachable(address)
    import ray

    kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    # local: a folder of its own (short: Ray's sockets live there), not /tmp/ray, which another user may own
    temp_dir = tempfile.mkdtemp(prefix="zf-ray-") if address == "local" else None
    try:
        if address == "local":
            ray.init(num_cpus=os.cpu_count() or 1, _temp_dir=temp_dir, **kwargs)
        else:
            ray.init(address=address, **{k: v for k, v in kwargs.items() if k != "include_dashboard"})
    except (ConnectionError, RuntimeError, ValueError) as exc:
        hint = "" if address in ("local", "auto") or address.startswith("ray://") else (
            "; a HOST:PORT address needs this machine to be a node of the cluster (`ray start --address "
            f"{address}` here first): from elsewhere use ray://HOST:10001 (Ray Client)")
        if temp_dir is not None:
            shutil.rmtree(temp_dir, ignore_errors=True)
        raise ClusterError(f"could not join the Ray cluster at {address}: {exc}{hint}") from None
    # Ray prints what it hears of the cluster (a node that died, ...) on stdout, from a thread, until its shutdown
    # has stopped that thread: stderr keeps stdout the command's own (--json) through the shutdown too.
    with redirect_stdout(sys.stderr):
        try:
            yield _info()
        finally:
            ray.shutdown()
            if temp_dir is not None:
                shutil.rmtree(temp_dir, ignore_errors=True)


# --- grid runs as tasks -------------------------------------------------------------------------------------


class StopFlag:
    """A Ray actor (no CPUs, on the driver's node): set once the grid is stopped. Every run reads it before it
    starts and while it runs, because Ray's cancel is best effort: one that reaches a task as it is being
    started is lost, and the run would go on to its end (a loaded machine took minutes to stop a grid)."""

    def __init__(self):
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set


class RayRuns:
    """Runs of one grid folder as Ray tasks, each asking for its CPUs. A node that sees the grid folder (same
    token) writes into it; any other (or one started with ZENFLEET_NODE_PRIVATE_FS=1) writes a scratch folder
    that comes back as an archive and is unpacked in its place. Input files (--policy, --config) are used in
    place where the node has the same bytes at the same path, else shipped through Ray's object store."""

    def __init__(self, grid_dir: Path):
        import ray

        self._ray = ray
        self.grid_dir = Path(grid_dir).resolve()
        self.grid_dir.mkdir(parents=True, exist_ok=True)
        self.token = os.urandom(16).hex()
        (self.grid_dir / TOKEN).write_text(self.token)
        self._task = ray.remote(execute_run)
        self._stop = ray.remote(StopFlag).options(num_cpus=0, scheduling_strategy=_here()).remote()
        self._files: dict[str, tuple[str, object]] = {}  # path -> (sha256, object ref of its bytes)
        self._refs: set = set()
        self._lock = threading.Lock()  # _stopping and _refs change together: no run is submitted after stop_all
        self._back = threading.Condition(self._lock)  # notified as each submitted run comes back
        self._files_lock = threading.Lock()
        self._stopping = False

    def run(self, name: str, argv: list[str], cpus: float) -> RunOutcome:
        """Run `zenfleet ARGV` (its --out is grid_dir/runs/NAME) on the cluster; blocks until it is done."""
        ray = self._ray
        files = {arg: self._shipped(arg) for flag, arg in zip(argv, argv[1:], strict=False)
                 if flag in ("--policy", "--config") and Path(arg).is_file()}
        with self._lock:
            if self._stopping:
                return RunOutcome(None, "interrupted before it started", "", False)
            try:
                ref = self._task.options(num_cpus=cpus, max_retries=RUN_RETRIES, retry_exceptions=False,
                                         name=f"zenfleet-run-{name}").remote(argv, name, str(self.grid_dir),
                                                                             self.token, files, self._stop)
            except (ray.exceptions.RayError, ValueError) as exc:  # the cluster refused the task
                return RunOutcome(None, f"the cluster refused the run: {exc}", "", False)
            self._refs.add(ref)
        try:
            result = ray.get(ref)
        except ray.exceptions.TaskCancelledError:  # cancelled before it started
            return RunOutcome(None, "interrupted: the grid was stopped", "", False)
        except ray.exceptions.RayError as exc:  # the node or worker died more often than the retries
            return RunOutcome(None, f"the run was lost on the cluster: {type(exc).__name__}: {exc}", "", False)
        finally:
            with self._lock:
                self._refs.discard(ref)
                self._back.notify_all()
        if result["archive"] is not None:
            _replace_folder(self.grid_dir / "runs" / name, lambda folder: unpack(result["archive"], folder))
        return RunOutcome(result["returncode"], result["stderr"], result["node"], result["archive"] is not None)

    def _shipped(self, path: str) -> tuple[str, object]:
        with self._files_lock:
            if path not in self._files:
                data = Path(path).read_bytes()
                self._files[path] = (hashlib.sha256(data).hexdigest(), self._ray.put(data))
            return self._files[path]

    def stop_all(self) -> None:
        """Stop every run and wait for them to come back: the stop flag, which each run reads, and a cancel, which
        takes a queued run off the queue at once and interrupts a running one (its task stops its process group
        and returns what the run wrote). Runs still out STOP_FORCE_S past their grace have their workers killed
        (their processes die with them), so that a stopped grid always ends."""
        ray = self._ray
        with self._lock:
            self._stopping = True
            refs = list(self._refs)
        self.signal_stop()
        for ref in refs:
            ray.cancel(ref)
        with self._back:
            if self._back.wait_for(lambda: not self._refs, timeout=STOP_GRACE_S + STOP_FORCE_S):
                return
            left = list(self._refs)
        for ref in left:
            ray.cancel(ref, force=True)

    def signal_stop(self) -> None:
        """Set the stop flag: a run not yet started returns without starting, a running one stops its process
        group (within STOP_POLL_S) and returns what it wrote, whether or not a cancel reaches its task."""
        try:
            self._ray.get(self._stop.set.remote(), timeout=STOP_GRACE_S)
        except (self._ray.exceptions.RayError, self._ray.exceptions.GetTimeoutError):
            pass  # the flag's node is gone: the cancels and then the forced stop still end the runs


def _here():
    """Soft affinity to the driver's node (which outlives any node it uses), where it is a node of the cluster."""
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    if ray.util.client.ray.is_connected():  # a Ray Client driver is no node: anywhere will do
        return "DEFAULT"
    return NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=True)


def execute_run(argv: list[str], name: str, grid_dir: str, token: str, files: dict, stop) -> dict:
    """A Ray task: `python -m zenfleet ARGV` on this node, in an attempt folder of its own (a lost attempt's run
    may still be writing), its process group stopped if the task is cancelled (Ray's cancel is a SIGINT in
    this, the worker's main thread) or the grid's StopFlag `stop` is set, and killed by the kernel if this
    worker dies. Returns the exit status (None: stopped), stderr, this node's address and, where this node does
    not share the grid folder, the run folder as an archive; the folder (shared, or the archive's) holds
    grid_run.json, written before it is final. A run whose grid stopped before it started does not start."""
    import ray

    node = ray.util.get_node_ip_address()
    stopped = _flag_reader(stop)
    if stopped():
        return {"returncode": None, "stderr": "interrupted before it started: the grid was stopped", "node": node,
                "archive": None}
    private = os.environ.get(PRIVATE_FS_ENV) == "1"
    shared = not private and _reads(Path(grid_dir) / TOKEN) == token
    scratch = Path(tempfile.mkdtemp(prefix="zenfleet-run-"))
    # named as the run (its folder's name is its run id); shared: under runs/.attempts/, beside the grid's runs
    attempt = (Path(grid_dir) / "runs" / ".attempts" / os.urandom(8).hex() if shared else scratch) / name
    try:
        ran = _replace(argv, "--out", str(attempt))
        for path, (digest, ref) in files.items():
            if private or not _same_bytes(Path(path), digest):
                local = scratch / "inputs" / digest / Path(path).name
                local.parent.mkdir(parents=True, exist_ok=True)
                local.write_bytes(_beside(lambda ref=ref: ray.get(ref)))
                ran = [str(local) if a == path else a for a in ran]
        returncode, stderr = _run_until_cancelled(ran, scratch, stopped)
        write_grid_run(attempt, argv, node, copied=not shared)
        if shared:
            _replace_folder(Path(grid_dir) / "runs" / name, lambda folder: attempt.rename(folder))
        return {"returncode": returncode, "stderr": stderr, "node": node,
                "archive": None if shared else pack(attempt)}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        if shared:  # renamed into place already, unless something failed
            shutil.rmtree(attempt.parent, ignore_errors=True)


def _flag_reader(stop):
    """is_set() of the grid's StopFlag, False where it cannot be read (its node lost: a stopping grid then still
    reaches this run by its cancel, or by killing this worker)."""
    import ray

    def read() -> bool:
        try:
            return bool(ray.get(stop.is_set.remote(), timeout=STOP_POLL_S * 5))
        except (ray.exceptions.RayError, ray.exceptions.GetTimeoutError):
            return False

    return lambda: _beside(read)


def _beside(call):
    """call() on a thread of its own, for a task's every ray.get: while a task's main thread blocks in ray.get,
    Ray lends the task's CPUs out and starts a queued task on them, which then runs beside it (a one-CPU node
    ran two runs at once, the second started during the first's read of the stop flag)."""
    with ThreadPoolExecutor(1) as pool:
        return pool.submit(call).result()


def _run_until_cancelled(argv: list[str], scratch: Path, stopped) -> tuple[int | None, str]:
    """The run's exit status and stderr; a SIGINT meanwhile (Ray's cancel) or `stopped()` turning true (read
    every STOP_POLL_S) stops its group (status None)."""
    stop = threading.Event()
    try:
        previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    except ValueError:  # not the main thread: a cancel then arrives as KeyboardInterrupt
        previous = None
    try:
        parent = os.getpid()
        with open(scratch / "stdout.txt", "w") as out, open(scratch / "stderr.txt", "w") as err:
            proc = start_run(argv, out, err, preexec_fn=lambda: tie_to_parent(parent, signal.SIGTERM))
            try:
                while not stop.is_set():
                    try:
                        proc.wait(timeout=STOP_POLL_S)
                        break
                    except subprocess.TimeoutExpired:
                        if stopped():
                            stop.set()
            finally:
                if proc.poll() is None:  # cancelled: stopped as a Ctrl-C stops a local run
                    stop_groups([proc], STOP_GRACE_S)
        returncode = None if stop.is_set() else proc.returncode
        return returncode, (scratch / "stderr.txt").read_text(errors="replace")
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _replace_folder(folder: Path, fill) -> None:
    """Put a run folder in place whole: `fill` writes a sibling, which then takes the folder's place."""
    incoming = folder.with_name(f".{folder.name}.incoming")
    shutil.rmtree(incoming, ignore_errors=True)
    fill(incoming)
    shutil.rmtree(folder, ignore_errors=True)
    incoming.rename(folder)


def _replace(argv: list[str], flag: str, value: str) -> list[str]:
    out = list(argv)
    out[out.index(flag) + 1] = value
    return out


def _reads(path: Path) -> str:
    try:
        return path.read_text()
    except OSError:
        return ""


def _same_bytes(path: Path, digest: str) -> bool:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest() == digest
    except OSError:
        return False


def pack(folder: Path) -> bytes:
    """A run folder as a gzipped tar (its entries relative to the folder)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        tar.add(folder, arcname=".")
    return buf.getvalue()


def unpack(archive: bytes, folder: Path) -> None:
    """pack()'s archive into `folder`: regular files and folders only, each inside it (no absolute paths, no
    "..", no links or devices: a run folder has none), else tarfile.TarError and nothing written."""
    folder.mkdir(parents=True, exist_ok=True)
    root = folder.resolve()
    with tarfile.open(fileobj=io.BytesIO(archive), mode="r:gz") as tar:
        members = tar.getmembers()
        for m in members:
            inside = (root / m.name).resolve()
            if not (m.isfile() or m.isdir()) or (inside != root and root not in inside.parents):
                raise tarfile.TarError(f"refused archive member {m.name!r} (not a file or folder inside the run)")
        # The members are checked above (Python 3.11.0-3.11.3 have no extraction filters to do it).
        tar.extractall(folder, members=members, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))


# --- rollout workers as actors ------------------------------------------------------------------------------


class RolloutWorker:
    """A Ray actor: one rollout worker's Collector (its share of the fleets, its own stream), playing the
    weights the learner sends before each rollout."""

    def __init__(self, cfg, policy, critic, rng_state: dict):
        import numpy as np
        import torch

        from zenfleet.training.rollout import Collector, worker_config

        torch.set_num_threads(cfg.train.threads)
        self.policy, self.critic = policy, critic
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = rng_state
        self.collector = Collector(worker_config(cfg), policy, critic, self.rng)

    def collect(self, steps: int, weights: dict) -> tuple:
        self.policy.load_state_dict(weights["policy"])
        self.critic.load_state_dict(weights["critic"])
        self.policy.eval()
        batch, info = self.collector.collect(steps)
        return batch, info, self.collector.episodes

    def rng_state(self) -> dict:
        return self.rng.bit_generator.state


class RayCollectors:
    """training.rollout.Collectors with each Collector in a Ray actor (asking for train.threads CPUs): the
    workers collect in parallel and the learner, in this process, sends its weights before every rollout.
    Their samples merge in worker order, so the result is the one Collectors computes in one process."""

    def __init__(self, cfg, policy, critic, rngs: list):
        import ray

        from zenfleet.training.rollout import merge

        self._ray, self._merge = ray, merge
        self.policy, self.critic = policy, critic
        actor = ray.remote(num_cpus=cfg.train.threads)(RolloutWorker)
        self.workers = [actor.remote(cfg, policy, critic, rng.bit_generator.state) for rng in rngs]
        self.episodes: list[dict] = []
        try:  # each builds its fleets (seconds); one that cannot be placed would leave the first rollout waiting
            ray.get([w.rng_state.remote() for w in self.workers], timeout=WORKER_START_S)
        except ray.exceptions.GetTimeoutError:
            raise ClusterError(f"the {len(rngs)} rollout workers (train.threads = {cfg.train.threads} CPUs each) did "
                               f"not all start within {WORKER_START_S:g} s: the cluster lacks free CPUs for them "
                               "(`ray status` shows what it has)") from None
        except ray.exceptions.RayError as exc:
            raise ClusterError(f"a rollout worker failed to start: {type(exc).__name__}: {exc}") from None

    def collect(self, steps: int) -> tuple:
        weights = self._ray.put({"policy": self.policy.state_dict(), "critic": self.critic.state_dict()})
        results = self._gather([w.collect.remote(steps, weights) for w in self.workers])
        self.episodes = [e for _, _, episodes in results for e in episodes]
        return self._merge([(batch, info) for batch, info, _ in results])

    def rng_states(self) -> list[dict]:
        return self._gather([w.rng_state.remote() for w in self.workers])

    def _gather(self, refs: list) -> list:
        try:
            return self._ray.get(refs)
        except self._ray.exceptions.RayError as exc:
            raise ClusterError(f"a rollout worker was lost: {type(exc).__name__}: {exc}") from None
