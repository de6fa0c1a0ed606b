"""`zenfleet view RUN`: open a saved run's recording in the Rerun viewer (or the web viewer, or a screenshot)."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from zenfleet.viz.rrd import PARTS, RECORDING, merge, rerun_binary


def recording_of(run: str) -> Path:
    path = Path(run)
    if not path.exists() and (Path("runs") / run).is_dir():
        path = Path("runs") / run
    if path.is_dir():
        parts = sorted((path / PARTS).glob("*.rrd"))
        path = path / RECORDING
        if not path.is_file() and parts:  # the launcher itself was killed before merging: merge now
            merge(parts, path)
    if not path.is_file():
        raise FileNotFoundError(f"no recording at {path} (run with --viz save to keep one)")
    return path


def screenshot(recording: Path, out: Path, tick: int | None = None, settle_s: float = 3.0) -> Path:
    """A PNG of the recording in a headless viewer (needs a Vulkan driver: a GPU's, or Mesa's software one)."""
    os.environ.setdefault("WGPU_BACKEND", "vulkan")
    import rerun.experimental as rx

    from zenfleet.proc import free_port

    viewer = rx.ViewerClient.spawn(headless=True, port=free_port(), executable_path=rerun_binary(),
                                   hide_welcome_screen=True, detach_process=False)
    try:
        viewer.open(str(recording))
        time.sleep(settle_s)  # the viewer loads the file and lays out the views: there is no "loaded" signal
        if tick is not None:
            viewer.set_time("tick", sequence=tick, play_state="paused")
            time.sleep(0.5)
        viewer.save_screenshot(str(out))
    finally:
        viewer.quit()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet view", description=__doc__)
    parser.add_argument("run", help="a run folder (or its id under ./runs), or a .rrd file")
    parser.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 instead")
    parser.add_argument("--screenshot", metavar="PNG", help="save a screenshot from a headless viewer and exit")
    parser.add_argument("--tick", type=int, help="with --screenshot: the tick to show")
    args = parser.parse_args(argv)
    try:
        recording = recording_of(args.run)
    except FileNotFoundError as exc:
        print(f"zenfleet view: {exc}", file=sys.stderr)
        return 2
    if args.screenshot:
        print(screenshot(recording, Path(args.screenshot), args.tick))
        return 0
    cmd = [rerun_binary(), str(recording)]
    if args.web:
        cmd += ["--web-viewer", "--bind", "127.0.0.1"]
    return subprocess.call(cmd)


if __name__ == "__main__":
    raise SystemExit(main())
