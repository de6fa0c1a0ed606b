"""The `zenfleet` console script: one subcommand per job, each a module with `main(argv) -> int`."""

from __future__ import annotations

import importlib
import os
import sys

# name -> (module, one-line description). Modules are imported only when their command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("zenfleet.fleet.launcher", "the distributed fleet: router, world and one process per robot"),
    "sim": ("zenfleet.sim", "one in-process episode (the twin: same world, brains and comm, no Zenoh)"),
    "train": ("zenfleet.training.cli", "train a policy with PPO and a centralised critic (checkpoints for --policy)"),
    "grid": ("zenfleet.experiments.cli", "run an experiment grid (topology x size x sweeps x seeds) into one table"),
    "report": ("zenfleet.report.cli", "write the analyses of a grid's results as markdown and HTML"),
    "stress": ("zenfleet.stress.cli", "percolation theory against the emulator; fleets of 20-50 robot processes"),
    "fault": ("zenfleet.fault_injection.cli", "inject a fault into a running fleet (loss, cut, kill, ...)"),
    "view": ("zenfleet.viz.view", "open a saved run's Rerun recording (or take a screenshot of it)"),
    "config": ("zenfleet.config.cli", "print the resolved configuration, or the error in it"),
    "certs": ("zenfleet.comm.certs", "a certificate authority and certificates for a TLS fleet (run --certs)"),
    "router": ("zenfleet.comm.router", "a Zenoh router process (started by run, or by hand across hosts)"),
    "world": ("zenfleet.world_server.server", "the world server process"),
    "robot": ("zenfleet.robot_agent.process", "one robot process"),
}


# Modules a command's process never uses but a dependency would load anyway: numba imports scipy only to check
# its version and cffi (with pycparser) for a feature robots do not use; in a robot process (one per robot)
# that is ~14 MB of resident memory each for nothing.
NOT_LOADED: dict[str, tuple[str, ...]] = {"robot": ("scipy", "cffi")}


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
    for blocked in NOT_LOADED.get(name, ()):
        sys.modules.setdefault(blocked, None)  # `import scipy` raises ImportError here: numba then skips it
    module = importlib.import_module(COMMANDS[name][0])
    profile_dir = os.environ.get("ZENFLEET_PROFILE")
    if profile_dir:  # developer aid: every process of a run leaves a cProfile dump
        import cProfile

        profiler = cProfile.Profile()
        try:
            return int(profiler.runcall(module.main, rest) or 0)
        finally:
            os.makedirs(profile_dir, exist_ok=True)
            profiler.dump_stats(os.path.join(profile_dir, f"{name}-{os.getpid()}.prof"))
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
