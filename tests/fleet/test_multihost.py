"""Robots on other hosts: network namespaces joined by veth pairs stand for three machines.

Host A runs the launcher (router, world, robots 0-4) listening on tls/0.0.0.0; host B runs robots 5-7 and host
C robots 8-9, each with `zenfleet robot --connect tls/<A's address on its link>`. The episode must be the same
as the one-host TCP run of the seed, and the ACL must hold across hosts: a robot hears only its neighbours,
publishes only as itself, and a certificate of another authority is refused. Needs root and `ip netns` (as in
CI here); skipped elsewhere."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from zenfleet.comm import keys
from zenfleet.comm.certs import create_authority, issue

REPO = Path(__file__).resolve().parents[2]
PORT = 7447
ARGS = ["--seconds", "6", "--topology", "ring", "--seed", "5", "--no-figures", "--quiet", "--json"]


def _sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True)


def _probe_netns() -> None:
    probe = f"zfprobe{os.getpid() % 100000}"
    _sh("ip", "netns", "add", probe)
    _sh("ip", "netns", "del", probe)


pytestmark = pytest.mark.slow


@pytest.fixture(autouse=True, scope="module")
def _needs_netns(netns_problem) -> None:
    why = netns_problem(os.geteuid(), shutil.which("ip"), _probe_netns)
    if why is not None:
        pytest.skip(why)


@contextlib.contextmanager
def hosts():
    """Namespaces A, B, C; links A-B (10.77.1.0/24) and A-C (10.77.2.0/24). Yields {name: namespace}."""
    tag = str(os.getpid() % 100000)
    ns = {h: f"zf{h}{tag}" for h in "ABC"}
    try:
        for name in ns.values():
            _sh("ip", "netns", "add", name)
            _sh("ip", "-n", name, "link", "set", "lo", "up")
        for peer, subnet in (("B", 1), ("C", 2)):
            a_end, p_end = f"va{peer}{tag}", f"v{peer}a{tag}"
            _sh("ip", "link", "add", a_end, "type", "veth", "peer", "name", p_end)
            _sh("ip", "link", "set", a_end, "netns", ns["A"])
            _sh("ip", "link", "set", p_end, "netns", ns[peer])
            _sh("ip", "-n", ns["A"], "addr", "add", f"10.77.{subnet}.1/24", "dev", a_end)
            _sh("ip", "-n", ns[peer], "addr", "add", f"10.77.{subnet}.2/24", "dev", p_end)
            _sh("ip", "-n", ns["A"], "link", "set", a_end, "up")
            _sh("ip", "-n", ns[peer], "link", "set", p_end, "up")
        yield ns
    finally:
        for name in ns.values():
            pids = subprocess.run(["ip", "netns", "pids", name], capture_output=True, text=True).stdout.split()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(int(pid), signal.SIGKILL)
            subprocess.run(["ip", "netns", "del", name], capture_output=True)


def in_ns(ns: str, *cmd: str, **kw) -> subprocess.Popen:
    env = os.environ | {"PYTHONPATH": str(REPO), "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.Popen(["ip", "netns", "exec", ns, *cmd], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


def _hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def probe(ns: str, creds: Path, connect: str, sub=(), put=None, seconds=4.0) -> subprocess.Popen:
    cmd = [sys.executable, "tests/fleet/netns_probe.py", "--credentials", str(creds), "--connect", connect,
           "--seconds", str(seconds)]
    if sub:
        cmd += ["--sub", *sub]
    if put:
        cmd += ["--put", put]
    return in_ns(ns, *cmd)


def test_a_tls_fleet_across_three_hosts(tmp_path, stop_group, wait_for):
    lone = subprocess.run([sys.executable, "-m", "zenfleet", "run", *ARGS, "--out", str(tmp_path / "one")],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert lone.returncode == 0, lone.stderr
    run = tmp_path / "multi"
    procs = []
    with hosts() as ns:
        try:
            launcher = in_ns(ns["A"], sys.executable, "-m", "zenfleet", "run", *ARGS, "--out", str(run),
                             "--transport", "tls", "--listen", f"tls/0.0.0.0:{PORT}", "--tls-host", "10.77.1.1",
                             "--tls-host", "10.77.2.1", "--external", "5-9")
            procs.append(launcher)
            world_log = run / "logs" / "world.log"
            wait_for(lambda: world_log.exists() and "READY" in world_log.read_text(), 120, "the world", launcher)
            for i in range(5, 10):
                host, subnet = ("B", 1) if i <= 7 else ("C", 2)
                procs.append(in_ns(ns[host], sys.executable, "-m", "zenfleet", "robot", "--id", str(i), "--config",
                                   str(run / "config.toml"), "--credentials",
                                   str(run / "zenoh" / "credentials" / f"robot_{i:02d}.json"),
                                   "--connect", f"tls/10.77.{subnet}.1:{PORT}"))
            out, err = launcher.communicate(timeout=300)
            assert launcher.returncode == 0, err[-3000:]
            for p in procs[1:]:
                p.wait(30)
                assert p.returncode == 0
        finally:
            for p in procs:
                stop_group(p)
        # the same episode as on one host over TCP
        assert _hash(run / "trajectory.csv") == _hash(tmp_path / "one" / "trajectory.csv")
        metrics = json.loads((run / "metrics.json").read_text())
        assert metrics["reports_missing"] == [] and metrics["ledger_ok"] and metrics["tick"] == 30

        # the ACL across hosts: a router of the same run config on host A, probes on B and C
        router = in_ns(ns["A"], sys.executable, "-m", "zenfleet", "router", "--config",
                       str(run / "zenoh" / "router.json5"))
        try:
            line = router.stdout.readline()
            assert line.startswith("READY router tls/0.0.0.0"), line
            rid = json.loads((run / "manifest.json").read_text())["run_id"]
            creds = run / "zenoh" / "credentials"
            b, c = f"tls/10.77.1.1:{PORT}", f"tls/10.77.2.1:{PORT}"
            # robot 5 on B listens to its ring neighbours 4 and 6 and to a stranger, 0
            listener = probe(ns["B"], creds / "robot_05.json", b,
                             sub=[keys.comm(rid, 4), keys.comm(rid, 6), keys.comm(rid, 0)], seconds=6)
            time.sleep(1.0)  # the listener's subscriptions reach the router first (absence is the point)
            talkers = [probe(ns["C"], creds / "robot_04.json", c, put=keys.comm(rid, 4)),
                       probe(ns["C"], creds / "robot_00.json", c, put=keys.comm(rid, 0)),
                       probe(ns["C"], creds / "robot_08.json", c, put=keys.comm(rid, 6))]  # 8 spoofing 6
            results = [json.loads(p.communicate(timeout=60)[0]) for p in talkers]
            heard = json.loads(listener.communicate(timeout=60)[0])
            assert all(r["opened"] for r in results) and heard["opened"], (results, heard)
            assert heard["received"].get(keys.comm(rid, 4), 0) > 0  # a neighbour on another host: delivered
            assert keys.comm(rid, 0) not in heard["received"]  # not a neighbour: nothing
            assert keys.comm(rid, 6) not in heard["received"]  # robot 8 publishing as 6: dropped
            # a certificate of another authority, from host B: refused
            key, ca = create_authority(tmp_path / "evil", "evil")
            issue(tmp_path / "evil", "evil", "robot_05", key, ca)
            forged = json.loads((creds / "robot_05.json").read_text())
            forged.update(cert_pem=(tmp_path / "evil" / "robot_05.pem").read_text(),
                          key_pem=(tmp_path / "evil" / "robot_05.key").read_text())
            (tmp_path / "forged.json").write_text(json.dumps(forged))
            refused = json.loads(probe(ns["B"], tmp_path / "forged.json", b, seconds=1).communicate(timeout=60)[0])
            assert not refused["opened"], refused
        finally:
            stop_group(router)
