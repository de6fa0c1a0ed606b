"""`zenfleet view RUN`: open a saved run's recording in the Rerun viewer (or the web viewer, or a screenshot)."""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path

from zenfleet.viz.rrd import PARTS, RECORDING, display_missing, last_words, merge, rerun_binary

ICD_DIR = Path("vulkan") / "icd.d"  # where Vulkan driver manifests live under each config and data folder


class UsageError(Exception):
    """A bad argument: `zenfleet view: argument --X: why`, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line naming the argument, not argparse's usage block
        raise UsageError(message)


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
    if path.suffix != ".rrd":
        raise FileNotFoundError(f"{path} is not a Rerun recording (.rrd) or a run folder")
    return path


def vulkan_drivers(env: Mapping[str, str] | None = None) -> list[Path]:
    """The Vulkan driver manifests (ICD .json files) the Vulkan loader would find on Linux: VK_DRIVER_FILES (or
    the older VK_ICD_FILENAMES), files or folders, replace its search; VK_ADD_DRIVER_FILES adds to it; otherwise
    vulkan/icd.d under the XDG config and data folders, /usr/local/etc and /etc."""
    env = os.environ if env is None else env

    def listed(value: str) -> list[Path]:
        out = []
        for entry in filter(None, value.split(os.pathsep)):
            p = Path(entry)
            out += sorted(p.glob("*.json")) if p.is_dir() else [p] if p.is_file() else []
        return out

    found = listed(env.get("VK_ADD_DRIVER_FILES", ""))
    explicit = env.get("VK_DRIVER_FILES") or env.get("VK_ICD_FILENAMES")
    if explicit:
        return found + listed(explicit)
    home = Path(env.get("HOME") or Path.home())
    folders = [Path(env.get("XDG_CONFIG_HOME") or home / ".config"),
               *map(Path, (env.get("XDG_CONFIG_DIRS") or "/etc/xdg").split(os.pathsep)),
               Path("/usr/local/etc"), Path("/etc"), Path(env.get("XDG_DATA_HOME") or home / ".local/share"),
               *map(Path, (env.get("XDG_DATA_DIRS") or "/usr/local/share:/usr/share").split(os.pathsep))]
    for folder in folders:
        found += sorted((folder / ICD_DIR).glob("*.json"))
    return found


def renderer_missing(env: Mapping[str, str] | None = None) -> str | None:
    """Why the headless viewer cannot draw here (None: it can, as far as the environment tells). It renders
    with Vulkan on Linux (wgpu's GL backend panics headless): a GPU's driver or Mesa's software one."""
    env = os.environ if env is None else env
    if not sys.platform.startswith("linux") or env.get("WGPU_BACKEND", "vulkan").lower() != "vulkan":
        return None
    if vulkan_drivers(env):
        return None
    return ("no Vulkan driver (no ICD manifest in VK_DRIVER_FILES, VK_ICD_FILENAMES or .../vulkan/icd.d): install "
            "one, e.g. Mesa's software renderer (Debian/Ubuntu: mesa-vulkan-drivers)")


def screenshot(recording: Path, out: Path, tick: int | None = None, settle_s: float = 3.0) -> Path:
    """A PNG of the recording in a headless viewer (needs a Vulkan driver: a GPU's, or Mesa's software one).
    RuntimeError with the viewer's own last words if it fails."""
    os.environ.setdefault("WGPU_BACKEND", "vulkan")
    import rerun.experimental as rx

    from zenfleet.proc import free_port

    with tempfile.NamedTemporaryFile("w+", suffix=".log") as log:
        try:
            with _stderr_to(log.name):  # the viewer inherits it: its panic goes to the log, not the terminal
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
        except Exception as exc:  # rerun's client fails in assorted ways; the viewer's log says why
            words = last_words(Path(log.name))
            raise RuntimeError(f"the headless viewer failed ({exc}){': ' + words if words else ''}") from None
    return out


@contextlib.contextmanager
def _stderr_to(path: str):
    sys.stderr.flush()
    saved = os.dup(2)
    fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    os.dup2(fd, 2)
    os.close(fd)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = _Parser(prog="zenfleet view", description=__doc__)
    parser.add_argument("run", help="a run folder (or its id under ./runs), or a .rrd file")
    parser.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 instead")
    parser.add_argument("--screenshot", metavar="PNG", help="save a screenshot from a headless viewer and exit")
    parser.add_argument("--tick", type=int, help="with --screenshot: the tick to show")
    args = parser.parse_args(argv)
    if args.tick is not None and not args.screenshot:
        raise UsageError("argument --tick: only with --screenshot")
    if args.tick is not None and args.tick < 0:
        raise UsageError(f"argument --tick: must be >= 0 (got {args.tick})")
    if args.screenshot:
        png = Path(args.screenshot)
        if args.web:
            raise UsageError("argument --web: not with --screenshot")
        if png.suffix.lower() != ".png":
            raise UsageError(f"argument --screenshot: {png} must end in .png")
        if not png.parent.is_dir():
            raise UsageError(f"argument --screenshot: no folder {png.parent}")
    return args


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parse(argv)
        recording = recording_of(args.run)
    except (UsageError, FileNotFoundError) as exc:
        print(f"zenfleet view: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # merging a killed run's parts failed
        print(f"zenfleet view: {exc}", file=sys.stderr)
        return 1
    if args.screenshot:
        if why := renderer_missing():
            print(f"zenfleet view: --screenshot: {why}", file=sys.stderr)
            return 1
        try:
            print(screenshot(recording, Path(args.screenshot), args.tick))
        except RuntimeError as exc:
            print(f"zenfleet view: --screenshot: {exc}".splitlines()[0], file=sys.stderr)
            return 1
        return 0
    if not args.web and (why := display_missing()):
        print(f"zenfleet view: {why} for the Rerun viewer window; use --web (then open the printed address), "
              "or --screenshot PNG", file=sys.stderr)
        return 1
    cmd = [rerun_binary(), str(recording)]
    if args.web:
        cmd += ["--web-viewer", "--bind", "127.0.0.1"]
    return subprocess.call(cmd)


if __name__ == "__main__":
    raise SystemExit(main())
