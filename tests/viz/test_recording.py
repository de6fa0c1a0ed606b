"""Rerun recordings of runs read back, figures after a run, and a screenshot in a headless viewer."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from zenfleet.viz.rrd import read_recording, rerun_binary
from zenfleet.viz.view import renderer_missing

FAULTS = 'faults.schedule=[{tick = 20, action = "cut", target = "3-8"}, {tick = 30, action = "kill", target = "2"}]'


def _rows(reader, entity: str) -> list[int]:
    """The `tick` of every row logged to `entity` (temporal data only)."""
    ticks = []
    for chunk in reader.stream().filter(content=entity, is_static=False):
        batch = chunk.to_record_batch()
        if "tick" in batch.schema.names:
            ticks += batch.column("tick").to_pylist()
    return ticks


def _texts(reader, entity: str = "/events") -> list[str]:
    out = []
    for chunk in reader.stream().filter(content=entity, is_static=False):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith("TextLog:text"):
                out += [t for row in batch.column(name).to_pylist() for t in (row if isinstance(row, list) else [row])]
    return out


@pytest.fixture(scope="module")
def twin_run(tmp_path_factory, zenfleet_cli):
    run = tmp_path_factory.mktemp("viz") / "sim"
    out = zenfleet_cli("sim", "--seconds", "10", "--viz", "save", "--out", str(run), "--set", FAULTS)
    assert out.returncode == 0, out.stderr
    return run


def test_the_twin_recording_has_robots_graph_metrics_maps_and_faults(twin_run):
    reader = read_recording(twin_run / "recording.rrd")
    assert [(e.application_id, e.recording_id) for e in reader.recordings()] == [("zenfleet", "sim")]
    paths = {str(p) for p in reader.store().schema().entity_paths()}
    for i in range(10):
        assert f"/world/robots/{i}" in paths and f"/maps/robot_{i}" in paths
        assert sorted(_rows(reader, f"/world/robots/{i}")) == list(range(50))  # one pose row per tick
    assert {"/world/comm/delivered", "/world/comm/dropped", "/arena/walls", "/maps/ground_truth", "/world/boxes",
            "/world/lidar"} <= paths
    assert {f"/metrics/{m}" for m in ("transport", "map_accuracy", "energy_j", "score", "messages_delivered")} <= paths
    assert sorted(_rows(reader, "/world/trails")) == list(range(50))  # the newest segments only, a row per tick
    assert sorted(_rows(reader, "/world/lidar")) == list(range(0, 50, 5))  # every lidar_every_ticks
    texts = _texts(reader)
    assert any("fault" in t and "cut" in t for t in texts) and any("robot_killed" in t for t in texts)
    assert _rows(reader, "/world/events")  # fault markers


def test_figures_are_written_and_not_blank(twin_run):
    import matplotlib.image as mpimg

    for name in ("trajectories", "maps", "metrics"):
        img = mpimg.imread(twin_run / "figures" / f"{name}.png")
        assert img.shape[0] > 300 and img.shape[1] > 300 and img.std() > 0.05, name


def test_a_screenshot_of_the_recording_is_not_blank(twin_run, tmp_path, repo):
    reason = renderer_missing()
    if reason:
        pytest.skip(f"the headless viewer cannot draw here: {reason}")
    import matplotlib.image as mpimg

    png = tmp_path / "shot.png"
    out = subprocess.run([sys.executable, "-m", "zenfleet", "view", str(twin_run), "--screenshot", str(png),
                          "--tick", "40"], capture_output=True, text=True, cwd=repo, timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    img = mpimg.imread(png)
    assert img.shape[:2] == (1080, 1920)
    gray = img[..., :3].mean(axis=2)
    assert gray.std() > 0.05 and len(np.unique((gray * 255).astype(int))) > 50  # drawn, not a blank frame


@pytest.mark.slow
def test_a_fleet_run_leaves_one_recording_from_every_process(tmp_path, zenfleet_cli):
    run = tmp_path / "fleet"
    schedule = ('faults.schedule=[{tick = 10, action = "cut", target = "1-3"}, '
                '{tick = 20, action = "kill", target = "2"}]')
    out = zenfleet_cli("run", "--seconds", "6", "--viz", "save", "--out", str(run), "--quiet", "--json",
                       "--set", "world.n_robots=4", "--set", schedule)
    assert out.returncode == 0, out.stderr
    assert not (run / "viz").exists()  # the per-process parts were merged away
    reader = read_recording(run / "recording.rrd")
    assert [e.recording_id for e in reader.recordings()] == ["fleet"]
    paths = {str(p) for p in reader.store().schema().entity_paths()}
    for i in range(4):
        assert sorted(_rows(reader, f"/world/robots/{i}")) == list(range(30))  # the world logs every robot's pose
        assert f"/maps/robot_{i}" in paths and f"/robots/{i}/received/delivered" in paths  # from robot processes
    texts = _texts(reader)
    assert any("cut" in t for t in texts) and any("robot_killed" in t for t in texts)
    assert (run / "figures" / "maps.png").is_file() and (run / "timeline.csv").is_file()


@pytest.mark.slow
def test_connect_streams_to_a_running_hub(tmp_path, zenfleet_cli):
    from zenfleet.proc import free_port
    from zenfleet.viz.rrd import grpc_url, stop, wait_listening

    port = free_port()
    saved = tmp_path / "hub.rrd"
    hub = subprocess.Popen([rerun_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port),
                            "--save", str(saved)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True)
    try:
        assert wait_listening(hub, port, 60) is None  # --viz connect checks that something listens
        out = zenfleet_cli("sim", "--seconds", "4", "--viz", "connect", grpc_url(port), "--out", str(tmp_path / "r"),
                           "--no-figures")
        assert out.returncode == 0, out.stderr
    finally:
        stop(hub)
    reader = read_recording(saved)
    assert sorted(_rows(reader, "/world/robots/0")) == list(range(20))
    assert not (tmp_path / "r" / "recording.rrd").exists()


def test_bad_viz_options_fail_naming_the_key(tmp_path, zenfleet_cli):
    out = zenfleet_cli("sim", "--viz", "connect", "--runs-dir", str(tmp_path))
    assert out.returncode == 2 and "viz.url" in out.stderr and out.stderr.count("\n") == 1
    out = zenfleet_cli("sim", "--viz", "hologram", "--runs-dir", str(tmp_path))
    assert out.returncode == 2 and "viz.mode" in out.stderr and "hologram" in out.stderr
    assert shutil.which(rerun_binary())


def test_view_merges_the_parts_a_killed_launcher_left(tmp_path):
    from zenfleet.viz.recorder import RobotRecorder
    from zenfleet.viz.view import recording_of

    run = tmp_path / "run"
    for robot in range(2):
        rec = RobotRecorder("killed", 2, robot, save_path=run / "viz" / f"robot_{robot:02d}.rrd")
        for tick in range(3):
            rec.at(tick, tick * 0.2)
            rec.received(tick, tick * 0.2, delivered=robot + 1, dropped=0)
        rec.close()
    path = recording_of(str(run))
    assert path == run / "recording.rrd"
    reader = read_recording(path)
    for robot in range(2):
        assert sorted(_rows(reader, f"/robots/{robot}/received/delivered")) == [0, 1, 2]
    with pytest.raises(FileNotFoundError, match="--viz save"):
        recording_of(str(tmp_path / "nothing"))
