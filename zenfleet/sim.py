"""`zenfleet sim`: one in-process episode of the fleet (the twin: same world, brains and comm, no Zenoh)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from zenfleet.config import Config
from zenfleet.config.cli import add_config_args, config_from_args, report_config_error
from zenfleet.config.errors import POSITIVE, ConfigError, flags_named
from zenfleet.run_record import RunRecord, interrupt_on_sigterm, run_location

POLICY_KINDS = ("baseline", "wander", "random", "network")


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
    if cfg.policy.kind == "network" and cfg.policy.path and not Path(cfg.policy.path).is_file():
        raise ConfigError("policy.path", f"checkpoint not found: {cfg.policy.path}")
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


if __name__ == "__main__":
    raise SystemExit(main())
