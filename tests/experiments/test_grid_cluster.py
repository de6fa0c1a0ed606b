"""`zenfleet grid --cluster`: runs as Ray tasks on a real local cluster (head and worker node processes) give the
local runner's table; run folders come back from nodes that share no disk; a killed node's runs are retried."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SMOKE = REPO / "configs" / "grids" / "smoke.toml"
TIMED = {"wall_time_s"}  # the only columns that may differ between two runs of the same grid


def grid(*args: str, env: dict | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "zenfleet", "grid", str(SMOKE), *args], capture_output=True,
                          text=True, cwd=REPO, timeout=timeout, env=env)


@contextmanager
def driver(*args: str, env: dict | None = None) -> Iterator[subprocess.Popen]:
    """`zenfleet grid SMOKE ARGS` in its own process group, killed with it if the test leaves it running. It
    hears Ctrl-C as from a terminal even where pytest was started ignoring SIGINT (a background job of a shell
    without job control: Python then raises no KeyboardInterrupt, and the child would inherit that): a handled
    signal is back to its default after exec, an ignored one stays ignored."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen([sys.executable, "-m", "zenfleet", "grid", str(SMOKE), *args], cwd=REPO, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def wait_until(condition, proc: subprocess.Popen, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)


def table(folder: Path) -> dict[str, dict]:
    with open(folder / "results.csv", newline="") as f:
        return {r["run"]: {k: v for k, v in r.items() if k not in TIMED} for r in csv.DictReader(f)}


@pytest.fixture
def grid_processes(cmdlines):
    """grid_processes(out): zenfleet run processes of the grid folder `out` (not the driver: its --out is `out`),
    or of a node's scratch folders (a node without the driver's disk)."""
    def find(out: Path) -> list[int]:
        marks = (str(out / "runs").encode(), b"/zenfleet-run-")
        return [pid for pid, cmdline in cmdlines() if b"-m\x00zenfleet\x00" in cmdline
                and b"\x00grid\x00" not in cmdline and any(m in cmdline for m in marks)]

    return find


def test_a_twin_grid_on_two_nodes_gives_the_local_table(tmp_path, ray_cluster_factory):
    cluster = ray_cluster_factory((1, 1))
    local = grid("--mode", "twin", "--out", str(tmp_path / "local"), "--jobs", "2", "--quiet")
    assert local.returncode == 0, local.stderr
    done = grid("--mode", "twin", "--out", str(tmp_path / "ray"), "--cluster", cluster.address, "--json",
                env=cluster.env)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["status"] == "completed" and summary["completed"] == summary["ran"] == 4
    assert table(tmp_path / "ray") == table(tmp_path / "local")
    assert f"on the Ray cluster at {cluster.address} (3 nodes, 2 CPUs)" in done.stderr
    for run in table(tmp_path / "ray"):
        given = json.loads((tmp_path / "ray" / "runs" / run / "grid_run.json").read_text())
        assert given["node"] == "127.0.0.1" and given["copied"] is False  # this node shares the driver's disk
    # `auto`: the cluster this machine is a node of (Ray finds its address under RAY_TMPDIR, which env names)
    again = grid("--mode", "twin", "--out", str(tmp_path / "ray"), "--cluster", "auto", "--json", env=cluster.env)
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["ran"] == 0  # resumed: nothing left to run
    assert "on the Ray cluster at auto (3 nodes, 2 CPUs)" in again.stderr


def test_fleet_runs_on_a_node_without_the_drivers_disk_come_back_whole(tmp_path, ray_cluster_factory):
    """Fleet mode asks for a fleet's processes (router, world, robots) per run; a node that shares no disk
    (ZENFLEET_NODE_PRIVATE_FS) writes scratch folders that are archived and unpacked in the grid folder."""
    cluster = ray_cluster_factory((5,), private_fs=(True,))
    small = ("--set", 'set=["world.n_robots=3"]', "--only", "mh*",
             "--set", 'policy="policies/{topology}_h{hidden}.npz"')
    too_big = grid(*small, "--out", str(tmp_path / "x"), "--cluster", cluster.address, "--set", "cpus_per_run=6",
                   env=cluster.env)
    assert too_big.returncode == 2 and "grid.cpus_per_run" in too_big.stderr and "has 5" in too_big.stderr
    assert "Traceback" not in too_big.stderr and not (tmp_path / "x").exists()
    done = grid(*small, "--out", str(tmp_path / "ray"), "--cluster", cluster.address, "--json", env=cluster.env)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["completed"] == 2
    local = grid(*small, "--out", str(tmp_path / "local"), "--quiet")
    assert local.returncode == 0, local.stderr
    assert table(tmp_path / "ray") == table(tmp_path / "local")
    for run in ("mh_h128_r0", "mh_h128_r1"):
        folder = tmp_path / "ray" / "runs" / run
        given = json.loads((folder / "grid_run.json").read_text())
        assert given["copied"] is True
        manifest = json.loads((folder / "manifest.json").read_text())
        assert manifest["status"] == "completed"
        ran = dict(zip(manifest["argv"], manifest["argv"][1:], strict=False))
        asked = dict(zip(given["argv"], given["argv"][1:], strict=False))
        assert asked["--policy"].endswith("policies/mh_h128.npz")
        # in a scratch folder, with the checkpoint shipped to the node through Ray (same bytes)
        assert ran["--out"] != asked["--out"] and ran["--policy"] != asked["--policy"] and "inputs" in ran["--policy"]
        assert manifest["config"]["policy"]["path"] == ran["--policy"]
        assert (folder / "events.jsonl").stat().st_size > 0 and (folder / "metrics.json").is_file()
    again = grid(*small, "--out", str(tmp_path / "ray"), "--cluster", cluster.address, "--json", env=cluster.env)
    assert again.returncode == 0 and json.loads(again.stdout)["ran"] == 0


