"""`zenfleet stress percolation|scale`: percolation theory against the emulator; fleets of many robot processes."""

from __future__ import annotations

import importlib
import sys

SUBCOMMANDS = {"percolation": "zenfleet.stress.percolation", "scale": "zenfleet.stress.scale"}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in SUBCOMMANDS:
        print("usage: zenfleet stress {percolation|scale} [options]  (--help after the subcommand for more)",
              file=sys.stderr if argv and argv[0] not in ("-h", "--help") else sys.stdout)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return importlib.import_module(SUBCOMMANDS[argv[0]]).main(argv[1:])
