"""Bad input to every subcommand: exit 2, a one-line message naming the flag or key, no traceback, nothing
written and nothing started (in process for the bulk, real subprocesses for a few and for process commands)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

import zenfleet.cli
from zenfleet.comm.credentials import write_run_credentials
from zenfleet.config import load_config, save_config

REPO = Path(__file__).resolve().parents[1]
GRID_OK = '[grid]\nname = "g"\npolicy = "baseline"\ntopologies = ["ring"]\nreplicates = 1\nseconds = 2.0\n'
GRID_FILES = {
    "malformed.toml": "[grid\nname = ",
    "grid_ok.toml": GRID_OK,
    "grid_unknown.toml": GRID_OK + "bogus = 1\n",
    "grid_nan.toml": GRID_OK.replace("seconds = 2.0", "seconds = nan"),
    "grid_huge.toml": GRID_OK.replace("replicates = 1", "replicates = 1000000000000"),
    "grid_template.toml": GRID_OK.replace('policy = "baseline"', 'policy = "policies/{bogus}.npz"'),
    "grid_name.toml": GRID_OK.replace('name = "g"', 'name = "a/b"'),
    "grid_sweep.toml": GRID_OK + '[[grid.sweeps]]\nkey = "faults.packet_loss"\nvalues = [0.1, inf]\n',
}
TABLES = {
    "empty.csv": "",
    "notgrid.csv": "a,b\n1,2\n",
    "text.csv": "experiment,topology,hidden,status,score\nx,ring,128,completed,high\n",
    "results.csv": "experiment,topology,hidden,status,score\nx,ring,128,completed,1.0\n",
}


@pytest.fixture(scope="module")
def fx(tmp_path_factory) -> Path:
    """Inputs the cases read (never written to): a fleet run folder as `zenfleet run` leaves it (config.toml,
    credentials) for a fleet of 10, one whose credentials carry a bad run id, presets, grid files, tables."""
    root = tmp_path_factory.mktemp("inputs")
    for name, run_id in (("run", "r1"), ("badrun", "a/b")):
        (root / name).mkdir()
        save_config(load_config(None, ["fleet.startup_timeout_s=1"]), root / name / "config.toml")
        write_run_credentials(root / name, run_id, 10, "tcp/127.0.0.1:9")  # port 9: refused at once
    (root / "run" / "recording.rrd").write_bytes(b"")
    (root / "nan.toml").write_text("[world.robot]\nmass_kg = nan\n")
    (root / "unknown.toml").write_text("[world]\nrobots = 3\n")
    for name, text in {**GRID_FILES, **TABLES}.items():
        (root / name).write_text(text)
    (root / "list.json").write_text("[]")
    from zenfleet.policy.checkpoint import PolicyMeta, save_checkpoint, torch_weights
    from zenfleet.policy.network import init_policy

    save_checkpoint(root / "v1.npz", torch_weights(init_policy(8, 0)), PolicyMeta(hidden=8, obs_layout_version=1))
    (root / "grid_v1.toml").write_text(GRID_OK.replace('policy = "baseline"', f'policy = "{root / "v1.npz"}"'))
    # Refused by zenoh before it binds anything (an empty endpoint list would listen on the default port).
    (root / "badmode.json").write_text(json.dumps({"mode": "nonsense", "listen": {"endpoints": ["tcp/127.0.0.1:0"]}}))
    return root


R, BADRUN = "{F}/run", "{F}/badrun"
CREDS, BADCREDS = "{F}/run/zenoh/credentials", "{F}/badrun/zenoh/credentials"
# (argv with {F}: the inputs, {T}: the test's empty folder (also the working directory), text the last line names)
IN_PROCESS = [
    (["run", "--rtf", "inf"], "--rtf"),
    (["run", "--rtf", "0"], "--rtf"),
    (["run", "--seconds", "nan"], "--seconds"),
    (["run", "--seconds", "-5"], "--seconds"),
    (["run", "--external", "0-99999999999"], "--external"),
    (["run", "--external", "5-3"], "--external"),
    (["run", "--external", "10"], "--external"),
    (["run", "--external", "x"], "--external"),
    (["run", "--run-id", "a/b"], "--run-id"),
    (["run", "--out", "{T}/out/*"], "--out"),
    (["run", "--listen", "tcp/nowhere"], "--listen"),
    (["run", "--listen", "tcp/127.0.0.1:99999"], "--listen"),
    (["run", "--transport", "tls", "--tls-host", "a b"], "--tls-host"),
    (["run", "--transport", "tls", "--certs", "{T}/nocerts"], "--certs"),
    (["run", "--set", "world.n_robots=2000"], "world.n_robots"),
    (["run", "--set", "fleet.startup_timeout_s=inf"], "fleet.startup_timeout_s"),
    (["run", "--policy", "{T}/missing.npz"], "policy.path"),
    (["run", "--policy", "{F}/v1.npz", "--set", 'policy.target_box="assigned"'], "policy.target_box"),
    (["sim", "--policy", "{F}/v1.npz", "--set", 'policy.target_box="assigned"'], "policy.target_box"),
    (["sim", "--seconds", "inf"], "--seconds"),
    (["sim", "--seconds", "1e300"], "--seconds"),
    (["sim", "--seed", "-1"], "--seed"),
    (["sim", "--hidden", "100000"], "--hidden"),
    (["sim", "--topology", "star"], "--topology"),
    (["sim", "--set", "world.ctrl_dt_s=nan"], "world.ctrl_dt_s"),
    (["sim", "--set", "fleet.rtf=-inf"], "fleet.rtf"),
    (["sim", "--set", "world.lidar.n_beams=99999999999"], "world.lidar.n_beams"),
    (["sim", "--set", "world.arena.size_m=1e300"], "world.arena.size_m"),
    (["sim", "--set", "world.nope=1"], "world.nope"),
    (["sim", "--set", 'faults.schedule=[{tick = 5, action = "hang", target = "0", args = [-1.0]}]'],
     "faults.schedule.0"),
    (["sim", "--set", "train.n_envs=1024", "--set", "train.rollout_steps=100000"], "train.rollout_steps"),
    (["sim", "--config", "{F}/nan.toml"], "world.robot.mass_kg"),
    (["sim", "--config", "{F}/unknown.toml"], "world.robots"),
    (["sim", "--config", "{T}/missing.toml"], "missing.toml"),
    (["sim", "--run-id", "*"], "--run-id"),
    (["sim", "--run-id", ""], "--run-id"),
    (["sim", "--run-id", "../escape"], "--run-id"),
    (["sim", "--out", "{T}/x.y"], "--out"),
    (["train", "--steps", "-5"], "--steps"),
    (["train", "--envs", "0"], "--envs"),
    (["train", "--set", "train.gamma=nan"], "train.gamma"),
    (["train", "--set", "train.policy_lr=inf"], "train.policy_lr"),
    (["train", "--run-id", "a/b"], "--run-id"),
    (["train", "--resume", "{T}/nothing"], "--resume"),
    (["train", "--set", 'policy.path="{F}/v1.npz"', "--set", 'policy.target_box="assigned"'], "policy.target_box"),
    (["grid", "{T}/missing.toml"], "missing.toml"),
    (["grid", "{F}/malformed.toml"], "malformed.toml"),
    (["grid", "{F}/grid_unknown.toml"], "grid.bogus"),
    (["grid", "{F}/grid_nan.toml"], "grid.seconds"),
    (["grid", "{F}/grid_huge.toml"], "grid.replicates"),
    (["grid", "{F}/grid_template.toml"], "grid.policy"),
    (["grid", "{F}/grid_v1.toml", "--set", "set=['policy.target_box=\"assigned\"']"], "policy.target_box"),
    (["grid", "{F}/grid_name.toml"], "grid.name"),
    (["grid", "{F}/grid_sweep.toml"], "grid.sweeps.0.values.1"),
    (["grid", "{F}/grid_ok.toml", "--jobs", "-1"], "--jobs"),
    (["grid", "{F}/grid_ok.toml", "--set", "seconds=inf"], "grid.seconds"),
    (["grid", "{F}/grid_ok.toml", "--set", "seconds=1e300"], "grid.seconds"),
    (["grid", "{F}/grid_ok.toml", "--only", "nomatch*"], "--only"),
    (["report", "{T}/none"], "none"),
    (["report", "{F}/empty.csv"], "empty.csv"),
    (["report", "{F}/notgrid.csv"], "experiment"),
    (["report", "{F}/text.csv"], "score"),
    (["report", "{F}/results.csv", "--bootstrap", "0"], "--bootstrap"),
    (["certs", "--out", "{T}/c", "--robots", "0"], "--robots"),
    (["certs", "--out", "{T}/c", "--robots", "99999999999"], "--robots"),
    (["certs", "--out", "{T}/c", "--router-host", "bad host"], "--router-host"),
    (["certs", "--out", "{T}/c", "--name", "x" * 70], "--name"),
    (["certs", "--out", "{F}/nan.toml"], "--out"),
    (["certs", "--out", "{F}/nan.toml/sub"], "--out"),
    (["stress", "bogus"], "percolation"),
    (["stress", "percolation", "--seconds", "nan"], "--seconds"),
    (["stress", "percolation", "--sizes", "0"], "--sizes"),
    (["stress", "percolation", "--dropout", "1.5"], "--dropout"),
    (["stress", "percolation", "--loss", "nan"], "--loss"),
    (["stress", "percolation", "--jobs", "-1"], "--jobs"),
    (["stress", "percolation", "--families", "ring", "--sizes", "10", "--loss", "--dropout", "0.1",
      "--replicates", "1", "--set", "world.nope=1", "--out", "{T}/perc"], "world.nope"),
    (["stress", "scale", "--seconds", "inf"], "--seconds"),
    (["stress", "scale", "--sizes", "500"], "world.n_robots"),
    (["fault", "--run", R, "frob"], "frob"),
    (["fault", "--run", R, "loss", "nan"], "loss"),
    (["fault", "--run", R, "loss", "2"], "loss"),
    (["fault", "--run", R, "loss", "0.1", "3-3"], "3-3"),
    (["fault", "--run", R, "delay", "-1"], "delay"),
    (["fault", "--run", R, "delay", "inf"], "delay"),
    (["fault", "--run", R, "burst", "0.2", "0.5"], "burst length"),
    (["fault", "--run", R, "hang", "0", "inf"], "hang"),
    (["fault", "--run", R, "hang", "0", "-1"], "hang"),
    (["fault", "--run", R, "kill", "99"], "99"),
    (["fault", "--run", R, "kill", "9" * 30], "9" * 30),
    (["fault", "--run", R, "kill"], "kill"),
    (["fault", "--run", R, "silence", "0", "1"], "silence"),
    (["fault", "--run", R, "cut", "0-99"], "99"),
    (["fault", "--run", R, "partition", "0-4/5-999"], "999"),
    (["fault", "--run", R, "partition", "0-4/5-99999999999"], "99999999999"),
    (["fault", "--run", R, "--timeout", "nan", "status"], "--timeout"),
    (["fault", "--run", "{T}/nowhere", "status"], "nowhere"),
    (["fault", "--run", BADRUN, "status"], "run id"),
    (["config", "--set", "world.n_robots=nan"], "world.n_robots"),
    (["config", "--set", "fleet.rtf=inf"], "fleet.rtf"),
    (["config", "--set", "nope=1"], "nope"),
    (["config", "--config", "{F}/nan.toml"], "world.robot.mass_kg"),
    (["config", "--out", "{T}/no/such/dir/x.toml"], "--out"),
]
# Commands that are processes of a fleet (or open a viewer), and a few of the above end to end.
SUBPROCESS = [
    (["sim", "--seconds", "nan"], "--seconds"),
    (["run", "--rtf", "inf"], "--rtf"),
    (["run", "--external", "0-99999999999"], "--external"),
    (["grid", "{F}/malformed.toml"], "malformed.toml"),
    (["fault", "--run", R, "loss", "nan"], "loss"),
    (["router", "--config", "{T}/missing.json5"], "missing.json5"),
    (["router", "--config", "{F}/list.json"], "list.json"),
    (["router", "--config", "{F}/badmode.json"], "badmode.json"),
    (["world", "--config", "{T}/missing.toml", "--credentials", f"{CREDS}/world.json", "--run-dir", "{T}/w"],
     "missing.toml"),
    (["world", "--config", f"{R}/config.toml", "--credentials", f"{CREDS}/world.json", "--run-dir", "{T}/w"],
     "--run-dir"),
    (["world", "--config", f"{R}/config.toml", "--credentials", f"{CREDS}/world.json", "--run-dir", "{T}",
      "--steps", "-5"], "--steps"),
    (["world", "--config", f"{R}/config.toml", "--credentials", f"{BADCREDS}/world.json", "--run-dir", "{T}"],
     "run id"),
    (["robot", "--id", "99", "--config", f"{R}/config.toml", "--credentials", f"{CREDS}/robot_00.json"], "--id"),
    (["robot", "--id", "-1", "--config", f"{R}/config.toml", "--credentials", f"{CREDS}/robot_00.json"], "--id"),
    (["robot", "--id", "0", "--config", f"{R}/config.toml", "--credentials", f"{BADCREDS}/robot_00.json"],
     "run id"),
    (["view", "{T}/norun"], "norun"),
    (["view", R, "--tick", "-1", "--screenshot", "{T}/shot.png"], "--tick"),
]


def _ids(cases) -> list[str]:
    short = {"{F}/run/zenoh/credentials/": "", "{F}/badrun/zenoh/credentials/": "bad:", "{F}/run/config.toml": "cfg"}
    out = []
    for argv, _ in cases:
        text = " ".join(a if len(a) < 40 else a[:36] + "..." for a in argv)
        for long, abbreviation in short.items():
            text = text.replace(long, abbreviation)
        out.append(text)
    return out


def _fill(argv: list[str], fx: Path, tmp: Path) -> list[str]:
    return [a.replace("{F}", str(fx)).replace("{T}", str(tmp)) for a in argv]


def _tree(*roots: Path) -> set[str]:
    return {str(p) for root in roots for p in root.rglob("*")}


def _stat(pid: str) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()  # state, ppid, pgrp, session, ...
    except (OSError, IndexError):
        return None


def _processes(field: int, value: int) -> list[int]:
    """Live processes whose parent (field 1) or session (field 3) is `value`."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        stat = _stat(pid)
        if stat and stat[0] != "Z" and int(stat[field]) == value and int(pid) != value:
            found.append(int(pid))
    return found


