"""bench/smoke.py on fake bench scripts: it passes a good one and names each way a bench can rot."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import pytest

SMOKE = Path(__file__).resolve().parents[1] / "bench" / "smoke.py"


@pytest.fixture(scope="module")
def smoke():
    """bench/ is not a package: the checker loaded from its file."""
    spec = importlib.util.spec_from_file_location("bench_smoke", SMOKE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# A bench that prints the keys it declares, and only with --quick (the checker must pass the flag).
GOOD = """
import json, sys
KEYS = ("a", "b")
assert sys.argv[1:] == ["--quick"], sys.argv
print("progress", file=sys.stderr)
print(json.dumps({"a": 1, "b": {"nested": 2}, "extra": 3}))
"""

# Each way a bench can rot: (the script, what the checker must say about it).
FAKES = {
    "missing_key": ('KEYS = ("a", "b", "c")\nprint(\'{"a": 1}\')', "JSON lacks keys 'b', 'c'"),
    "crashes": ('KEYS = ("a",)\nraise RuntimeError("world exploded")', "exited 1: RuntimeError: world exploded"),
    "no_keys": ('print(\'{"a": 1}\')', "declares no KEYS"),
    "empty_keys": ('KEYS = ()\nprint(\'{"a": 1}\')', "declares no KEYS"),
    "computed_keys": ('KEYS = tuple("ab")\nprint(\'{"a": 1}\')', "declares no KEYS"),
    "not_json": ('KEYS = ("a",)\nprint("a = 1")', "printed no parseable JSON"),
    "chatty": ('KEYS = ("a",)\nprint("warming up")\nprint(\'{"a": 1}\')', "printed no parseable JSON"),
    "broken_syntax": ('KEYS = ("a",\nprint(1)', "does not parse"),
    "not_object": ('KEYS = ("a",)\nprint(\'["a"]\')', "not an object (list)"),
}


def write(folder: Path, name: str, text: str) -> Path:
    folder.mkdir(exist_ok=True)
    path = folder / f"{name}.py"
    path.write_text(text)
    return path


def test_a_good_bench_passes(smoke, tmp_path):
    assert smoke.check(write(tmp_path / "bench", "good", GOOD), 30) is None


@pytest.mark.parametrize("name", sorted(FAKES))
def test_each_rot_is_named(smoke, tmp_path, name):
    text, expected = FAKES[name]
    problem = smoke.check(write(tmp_path / "bench", name, text), 30)
    assert problem is not None and expected in problem


def test_a_bench_over_its_time_is_stopped(smoke, tmp_path):
    script = write(tmp_path / "bench", "slow", 'KEYS = ("a",)\nimport time\ntime.sleep(60)')
    t0 = time.perf_counter()
    assert smoke.check(script, 0.5) == "timed out after 0.5 s"
    assert time.perf_counter() - t0 < 10


# A fleet launcher in miniature: on Ctrl-C it takes a second to stop its fleet, then says so in a file.
LAUNCHER = """
import pathlib, signal, sys, time
def stop(*_):
    time.sleep(1)
    pathlib.Path(sys.argv[1]).write_text("fleet stopped")
    sys.exit(1)
signal.signal(signal.SIGINT, stop)
time.sleep(60)
"""


def test_a_timed_out_bench_lets_its_launcher_stop_its_fleet(smoke, tmp_path):
    """subprocess.run kills its child 0.25 s after its own Ctrl-C: the launcher must get Ctrl-C first."""
    launcher, mark = write(tmp_path, "launcher", LAUNCHER), tmp_path / "stopped"
    bench = write(tmp_path / "bench", "fleet", f'import subprocess, sys\nKEYS = ("a",)\n'
                  f'raise SystemExit(subprocess.run([sys.executable, {str(launcher)!r}, {str(mark)!r}]).returncode)')
    assert smoke.check(bench, 1.0) == "timed out after 1 s"
    assert mark.read_text() == "fleet stopped"


def test_a_bench_that_leaves_a_process_behind_fails(smoke, tmp_path):
    text = ('import json, subprocess, sys\nKEYS = ("a",)\n'
            'subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])\nprint(json.dumps({"a": 1}))')
    assert "left 1 process of its own running" in smoke.check(write(tmp_path / "bench", "leaky", text), 30)


def test_main_fails_naming_the_script_and_key(smoke, tmp_path, capsys):
    bench = tmp_path / "bench"
    write(bench, "good", GOOD)
    write(bench, "missing_key", FAKES["missing_key"][0])
    write(bench, "smoke", "raise SystemExit(3)")  # the checker's own name is skipped, wherever it is
    assert smoke.main(["--dir", str(bench)]) == 1
    out, err = capsys.readouterr()
    assert "good.py: ok" in out
    assert "missing_key.py: FAILED: JSON lacks keys 'b', 'c'" in err
    assert "1/2 passed" in err
    assert smoke.main(["--dir", str(bench), "good"]) == 0
    assert smoke.main(["--dir", str(tmp_path / "nothing")]) == 1


def test_jobs_run_benches_at_once(smoke, tmp_path, capsys):
    """--jobs 2: each of two benches says it started and waits for the other to have started too (one after the
    other, the first would give up and fail)."""
    bench = tmp_path / "bench"
    meet = ('import json, pathlib, sys, time\nKEYS = ("a",)\nme, other = sys.argv[0], {"one": "two", "two": "one"}\n'
            'here = pathlib.Path(me).parent\nname = pathlib.Path(me).stem\n(here / f"{name}.started").touch()\n'
            'deadline = time.monotonic() + 20\n'
            'while not (here / f"{other[name]}.started").exists():\n'
            '    assert time.monotonic() < deadline, "the other bench never started"\n    time.sleep(0.02)\n'
            'print(json.dumps({"a": 1}))')
    write(bench, "one", meet)
    write(bench, "two", meet)
    assert smoke.main(["--dir", str(bench), "--jobs", "2"]) == 0
    out, _ = capsys.readouterr()
    assert "one.py: ok" in out and "two.py: ok" in out and "2/2 passed" in out
    with pytest.raises(SystemExit) as exc:
        smoke.main(["--dir", str(bench), "--jobs", "0"])
    assert exc.value.code == 2 and "--jobs must be at least 1" in capsys.readouterr().err


def test_every_real_bench_declares_its_keys(smoke):
    """The real benches are run by `make bench-smoke`; here only their declarations are read."""
    scripts = smoke.scripts(SMOKE.parent)
    assert len(scripts) >= 8
    for script in scripts:
        assert smoke.declared_keys(script), f"{script.name} declares no KEYS"