@pytest.mark.slow
def test_a_node_killed_mid_grid_has_its_run_retried_and_leaves_no_process(tmp_path, ray_cluster_factory,
                                                                          grid_processes):
    cluster = ray_cluster_factory((1, 1))
    out = tmp_path / "ray"
    args = ("--mode", "twin", "--set", "seconds=120.0")
    with driver(*args, "--out", str(out), "--cluster", cluster.address, "--json", env=cluster.env) as proc:
        wait_until(lambda: len(grid_processes(out)) >= 2, proc)  # one run on each node (each has one CPU)
        cluster.cluster.remove_node(cluster.workers[1], allow_graceful=False)
        stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout)  # stdout holds the summary alone: Ray's news of the dead node went to stderr
    assert summary["completed"] == 4, summary  # the lost run started again on the surviving node
    local = grid(*args, "--out", str(tmp_path / "local"), "--jobs", "2", "--quiet")
    assert local.returncode == 0, local.stderr
    assert table(out) == table(tmp_path / "local")
    assert not grid_processes(out)


@pytest.mark.slow
def test_a_run_that_fails_on_a_node_is_recorded_with_its_log_and_ctrl_c_stops_the_rest(tmp_path,
                                                                                        ray_cluster_factory,
                                                                                        grid_processes):
    """Runs of 30 000 s episodes of random motion (minutes each here: it delivers no box, and an episode ends
    early only once every box is in): Ctrl-C must stop the running run, not wait for it, and keep the queued
    ones from starting, however late Ray's cancel comes (the grid's stop flag reaches them)."""
    cluster = ray_cluster_factory((1,), private_fs=(True,))  # stopped runs come back even from a private disk
    out = tmp_path / "ray"
    args = ("--mode", "twin", "--set", "seconds=30000.0", "--set", 'policy="random"', "--out", str(out),
            "--cluster", cluster.address)
    # PYTHONFAULTHANDLER: a driver that does not stop is made to print every thread's stack (SIGABRT) for the failure
    with driver(*args, env={**cluster.env, "PYTHONFAULTHANDLER": "1"}) as proc:
        wait_until(lambda: grid_processes(out), proc)
        os.kill(grid_processes(out)[0], signal.SIGKILL)  # the run itself dies: a failed run, not a lost node
        wait_until(lambda: list((out / "runs").glob("*/grid_stderr.txt")) and grid_processes(out), proc)
        time.sleep(3)  # the next run under way (its episode started), and its stop flag read a few times
        # one CPU, one run: a task's read of the flag must not lend its CPU to a queued run (Ray does that
        # while a task's main thread blocks in ray.get)
        assert len(grid_processes(out)) == 1, "two runs at once on a one-CPU node"
        os.killpg(proc.pid, signal.SIGINT)
        stopped = time.monotonic()
        try:
            _, stderr = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGABRT)
            _, stderr = proc.communicate(timeout=60)
            status = (out / "grid.json").read_text() if (out / "grid.json").is_file() else "no grid.json"
            pytest.fail(f"the driver was still running 120 s after Ctrl-C; grid.json: {status}\n{stderr}")
    assert time.monotonic() - stopped < 60, "the running run was waited for, not stopped"
    assert proc.returncode == 130, stderr
    assert "rerun the same command to resume" in stderr and "Traceback" not in stderr
    status = json.loads((out / "grid.json").read_text())
    assert status["status"] == "interrupted" and len(status["failed"]) == 1
    failed = out / "runs" / status["failed"][0]
    assert json.loads((failed / "grid_run.json").read_text())["node"] == "127.0.0.1"
    assert (failed / "grid_stderr.txt").is_file()
    with open(out / "results.csv", newline="") as f:
        statuses = {r["run"]: r["status"] for r in csv.DictReader(f)}
    assert statuses == {status["failed"][0]: "failed"}  # the table holds what finished, as with the local runner
    manifests = [json.loads(m.read_text()) for m in (out / "runs").glob("*/manifest.json")]
    # the stopped run's folder came back (from a node without the driver's disk), saying what happened
    assert [m["status"] for m in manifests].count("interrupted") == 1, manifests
    assert not grid_processes(out)


def test_bad_cluster_addresses_fail_before_anything_starts(tmp_path):
    for address, words in (("nowhere", "not a Ray address"), ("ray://host:99999", "not a Ray address"),
                           ("127.0.0.1:1", "nothing answers at 127.0.0.1:1")):
        done = grid("--out", str(tmp_path / "g"), "--cluster", address, timeout=60)
        assert done.returncode == 2 and words in done.stderr, done.stderr
        assert "Traceback" not in done.stderr
        if "not a Ray address" in words:
            assert "--cluster" in done.stderr
    assert not (tmp_path / "g").exists()


def test_cluster_local_starts_a_private_ray_and_stops_it(tmp_path, cmdlines):
    args = ("--mode", "twin", "--set", "seconds=4.0", "--set", "cpus_per_run=1", "--out", str(tmp_path / "g"))
    with driver(*args, "--cluster", "local", "--json") as proc:
        stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert json.loads(stdout)["completed"] == 4
    assert f"on the Ray cluster at local (1 nodes, {os.cpu_count()} CPUs)" in stderr
    # Ray names its session folder after the driver's pid: nothing of that session may outlive the driver
    session = re.compile(rf"session_[0-9_-]+_{proc.pid}\b".encode())
    deadline = time.monotonic() + 30
    while (left := [p for p in cmdlines() if session.search(p[1])]) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not left, left
