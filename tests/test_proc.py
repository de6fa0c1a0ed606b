"""zenfleet.proc: a fleet child's tie to its launcher (PR_SET_PDEATHSIG), in real child processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from zenfleet.proc import SUPERVISOR_ENV, Stop, StopSignals

CHILD = "import signal; from zenfleet.proc import die_with_supervisor; print(die_with_supervisor(signal.SIGTERM))"


def _run(env_pid: str | None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != SUPERVISOR_ENV}
    if env_pid is not None:
        env[SUPERVISOR_ENV] = env_pid
    return subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=env, timeout=60)


def test_a_process_not_started_by_a_launcher_is_not_tied_to_anything():
    out = _run(None)
    assert out.returncode == 0 and out.stdout.strip() == "None"


def test_a_child_of_its_launcher_is_tied_to_it_and_goes_on():
    out = _run(str(os.getpid()))  # this test process is the child's parent: the launcher
    assert out.returncode == 0 and out.stdout.strip() == str(os.getpid())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_child_whose_launcher_is_already_gone_gets_the_signal_at_once():
    out = _run("1")  # pid 1 is not its parent: as if the launcher had died before the child started
    assert out.returncode == -signal.SIGTERM and out.stdout == ""


def test_the_first_stop_signal_raises_later_ones_are_ignored_and_check_raises_again():
    previous = signal.getsignal(signal.SIGUSR2)
    try:
        stops = StopSignals([signal.SIGUSR2])
        stops.check()  # nothing yet
        with pytest.raises(Stop, match="SIGUSR2"):
            os.kill(os.getpid(), signal.SIGUSR2)
        os.kill(os.getpid(), signal.SIGUSR2)  # a second: the clean-up the first started goes on
        assert stops.signal == signal.SIGUSR2
        with pytest.raises(Stop):  # a loop's check: in case the first raise was swallowed somewhere
            stops.check()
    finally:
        signal.signal(signal.SIGUSR2, previous)
