"""A missing display, Vulkan driver or listening viewer: told before anything starts, in one line naming the option."""

from __future__ import annotations

import re
import signal
import socket
import sys

import pytest

from zenfleet.config import load_config
from zenfleet.proc import free_port
from zenfleet.viz import rrd
from zenfleet.viz.session import ViewerUnavailable, VizPlan
from zenfleet.viz.view import main as view_main
from zenfleet.viz.view import renderer_missing, vulkan_drivers

LINUX = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="displays and Vulkan drivers as on Linux")
ICD = '{"file_format_version": "1.0.0", "ICD": {"library_path": "libvulkan_lvp.so", "api_version": "1.3.0"}}'


@LINUX
def test_the_vulkan_driver_search_finds_manifests_where_the_loader_looks(tmp_path):
    empty, drivers = tmp_path / "empty", tmp_path / "drivers"
    empty.mkdir()
    drivers.mkdir()
    (drivers / "lvp_icd.x86_64.json").write_text(ICD)
    (drivers / "notes.txt").write_text("not a manifest")
    # VK_DRIVER_FILES replaces the loader's search: an empty folder there means no driver on any machine.
    assert vulkan_drivers({"VK_DRIVER_FILES": str(empty)}) == []
    assert "no Vulkan driver" in renderer_missing({"VK_DRIVER_FILES": str(empty)})
    assert "no Vulkan driver" in renderer_missing({"VK_ICD_FILENAMES": str(tmp_path / "gone.json")})
    found = [drivers / "lvp_icd.x86_64.json"]
    assert vulkan_drivers({"VK_DRIVER_FILES": str(drivers)}) == found  # a folder
    assert vulkan_drivers({"VK_ICD_FILENAMES": f"{tmp_path / 'gone.json'}:{found[0]}"}) == found  # a file list
    assert found[0] in vulkan_drivers({"VK_DRIVER_FILES": str(empty), "VK_ADD_DRIVER_FILES": str(drivers)})
    assert renderer_missing({"VK_DRIVER_FILES": str(drivers)}) is None
    share = tmp_path / "share"
    (share / "vulkan" / "icd.d").mkdir(parents=True)
    (share / "vulkan" / "icd.d" / "mesa.json").write_text(ICD)
    assert share / "vulkan" / "icd.d" / "mesa.json" in vulkan_drivers({"HOME": str(tmp_path),
                                                                        "XDG_DATA_DIRS": str(share)})
    # Another backend than Vulkan asks nothing of the Vulkan loader.
    assert renderer_missing({"VK_DRIVER_FILES": str(empty), "WGPU_BACKEND": "gl"}) is None


@LINUX
def test_a_screenshot_without_a_vulkan_driver_is_a_one_line_error(tmp_path, tiny_recording, headless, zenfleet_cli):
    rec = tiny_recording(tmp_path / "tiny.rrd")
    (tmp_path / "empty").mkdir()
    png = tmp_path / "shot.png"
    env = headless.env(VK_DRIVER_FILES=str(tmp_path / "empty"))
    out = zenfleet_cli("view", str(rec), "--screenshot", str(png), env=env, timeout=60)
    assert out.returncode == 1
    assert out.stderr.startswith("zenfleet view: --screenshot: no Vulkan driver") and out.stderr.count("\n") == 1
    assert "mesa-vulkan-drivers" in out.stderr and not png.exists()


@pytest.mark.parametrize("args, named", [
    ([], "run"),
    (["RUN", "--tick", "x", "--screenshot", "a.png"], "--tick"),
    (["RUN", "--tick", "3"], "--tick"),
    (["RUN", "--screenshot", "a.png", "--tick", "-1"], "--tick"),
    (["RUN", "--screenshot", "shot.jpg"], "--screenshot"),
    (["RUN", "--screenshot", "no/such/folder/a.png"], "--screenshot"),
    (["RUN", "--screenshot", "a.png", "--web"], "--web"),
    (["RUN", "--frobnicate"], "--frobnicate"),
    (["nowhere"], "--viz save"),
    (["config.toml"], "not a Rerun recording"),
])
def test_bad_view_arguments_exit_2_with_one_line_naming_them(tmp_path, monkeypatch, capsys, args, named,
                                                             tiny_recording):
    monkeypatch.chdir(tmp_path)
    tiny_recording(tmp_path / "RUN" / "recording.rrd")
    (tmp_path / "config.toml").write_text("")
    assert view_main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("zenfleet view: ") and err.count("\n") == 1 and named in err, err