def _assert_refused(code: int, err: str, names: str) -> None:
    lines = err.strip().splitlines()
    assert code == 2, f"exit {code}, stderr:\n{err}"
    assert "Traceback" not in err, err
    assert lines and names in lines[-1], f"the last line does not name {names!r}:\n{err}"
    assert len(lines) == 1 or lines[0].startswith("usage:"), f"more than one line:\n{err}"  # argparse: usage first


@pytest.mark.parametrize("argv,names", IN_PROCESS, ids=_ids(IN_PROCESS))
def test_bad_input_in_process(argv, names, fx, tmp_path, monkeypatch, capsys):
    import zenfleet.comm.zenoh_session as zenoh_session

    def no_session(*args, **kwargs):
        raise AssertionError("a Zenoh session was opened")

    monkeypatch.setattr(zenoh_session, "Bus", no_session)
    monkeypatch.chdir(tmp_path)  # the default runs/ folder would land here
    before, children = _tree(fx, tmp_path), _processes(1, os.getpid())
    try:
        code = zenfleet.cli.main(_fill(argv, fx, tmp_path))
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    _assert_refused(code, capsys.readouterr().err, names)
    assert _tree(fx, tmp_path) == before  # nothing written
    assert _processes(1, os.getpid()) == children  # nothing started


@pytest.mark.parametrize("argv,names", SUBPROCESS, ids=_ids(SUBPROCESS))
def test_bad_input_in_a_subprocess(argv, names, fx, tmp_path):
    before = _tree(fx, tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "zenfleet", *_fill(argv, fx, tmp_path)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        _, err = proc.communicate(timeout=20)
    finally:
        left = _processes(3, proc.pid)  # its session: anything it started and left behind
        if proc.poll() is None or left:
            os.killpg(proc.pid, 9)
            proc.wait()
    assert not left, f"processes left behind: {left}"
    _assert_refused(proc.returncode, err, names)
    assert _tree(fx, tmp_path) == before


def test_every_command_is_swept():
    cases = Counter(argv[0] for argv, _ in IN_PROCESS + SUBPROCESS)
    assert set(cases) == set(zenfleet.cli.COMMANDS) and min(cases.values()) >= 2, cases
