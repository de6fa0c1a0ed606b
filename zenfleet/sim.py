"""`zenfleet sim`: one in-process episode of the fleet (the twin: same world, brains and comm, no Zenoh)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from zenfleet.config import Config
from zenfleet.config.cli import add_config_args, config_from_args, report_config_error
from zenfleet.config.errors import POSITIVE, ConfigError, flags_named
from zenfleet.run_record import RunRecord, interrupt_on_sigterm, run_location
from zenfleet.viz.figures import FIGURES
from zenfleet.viz.rrd import RECORDING

POLICY_KINDS = ("baseline", "wander", "random", "network")
NEXT_LINE_CHARS = 110  # a "next:" line this long or longer says which flags to add instead of the whole command
NEXT_INDENT = "    "
# Flags a suggested rerun leaves out (they name this run's folder, or print JSON), with how many values follow
# them (-1: one or more); --viz and --mode also when the suggestion sets them again.
RERUN_DROPPED = {"--out": 1, "--run-id": 1, "--json": 0, "--viz": -1, "--mode": 1}


def add_episode_args(parser: argparse.ArgumentParser) -> None:
    """The options `zenfleet sim` and `zenfleet run` share."""
    parser.add_argument("--topology", help="fc | ring | sw | sw4 | mh | rgg | custom (= --set topology.name=...)")
    parser.add_argument("--hidden", type=int, help="policy width for --policy network (= --set policy.hidden=...)")
    parser.add_argument("--policy", help="baseline | wander | random | network | PATH to a checkpoint")
    parser.add_argument("--seconds", type=POSITIVE.flag(), help="episode length in simulated seconds (default 300)")
    parser.add_argument("--out", metavar="DIR", help="the run folder (default: RUNS_DIR/<run id>)")
    parser.add_argument("--runs-dir", default="runs", help="where run folders go (default: ./runs)")
    parser.add_argument("--run-id", help="name of the run folder (default: timestamp-command-seed-random)")
    parser.add_argument("--json", action="store_true", help="print the final metrics as JSON")
    parser.add_argument("--viz", nargs="+", metavar="MODE", help="Rerun: none | save | spawn | connect URL | serve")
    parser.add_argument("--no-figures", action="store_true", help="no PNG figures after the run")


def shorthand_overrides(args: argparse.Namespace) -> list[tuple[str, str]]:
    """(flag, dotted override) for each shorthand flag `sim` and `run` share that was given."""
    out = []
    if args.topology:
        out.append(("--topology", f"topology.name={json.dumps(args.topology)}"))
    if args.hidden is not None:
        out.append(("--hidden", f"policy.hidden={args.hidden}"))
    if args.policy:
        if args.policy in POLICY_KINDS:
            out.append(("--policy", f'policy.kind="{args.policy}"'))
        else:
            out += [("--policy", 'policy.kind="network"'), ("--policy", f"policy.path={json.dumps(args.policy)}")]
    if args.viz:
        mode, *rest = args.viz
        out.append(("--viz", f"viz.mode={json.dumps(mode)}"))
        if rest:
            out.append(("--viz", f"viz.url={json.dumps(rest[0])}"))
    if getattr(args, "no_figures", False):
        out.append(("--no-figures", "viz.figures=false"))
    return out


def with_flags(args: argparse.Namespace, flags: list[tuple[str, str]]) -> Config:
    """The config of --config, --set, --seed and then `flags` (they win); an error at a key a flag set names
    the flag. The flags' overrides are appended to args.overrides."""
    args.overrides = [*args.overrides, *(override for _, override in flags)]
    with flags_named({override.partition("=")[0]: flag for flag, override in flags}):
        return config_from_args(args)


def resolve_config(args: argparse.Namespace, extra: list[tuple[str, str]] = ()) -> Config:
    """--set overrides, then the shorthand flags (they win), validated; ConfigError names the key or flag."""
    cfg = with_flags(args, [*shorthand_overrides(args), *extra])
    if args.seconds is not None:  # in control steps of the configured length
        with flags_named({"world.episode_steps": "--seconds"}):
            steps = cfg.world.steps_for(args.seconds)
        cfg = with_flags(args, [("--seconds", f"world.episode_steps={steps}")])
    if cfg.policy.kind == "network" and cfg.policy.path:
        from zenfleet.policy.checkpoint import check_checkpoint

        check_checkpoint(cfg.policy.path, cfg.policy.target_box)
    from zenfleet.topologies import build_topology

    build_topology(cfg.topology, cfg.world.n_robots)  # a bad custom file fails here, before anything runs
    return cfg


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet sim", description=__doc__)
    add_config_args(parser)
    add_episode_args(parser)
    args = parser.parse_args(argv)
    try:
        cfg = resolve_config(args)
        run_id, run_dir = run_location("sim", cfg.seed, args.runs_dir, args.run_id, args.out)
        from zenfleet.viz.session import VizPlan

        VizPlan.check(cfg)  # a viewer that cannot start fails before the run folder exists
    except ConfigError as exc:
        return report_config_error(parser.prog, exc)
    from zenfleet.twin.runner import run_episode

    interrupt_on_sigterm()
    try:
        record = RunRecord("sim", cfg, ["sim", *(argv if argv is not None else sys.argv[1:])], run_id=run_id,
                           path=run_dir)
    except OSError as exc:  # not empty, or not writable
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    with record:
        metrics = run_episode(cfg, record)
        record.manifest["summary"] = {k: metrics[k] for k in ("transport", "map_accuracy", "energy_j", "score")}
    metrics["run_dir"] = str(record.path)
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print_summary(metrics)
        print_next_steps(next_steps(record.path, record.manifest["argv"], n_robots=cfg.world.n_robots))
    return 0


