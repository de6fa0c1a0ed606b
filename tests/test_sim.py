"""The end-of-run "next:" lines (zenfleet.sim.next_steps): what they suggest from what a run folder holds."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

from zenfleet.sim import NEXT_INDENT, NEXT_LINE_CHARS, next_steps, rerun_command


@pytest.fixture
def run_folder(tmp_path, monkeypatch):
    """make(recording, figures): runs/<id> (relative, as by default) holding recording.rrd and figures/*.png,
    or not."""
    monkeypatch.chdir(tmp_path)

    def make(recording: bool, figures: bool) -> Path:
        path = Path("runs") / f"20261221-234546-run-s0-{int(recording)}{int(figures)}aa"
        path.mkdir(parents=True)
        if recording:
            (path / "recording.rrd").write_bytes(b"")
        if figures:
            (path / "figures").mkdir()
            for name in ("trajectories.png", "maps.png", "metrics.png"):
                (path / "figures" / name).write_bytes(b"")
        return path

    return make


def _commands(lines: list[str]) -> list[list[str]]:
    """The zenfleet commands the lines give, as words."""
    return [shlex.split(line[line.index("zenfleet "):]) for line in lines if "zenfleet " in line]


def _short(lines: list[str]) -> None:
    assert lines and all(len(NEXT_INDENT + line) < NEXT_LINE_CHARS for line in lines), lines


def test_a_fleet_run_with_recording_and_figures(run_folder):
    run = run_folder(recording=True, figures=True)
    lines = next_steps(run, ["run", "--seconds", "4", "--out", str(run)], n_robots=10, mode="realtime")
    _short(lines)
    commands = _commands(lines)
    assert ["zenfleet", "view", str(run)] in commands
    assert not any("--viz" in c for c in commands)  # it has a recording: nothing to record again
    first, *rest = next(line for line in lines if line.startswith("figures:")).split()[1:]
    assert Path(first).parent == run / "figures"
    assert {Path(first).name, *rest} == {"trajectories.png", "maps.png", "metrics.png"}
    fault = next(c for c in commands if c[1] == "fault")
    assert fault[2] == "--run" and fault[4:] == ["kill", "3"]


def test_a_sim_without_recording_or_figures_says_how_to_record_it(run_folder):
    run = run_folder(recording=False, figures=False)
    lines = next_steps(run, ["sim", "--seconds", "4", "--topology", "ring", "--run-id", "x", "--viz", "none"],
                       n_robots=10)
    _short(lines)
    commands = _commands(lines)
    assert ["zenfleet", "sim", "--seconds", "4", "--topology", "ring", "--viz", "save"] in commands  # no --run-id
    assert not any(c[1] in ("view", "fault") for c in commands) and not any("figures" in line for line in lines)
    assert ["zenfleet", "sim", "--seconds", "4", "--topology", "ring", "--viz", "none", "--set",
            "faults.packet_loss=0.2"] in commands  # the twin takes faults from its config only


def test_a_lockstep_fleet_of_two_gets_realtime_and_a_robot_it_has(run_folder):
    run = run_folder(recording=False, figures=True)
    lines = next_steps(run, ["run", "--mode", "lockstep", "--set", "world.n_robots=2"], n_robots=2)
    _short(lines)
    commands = _commands(lines)
    assert ["zenfleet", "run", "--mode", "lockstep", "--set", "world.n_robots=2", "--viz", "save"] in commands
    assert ["zenfleet", "run", "--set", "world.n_robots=2", "--mode", "realtime"] in commands  # time to type
    assert next(c for c in commands if c[1] == "fault")[4:] == ["kill", "1"]


@pytest.mark.parametrize("status", ["interrupted", "failed", "invalid"])
def test_a_run_that_did_not_finish_gets_only_what_its_folder_holds(run_folder, status):
    assert next_steps(run_folder(recording=False, figures=False), ["run"], n_robots=3, status=status) == []
    lines = next_steps(run_folder(recording=True, figures=False), ["run"], n_robots=3, status=status)
    assert [c[1] for c in _commands(lines)] == ["view"]


def test_a_long_command_becomes_the_flags_to_add(run_folder):
    run = run_folder(recording=False, figures=False)
    argv = ["sim", *(f for i in range(10) for f in ("--set", f"world.lidar.noise_std_m=0.0{i}"))]
    lines = next_steps(run, argv, n_robots=10)
    _short(lines)
    assert "add --viz save to the command" in lines[0]


def test_the_rerun_leaves_out_the_folder_json_and_replaced_flags():
    argv = ["run", "--out=/tmp/a", "--ou", "/tmp/b", "--json", "--viz", "connect", "rerun+http://h:9876", "--quiet"]
    assert rerun_command(argv, "--viz", "save") == "zenfleet run --quiet --viz save"
    assert rerun_command(["sim", "--set", 'policy.kind="random"'], "--viz", "save") == \
        "zenfleet sim --set 'policy.kind=\"random\"' --viz save"
