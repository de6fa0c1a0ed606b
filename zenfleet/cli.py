"""The `zenfleet` console script: one subcommand per job, each a module with `main(argv) -> int`."""

from __future__ import annotations

import importlib
import os
import sys

# name -> (module, one-line description). Modules are imported only when their command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("zenfleet.sim", "run the world in one process with a scripted controller"),
    "config": ("zenfleet.config.cli", "print the resolved configuration, or the error in it"),
}


def usage() -> str:
    lines = ["usage: zenfleet <command> [options]", "", "commands:"]
    lines += [f"  {name:<10} {desc}" for name, (_, desc) in COMMANDS.items()]
    lines += ["", "`zenfleet <command> --help` shows a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    # Before numpy loads anywhere: one BLAS thread per process (several processes share two cores).
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        from zenfleet import __version__

        print(f"zenfleet {__version__}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"zenfleet: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
