"""zenfleet.cluster: Ray addresses, run-folder archives, and the grid's stop reaching runs on a real cluster."""

from __future__ import annotations

import io
import json
import os
import tarfile
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from zenfleet.cluster import ClusterError, RayRuns, _reachable, check_address, connect, pack, unpack
from zenfleet.proc import free_port


@pytest.mark.parametrize("address", ["auto", "local", "127.0.0.1:6379", "head-1.lab.example:6379",
                                     "ray://10.0.0.5:10001", "[::1]:6379"])
def test_ray_addresses_in_every_documented_form_are_accepted(address):
    assert check_address(address) == address


@pytest.mark.parametrize("address", ["", "nowhere", "ray://", "host:", ":6379", "host:0", "host:65536",
                                     "http://host:6379", "host:6379/x", "a b:1"])
def test_malformed_addresses_are_refused_with_the_forms(address):
    with pytest.raises(ValueError, match="not a Ray address: use auto, local"):
        check_address(address)


def test_an_address_where_nothing_listens_fails_fast():
    port = free_port()
    with pytest.raises(ClusterError, match=f"nothing answers at 127.0.0.1:{port}"):
        _reachable(f"127.0.0.1:{port}", timeout_s=2.0)


def test_a_run_folder_survives_the_archive_and_nothing_escapes_it(tmp_path):
    run = tmp_path / "run"
    (run / "logs").mkdir(parents=True)
    (run / "manifest.json").write_text('{"status": "completed"}')
    (run / "logs" / "world.log").write_bytes(os.urandom(4096))
    back = tmp_path / "back"
    unpack(pack(run), back)
    assert (back / "manifest.json").read_text() == '{"status": "completed"}'
    assert (back / "logs" / "world.log").read_bytes() == (run / "logs" / "world.log").read_bytes()
    evil = io.BytesIO()
    with tarfile.open(fileobj=evil, mode="w:gz") as tar:
        info = tarfile.TarInfo("../outside.txt")
        info.size = 1
        tar.addfile(info, io.BytesIO(b"x"))
    with pytest.raises(tarfile.TarError):
        unpack(evil.getvalue(), tmp_path / "evil")
    assert not (tmp_path / "outside.txt").exists()


@pytest.mark.parametrize("make", ["absolute", "link", "device"])
def test_archives_with_links_devices_or_absolute_paths_are_refused(tmp_path, make):
    evil = io.BytesIO()
    with tarfile.open(fileobj=evil, mode="w:gz") as tar:
        info = tarfile.TarInfo({"absolute": "/tmp/zf-outside.txt", "link": "link", "device": "dev"}[make])
        if make == "link":
            info.type, info.linkname = tarfile.SYMTYPE, "/etc/passwd"
        elif make == "device":
            info.type = tarfile.CHRTYPE
        tar.addfile(info, io.BytesIO(b"") if make == "absolute" else None)
    with pytest.raises(tarfile.TarError, match="refused archive member"):
        unpack(evil.getvalue(), tmp_path / "evil")
    assert not (tmp_path / "evil" / "link").exists() and not os.path.exists("/tmp/zf-outside.txt")


@pytest.mark.slow
def test_the_grid_stop_reaches_a_running_and_a_queued_run_without_any_cancel(tmp_path, ray_cluster_factory,
                                                                             cmdlines, capsys):
    """Ray's cancel is best effort (one that reaches a task as it starts is lost): the stop flag alone must stop
    the running run, which comes back saying interrupted, and keep the queued one from starting. What Ray prints
    of the cluster (here a published error, as a dead node's is) goes to stderr, up to and through the shutdown:
    stdout is the command's own (--json)."""
    import ray
    from ray._private.utils import publish_error_to_driver

    cluster = ray_cluster_factory((1,))  # one CPU: the second run waits for the first
    grid_dir = tmp_path / "grid"

    def argv(name: str) -> list[str]:
        # random motion delivers no box, so the episode lasts its 30 000 s (the baseline's ends once all are in)
        return ["sim", "--out", str(grid_dir / "runs" / name), "--seed", "1", "--policy", "random", "--seconds",
                "30000.0", "--json", "--no-figures"]

    with connect(cluster.address):
        runs = RayRuns(grid_dir)
        pool = ThreadPoolExecutor(2)
        try:
            first = pool.submit(runs.run, "first", argv("first"), 1.0)
            deadline = time.monotonic() + 180
            while not list((grid_dir / "runs" / ".attempts").glob("*/first/manifest.json")):  # under way
                assert time.monotonic() < deadline and not first.done(), first.result() if first.done() else None
                time.sleep(0.1)
            second = pool.submit(runs.run, "second", argv("second"), 1.0)  # queued: the node's CPU is taken
            runs.signal_stop()  # the flag only, as if every cancel had been lost
            stopped = first.result(timeout=120), second.result(timeout=120)
        finally:  # a run the stop missed must fail the test, not hang it (the cluster's end stops it)
            pool.shutdown(wait=False, cancel_futures=True)
        gcs = ray._private.worker.global_worker.gcs_client
        publish_error_to_driver("zf_test", "zf-test: news of the cluster", gcs)
        heard, deadline = "", time.monotonic() + 60
        while "zf-test: news of the cluster" not in heard:  # Ray's listener thread prints it
            assert time.monotonic() < deadline, heard
            captured = capsys.readouterr()
            assert "zf-test" not in captured.out, captured.out
            heard += captured.err
            time.sleep(0.1)
        publish_error_to_driver("zf_test", "zf-test: news during the shutdown", gcs)  # may print as Ray stops
    assert "zf-test" not in capsys.readouterr().out
    assert [o.returncode for o in stopped] == [None, None], stopped
    manifest = json.loads((grid_dir / "runs" / "first" / "manifest.json").read_text())
    assert manifest["status"] == "interrupted", manifest
    assert "interrupted before it started" in stopped[1].stderr and not (grid_dir / "runs" / "second").exists()
    assert not [pid for pid, cmdline in cmdlines() if str(grid_dir).encode() in cmdline and b"zenfleet" in cmdline]