@LINUX
def test_view_without_a_display_points_to_the_web_viewer(tmp_path, monkeypatch, capsys, headless, tiny_recording):
    for key in headless.NO_DISPLAY:
        monkeypatch.delenv(key, raising=False)
    assert view_main([str(tiny_recording(tmp_path / "tiny.rrd"))]) == 1
    err = capsys.readouterr().err
    assert "no display" in err and "--web" in err and err.count("\n") == 1


@LINUX
def test_spawn_needs_a_display_and_says_so_before_starting_anything(tmp_path, monkeypatch, headless):
    cfg = load_config(None, ['viz.mode="spawn"'])
    for key in headless.NO_DISPLAY:
        monkeypatch.delenv(key, raising=False)
    with pytest.raises(ViewerUnavailable, match=r"^--viz spawn: no display .*--viz save"):
        VizPlan.check(cfg)
    plan = VizPlan(cfg, tmp_path)
    with pytest.raises(ViewerUnavailable, match="--viz spawn"):
        plan.start()
    assert plan.proc is None and not plan.started
    assert plan.finish() is None  # nothing to report for a viewer that never was
    monkeypatch.setenv("DISPLAY", ":0")
    VizPlan.check(cfg)  # the check starts nothing: with a display named, nothing is wrong yet


def test_connect_to_an_address_where_nothing_listens_fails_naming_it():
    url = rrd.grpc_url(free_port())
    with pytest.raises(ViewerUnavailable, match=rf"^--viz connect: nothing listens at {re.escape(url)} .*--viz save"):
        VizPlan.check(load_config(None, ['viz.mode="connect"', f'viz.url="{url}"']))
    for bad, why in (("http://127.0.0.1:9876/proxy", "is not a Rerun gRPC URL"),
                     ("rerun+http://127.0.0.1:9876/", "is not a Rerun gRPC URL"),
                     ("rerun+http://127.0.0.1:99999/proxy", "out of range")):
        with pytest.raises(ViewerUnavailable) as err:
            VizPlan.check(load_config(None, ['viz.mode="connect"', f'viz.url="{bad}"']))
        assert str(err.value).startswith(f"--viz connect: '{bad}'") and why in str(err.value)


def test_connect_to_a_live_hub_passes_and_a_hub_gone_after_is_reported(rerun_hub, tmp_path, capsys, stop_group):
    plan = VizPlan(load_config(None, ['viz.mode="connect"', f'viz.url="{rerun_hub.url}"']), tmp_path)
    plan.start()
    assert plan.started and plan.cli_args("robot_00") == ["--viz-url", rerun_hub.url]
    assert plan.finish() is None and plan.lost is None
    stop_group(rerun_hub.proc)
    plan.finish()
    assert plan.lost == f"the Rerun viewer at {rerun_hub.url} went away"
    assert "during the run: the frames after that were dropped" in capsys.readouterr().err


def test_serve_starts_a_hub_and_waits_until_it_listens(tmp_path, capsys):
    plan = VizPlan(load_config(None, ['viz.mode="serve"']), tmp_path)
    plan.start()
    try:
        host, port = rrd.grpc_address(plan.url)
        socket.create_connection((host, port), timeout=2).close()  # listening when start returns: no wait here
        assert "Rerun web viewer at http://127.0.0.1:" in capsys.readouterr().err
        plan.proc.send_signal(signal.SIGTERM)
        plan.proc.wait(10)
        plan.finish()
        assert plan.lost.startswith("the Rerun hub exited")
    finally:
        rrd.stop(plan.proc)


def test_a_viewer_that_exits_at_start_is_reported_with_its_last_words(tmp_path, stop_group):
    log = tmp_path / "rerun.log"
    proc = rrd.start_logged([rrd.rerun_binary(), "--no-such-option"], log)
    try:
        why = rrd.wait_listening(proc, free_port(), 60)
    finally:
        stop_group(proc)
    assert why == "it exited at start (exit 2)"
    assert rrd.last_words(log) == "error: unexpected argument '--no-such-option' found"
