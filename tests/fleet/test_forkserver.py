"""The robots' fork server: a forked robot is the launcher's child in its own process group, with its own
command line, streams and exit status; when the server is gone, robots start as plain processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from zenfleet.comm import keys
from zenfleet.comm.acl import robot_subject
from zenfleet.fleet.children import Children
from zenfleet.fleet.forkserver import ForkedProcess, can_fork

pytestmark = pytest.mark.skipif(not can_fork(), reason="the fork server needs Linux (pidfds)")
READY_S = 60.0


def test_fork_server_detection_tries_a_pidfd(monkeypatch):
    assert can_fork() == (sys.platform.startswith("linux") and hasattr(os, "pidfd_open"))

    def refused(pid):  # a kernel before 5.3, or a seccomp filter: the call exists and fails
        raise OSError(38, "Function not implemented")

    monkeypatch.setattr(os, "pidfd_open", refused)
    assert not can_fork()


@pytest.fixture
def children(tmp_path):
    kids = Children(tmp_path / "logs")
    kids.start_forkserver()
    kids.await_forkserver(READY_S)
    assert kids.forkserver is not None, (tmp_path / "logs" / "forkserver.log").read_text()
    yield kids
    kids.stop_forkserver()
    kids.stop_all(grace_s=2.0)


def _lines(kids: Children, name: str, until_exit_s: float) -> list[str]:
    child = kids.children[name]
    child.proc.wait(until_exit_s)
    kids.poll_lines(0.5)
    return child.lines


def test_a_forked_command_has_its_output_and_exit_status(children):
    child = children.spawn("robot_00", ["robot", "--help"])
    assert isinstance(child.proc, ForkedProcess)
    assert os.getpgid(child.pid) == child.pid  # its own group before we heard its pid (not yet reaped)
    assert any(line.startswith("usage: zenfleet robot") for line in _lines(children, "robot_00", 30))
    assert child.proc.returncode == 0
    bad = children.spawn("robot_01", ["robot", "--id", "x"])
    assert bad.proc.wait(30) == 2  # argparse's usage error, as for a spawned process
    assert "invalid int value" in bad.log_path.read_text()


def test_a_forked_robot_is_the_launchers_child_in_its_own_group(children, tmp_path, zenoh):
    run, n = "forked", 3
    config = tmp_path / "config.toml"
    config.write_text(f'[world]\nn_robots = {n}\n\n[topology]\nname = "fc"\n')
    with zenoh.router(run, ~np.eye(n, dtype=bool), tmp_path) as router:
        watcher = router.bus("operator")
        watcher.watch_alive(keys.alive(run, 1))
        child = children.spawn("robot_01", ["robot", "--id", "1", "--config", str(config), "--credentials",
                                            str(router.credential_files[robot_subject(1)])])
        deadline = time.monotonic() + READY_S
        while (m := watcher.get(max(0.0, deadline - time.monotonic()))) is not None and m.kind != "alive":
            pass
        assert m is not None, child.log_path.read_text()
        pid = child.pid
        status = dict(line.split(":\t", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
        assert int(status["PPid"]) == os.getpid()  # re-parented to us (a child subreaper): we reap it
        assert os.getpgid(pid) == pid and os.getsid(pid) == pid
        assert status["Name"].strip() == "zf-robot-1"
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        assert cmdline[cmdline.index(b"--id") + 1] == b"1"
        children.signal("robot_01", signal.SIGKILL)
        assert child.proc.wait(10) == -signal.SIGKILL


def test_robots_start_as_plain_processes_once_the_server_is_gone(children):
    children.forkserver.proc.kill()
    children.forkserver.proc.wait(10)
    child = children.spawn("robot_00", ["robot", "--help"])
    assert isinstance(child.proc, subprocess.Popen) and children.forkserver is None
    assert any(line.startswith("usage: zenfleet robot") for line in _lines(children, "robot_00", 60))
