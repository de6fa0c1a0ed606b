"""The README's recipes run as written (shorter where long); every relative link in it and docs/ resolves."""

from __future__ import annotations

import json
import os
import queue
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from zenfleet.viz.rrd import display_missing
from zenfleet.viz.view import renderer_missing

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = REPO / "docs"
RECIPES = ("Spawn a fleet", "Inject faults live, from a second terminal", "Watch it in Rerun",
           "Stress: percolation and large fleets", "Experiments and the report")


# --- reading the README ----------------------------------------------------------------------------------


def sections(text: str) -> dict[str, str]:
    """### headings (outside code blocks) to their text."""
    out, title, lines, fenced = {}, "", [], False
    for line in text.splitlines():
        fenced ^= line.startswith("```")
        if not fenced and line.startswith("#"):
            out[title] = "\n".join(lines)
            title, lines = line.lstrip("#").strip(), []
        else:
            lines.append(line)
    out[title] = "\n".join(lines)
    return out


def commands(text: str) -> list[list[str]]:
    """Every `zenfleet ...` command of the fenced code blocks in `text` (a line, and those its trailing
    backslashes continue it onto), as argv (shell comments dropped)."""
    out, fenced, pending = [], False, ""
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif fenced and (pending or line.startswith("zenfleet ")):
            pending += line
            if pending.endswith("\\"):
                pending = pending[:-1] + " "
                continue
            out.append(shlex.split(pending, comments=True))
            pending = ""
    return out


def recipe(title: str) -> list[list[str]]:
    found = commands(sections(README.read_text())[title])
    assert found, f"the README's recipe {title!r} shows no command"
    return found


def shortened(argv: list[str], seconds: float) -> list[str]:
    """The command with an episode of at most `seconds` (added to `run` and `sim`, which default to 300 s)."""
    argv = list(argv)
    if "--seconds" in argv:
        i = argv.index("--seconds") + 1
        argv[i] = f"{min(float(argv[i]), seconds):g}"
    elif argv[1] in ("run", "sim"):
        argv += ["--seconds", f"{seconds:g}"]
    return argv


# --- running commands as a user would, from a folder of their own ----------------------------------------


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    """A user's folder: the repository's shipped policies and presets, runs/ written here."""
    for name in ("policies", "configs"):
        (tmp_path / name).symlink_to(REPO / name)
    return tmp_path