def print_summary(m: dict) -> None:
    msgs = m["messages"]
    print(f"{m['tick']} steps ({m['sim_time_s']:.1f} s simulated) in {m['wall_time_s']:.2f} s wall, "
          f"{m['real_time_factor']}x real time; topology {m['topology']}, controller {m['controller']}")
    print(f"  transport {m['transport']} boxes {m['delivered_boxes']}, map accuracy {m['map_accuracy']:.1f} % "
          f"(union {m['map_accuracy_union']:.1f} %), energy {m['energy_j']:.2f} J, score {m['score']:.1f}")
    print(f"  messages: {msgs['sent']} sent, {msgs['delivered']} delivered, {msgs['dropped']} dropped, "
          f"{msgs['bytes_sent'] / max(msgs['sent'], 1):.0f} bytes each on average; ledger "
          f"{'consistent' if m['ledger_ok'] else 'VIOLATED'}")
    ms = m.get("world_ms_per_tick")
    if ms:
        print(f"  world per step: physics {ms['physics']:.2f} ms, lidar {ms['lidar']:.2f} ms, sensors "
              f"{ms['sensors']:.2f} ms; controller {m['controller_ms_per_tick']:.2f} ms")
    print(f"  run folder: {m['run_dir']}")


def next_steps(run_dir: Path, argv: list[str], *, n_robots: int, mode: str = "lockstep",
               status: str = "completed") -> list[str]:
    """The summary's "next:" lines for a run folder, copy-pasteable: its recording in the viewer (or how to
    record the next run), its figures, and how to inject faults next time. `argv` is how the run was made
    (the manifest's: ["run" | "sim", flags...]); `mode` the fleet's. A run that did not end completed or
    degraded gets only what its folder holds: no rerun advice."""
    fleet, finished = argv[0] == "run", status in ("completed", "degraded")
    lines = []
    if (run_dir / RECORDING).is_file():
        lines.append(f"view it: zenfleet view {shlex.quote(str(run_dir))}")
    elif finished:
        lines.append(_suggest("record it (--viz spawn: watch live)", argv, "--viz", "save"))
    pngs = sorted(p.name for p in (run_dir / FIGURES).glob("*.png"))
    if pngs:
        lines.append(f"figures: {shlex.quote(str(run_dir / FIGURES / pngs[0]))} {' '.join(pngs[1:])}".rstrip())
    if not finished:
        return lines
    fault = f"zenfleet fault --run RUN_FOLDER kill {max(0, min(3, n_robots - 1))}"  # a robot the run has
    if not fleet:  # the twin runs in one process with nothing listening: faults come from its config
        lines.append(_suggest("faults (in config only)", argv, "--set", "faults.packet_loss=0.2"))
    elif mode == "lockstep":  # a lockstep run is over before one can type: real time paces it
        lines += [_suggest("live faults need time to type", argv, "--mode", "realtime"),
                  f"  then in a second terminal (RUN_FOLDER is printed at its start): {fault}"]
    else:
        lines += ["live faults, in a second terminal while a run goes (RUN_FOLDER is printed at its start):",
                  f"  {fault}"]
    return lines


def rerun_command(argv: list[str], *extra: str) -> str:
    """`zenfleet` with the run's argv, less the flags that name its folder (a rerun would find it full) or
    print JSON, and less the flag `extra` sets again, then `extra`."""
    dropped = {flag: n for flag, n in RERUN_DROPPED.items() if flag not in ("--viz", "--mode") or flag == extra[0]}
    kept, i = [], 1
    while i < len(argv):
        word, i = argv[i], i + 1
        name, eq, _ = word.partition("=")
        # argparse takes unambiguous prefixes (--ou for --out): any that reached the run named one flag
        flag = next((f for f in dropped if len(name) > 2 and name.startswith("--") and f.startswith(name)), None)
        if flag is None:
            kept.append(word)
        elif not eq and dropped[flag]:
            i += 1
            while dropped[flag] < 0 and i < len(argv) and not argv[i].startswith("-"):
                i += 1
    return shlex.join(["zenfleet", argv[0], *kept, *extra])


def print_next_steps(lines: list[str]) -> None:
    if lines:
        print("  next:")
        for line in lines:
            print(f"{NEXT_INDENT}{line}")


def _suggest(what: str, argv: list[str], *extra: str) -> str:
    """"what: the same command with extra", or, where that makes too long a line, which flags to add."""
    line = f"{what}: {rerun_command(argv, *extra)}"
    return line if len(NEXT_INDENT + line) < NEXT_LINE_CHARS else f"{what}: add {shlex.join(extra)} to the command"


if __name__ == "__main__":
    raise SystemExit(main())
