"""Soak: fleet runs back to back leave no process, listening port or temporary file behind, and the world's
memory does not grow from run to run."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

RUNS = 12  # enough for the first five runs and the last five to be apart


def _listening_ports() -> set[int]:
    """TCP ports in LISTEN state on this host (IPv4 and IPv6)."""
    ports = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if fields[3] == "0A":  # TCP_LISTEN
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


def _fleet_processes(root: Path, alive: Callable[[int], bool]) -> list[int]:
    """Live processes whose command line names a run folder under root."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if str(root).encode() in cmdline and alive(int(entry.name)):
            out.append(int(entry.name))
    return out


def _world_peak_rss_mb(run: Path) -> float:
    text = (run / "logs" / "world.log").read_text()
    at = text.find("RESOURCES {")
    if at >= 0:  # the launcher copies the world's stdout lines into the same log: read the object alone
        return json.JSONDecoder().raw_decode(text, at + len("RESOURCES "))[0]["peak_rss_mb"]
    raise AssertionError(f"no RESOURCES line in {run / 'logs' / 'world.log'}")


def test_twelve_runs_back_to_back_leave_nothing_behind(tmp_path, fleet, zenfleet_cli):
    tmp = Path(tempfile.gettempdir())
    temp_before = set(os.listdir(tmp))
    rss, ports = [], []
    for k in range(RUNS):
        run = tmp_path / f"run{k:02d}"
        out = zenfleet_cli("run", "--seconds", "2", "--seed", str(k), "--set", "world.n_robots=3", "--quiet",
                           "--no-figures", "--out", str(run), timeout=120)
        assert out.returncode == 0, out.stderr
        manifest = json.loads((run / "manifest.json").read_text())
        assert manifest["status"] == "completed"
        assert not any(fleet.alive(p["pid"]) for p in manifest["all_processes"]), f"run {k} left a process"
        port = int(manifest["router_endpoint"].rsplit(":", 1)[1])
        ports.append(port)
        rss.append(_world_peak_rss_mb(run))
    assert _fleet_processes(tmp_path, fleet.alive) == []
    assert not set(ports) & _listening_ports(), "a router port is still listening"
    # Temporary files: nothing new in the system's temporary folder but pytest's own (tmp_path lives there).
    new = {name for name in set(os.listdir(tmp)) - temp_before if not name.startswith("pytest-of-")}
    assert new == set(), new
    print(f"world peak RSS per run (MB): {rss}")
    first, last = sum(rss[:5]) / 5, sum(rss[-5:]) / 5
    assert last <= first * 1.05 + 2.0, (first, last)  # no growth from run to run, beyond noise