def zenfleet(argv: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    assert argv[0] == "zenfleet"
    proc = subprocess.Popen([sys.executable, "-m", "zenfleet", *argv[1:]], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        stop_group(proc)
    result = subprocess.CompletedProcess(argv, proc.returncode, out, err)
    assert result.returncode == 0, f"{shlex.join(argv)} exited {result.returncode}:\n{out[-3000:]}\n{err[-3000:]}"
    return result


def stop_group(proc: subprocess.Popen) -> None:
    """SIGKILL whatever is left of the process group `proc` leads, and reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(30)


def manifest(run: Path) -> dict:
    return json.loads((run / "manifest.json").read_text())


def only_run(runs: Path) -> Path:
    (run,) = [p for p in runs.iterdir() if p.is_dir()]
    return run


class Lines:
    """A child's stdout, line by line, waited on with a timeout."""

    def __init__(self, stream) -> None:
        self.seen: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._pump, args=(stream,), daemon=True).start()

    def _pump(self, stream) -> None:
        for line in stream:
            self._queue.put(line)
        self._queue.put(None)

    def wait_for(self, pattern: str, timeout: float = 120) -> str:
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._queue.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            self.seen.append(line)
            if re.search(pattern, line):
                return line
        raise AssertionError(f"no line matching {pattern!r}; saw:\n{''.join(self.seen[-20:])}")


# --- the recipes -------------------------------------------------------------------------------------------


def test_every_command_the_readme_shows_is_in_a_tested_recipe():
    parts = sections(README.read_text())
    shown = [c for title, text in parts.items() for c in commands(text)]
    in_recipes = [c for title in RECIPES for c in commands(parts.get(title, ""))]
    assert shown == in_recipes, "a command outside the tested recipes: add its heading to RECIPES and a test"
    for title in RECIPES:
        assert commands(parts[title]), title
    assert "make demo" in parts["Set up"] and "make test" in parts["Set up"]
    # Inline code names commands but does not hold one to copy: those are all in the blocks above.
    for span in re.findall(r"`(zenfleet [^`]+)`", README.read_text()):
        assert len(span.split()) <= 2, f"a command in inline code, not in a tested block: {span}"


def test_the_readme_is_a_front_page():
    assert len(README.read_text().splitlines()) <= 200


def test_spawn_a_fleet(workdir):
    fleet, twin = recipe("Spawn a fleet")
    assert fleet[:2] == ["zenfleet", "run"] and twin[:2] == ["zenfleet", "sim"]
    out = zenfleet(shortened(fleet, 10), workdir).stdout
    run = only_run(workdir / "runs")
    assert f"run folder: runs/{run.name}" in out and "ledger consistent" in out
    assert manifest(run)["status"] == "completed"
    for name in ("manifest.json", "metrics.json", "events.jsonl", "trajectory.csv", "timeline.csv", "maps.npz",
                 "figures/trajectories.png", "logs/robot_03.log"):
        assert (run / name).is_file(), name
    zenfleet(shortened(twin, 10), workdir)
    twin_run = next(p for p in (workdir / "runs").iterdir() if p != run)
    # the same episode in one process: the same trajectory, byte for byte
    assert (twin_run / "trajectory.csv").read_bytes() == (run / "trajectory.csv").read_bytes()


@pytest.mark.slow
def test_inject_faults_live_from_a_second_terminal(workdir):
    first, *second = recipe("Inject faults live, from a second terminal")
    scheduled = second.pop()  # the schedule one-liner, after the live commands
    assert first[:2] == ["zenfleet", "run"] and all(c[:2] == ["zenfleet", "fault"] for c in second)
    run = workdir / first[first.index("--out") + 1]
    proc = subprocess.Popen([sys.executable, "-m", "zenfleet", *shortened(first, 45)[1:]], cwd=workdir,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        terminal = Lines(proc.stdout)
        terminal.wait_for(r"^tick \d+")  # the fleet is up and ticking
        for command in second:
            zenfleet(command, workdir, timeout=60)
            if command[-2] == "kill":  # what the first terminal shows: one robot fewer, then back
                terminal.wait_for(r"robots 9\b")
            if command[-2] == "revive":
                terminal.wait_for(r"robots 10\b")
        assert proc.wait(120) == 0, "".join(terminal.seen)
    finally:
        stop_group(proc)
    assert manifest(run)["status"] == "completed"
    kinds = [json.loads(line)["kind"] for line in (run / "events.jsonl").read_text().splitlines()]
    for kind in ("robot_killed", "robot_revived"):
        assert kind in kinds, kind
    assert json.loads((run / "metrics.json").read_text())["ledger_ok"]

    zenfleet(shortened(scheduled, 24), workdir)  # tick 100 is 20 s in
    events = [json.loads(line) for line in (only_run_after(workdir / "runs", run) / "events.jsonl").read_text()
              .splitlines()]
    assert {"kind": "robot_killed", "tick": 100} in [{k: e.get(k) for k in ("kind", "tick")} for e in events]


def only_run_after(runs: Path, *known: Path) -> Path:
    (run,) = [p for p in runs.iterdir() if p.is_dir() and p not in known]
    return run


@pytest.mark.slow
def test_watch_it_in_rerun_saved_and_viewed_headless(workdir):
    spawn, save, view, shot = recipe("Watch it in Rerun")
    assert "spawn" in spawn and "save" in save and "--screenshot" in shot and "--screenshot" not in view
    zenfleet(shortened(save, 10), workdir)
    run = workdir / save[save.index("--out") + 1]
    assert (run / "recording.rrd").stat().st_size > 10_000
    missing = renderer_missing()
    if missing:
        pytest.skip(f"the screenshot needs a renderer: {missing}")
    zenfleet(shot, workdir, timeout=300)
    assert (workdir / shot[-1]).stat().st_size > 10_000


@pytest.mark.skipif(bool(display_missing()), reason=f"a native viewer window: {display_missing()}")
def test_watch_it_in_rerun_the_commands_that_open_a_window(workdir):
    spawn, save, view, _ = recipe("Watch it in Rerun")
    zenfleet(shortened(save, 4), workdir)
    for command in (shortened(spawn, 10), view):  # each opens a viewer; the test closes it
        proc = subprocess.Popen([sys.executable, "-m", "zenfleet", *command[1:]], cwd=workdir,
                                start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            deadline = time.monotonic() + 60
            while proc.poll() is None and not viewer_running(proc.pid) and time.monotonic() < deadline:
                time.sleep(0.2)
            assert viewer_running(proc.pid) or proc.returncode == 0, proc.stderr.read() if proc.stderr else ""
        finally:
            stop_group(proc)


def viewer_running(pgid: int) -> bool:
    """A Rerun viewer process in the process group (the window it opens)."""
    out = subprocess.run(["ps", "-o", "pgid=,args=", "-e"], capture_output=True, text=True).stdout
    return any(line.split(None, 1)[0] == str(pgid) and "rerun" in line.split(None, 1)[1]
               for line in out.splitlines() if line.strip())


@pytest.mark.slow
def test_stress_percolation_and_large_fleets(workdir):
    percolation, scale = recipe("Stress: percolation and large fleets")
    zenfleet(shortened(percolation, 4), workdir, timeout=900)
    out = workdir / percolation[percolation.index("--out") + 1]
    for name in ("percolation.md", "theory.csv", "comparison.csv", "dropout.png", "loss.png"):
        assert (out / name).is_file(), name
    printed = zenfleet(shortened(scale, 4), workdir, timeout=900).stdout
    assert "exponent" in printed


@pytest.mark.slow
def test_experiments_and_the_report(workdir):
    grid, report = recipe("Experiments and the report")
    zenfleet(grid, workdir, timeout=900)
    results = workdir / grid[grid.index("--out") + 1]
    assert len((results / "results.csv").read_text().splitlines()) == 5  # the header and 4 runs
    zenfleet(report, workdir, timeout=900)
    assert (workdir / report[report.index("--out") + 1] / "report.md").is_file()


# --- links ----------------------------------------------------------------------------------------------


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    return {slug(title) for title in sections(path.read_text()) if title}


PAGES = [README, *sorted(DOCS.glob("*.md"))]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(REPO)) for p in PAGES])
def test_every_relative_link_resolves(page):
    text = page.read_text()
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # code is not links
    links = re.findall(r"\[[^\]]*\]\(([^)\s]+)\)", text)
    broken = []
    for link in links:
        if re.match(r"[a-z]+:", link):
            continue  # https:, mailto:: not ours to check offline
        target, _, anchor = link.partition("#")
        path = (page.parent / target).resolve() if target else page
        if not path.exists():
            broken.append(f"{link} (no {path})")
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            broken.append(f"{link} (no heading #{anchor} in {path.name})")
    assert not broken, f"{page.name}: {broken}"


def test_the_link_check_catches_a_broken_link(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# Title\n\n## A section (here)\n\n[ok](#a-section-here) [gone](missing.md) [bad](#nope)\n")
    with pytest.raises(AssertionError, match=r"missing\.md.*#nope"):
        test_every_relative_link_resolves(page)


def test_every_docs_page_is_in_the_index():
    index = (DOCS / "README.md").read_text()
    for page in DOCS.glob("*.md"):
        if page.name != "README.md":
            assert f"]({page.name})" in index, page.name
