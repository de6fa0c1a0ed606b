"""`zenfleet sim`: one in-process episode of the fleet (the twin: same world, brains and comm, no Zenoh)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from zenfleet.config import Config
from zenfleet.config.cli import add_config_args, config_from_args, report_config_error
from zenfleet.config.errors import ConfigError
from zenfleet.run_record import RunRecord, interrupt_on_sigterm

POLICY_KINDS = ("baseline", "wander", "random", "network")


def add_episode_args(parser: argparse.ArgumentParser) -> None:
    """The options `zenfleet sim` and `zenfleet run` share."""
    parser.add_argument("--topology", help="fc | ring | sw | sw4 | mh | rgg | custom (= --set topology.name=...)")
    parser.add_argument("--hidden", type=int, help="policy width for --policy network (= --set policy.hidden=...)")
    parser.add_argument("--policy", help="baseline | wander | random | network | PATH to a checkpoint")
    parser.add_argument("--seconds", type=float, help="episode length in simulated seconds (default 300)")
    parser.add_argument("--out", metavar="DIR", help="the run folder (default: RUNS_DIR/<run id>)")
    parser.add_argument("--runs-dir", default="runs", help="where run folders go (default: ./runs)")
    parser.add_argument("--run-id", help="name of the run folder (default: timestamp-command-seed-random)")
    parser.add_argument("--json", action="store_true", help="print the final metrics as JSON")
    parser.add_argument("--viz", nargs="+", metavar="MODE", help="Rerun: none | save | spawn | connect URL | serve")
    parser.add_argument("--no-figures", action="store_true", help="no PNG figures after the run")


def resolve_config(args: argparse.Namespace, extra: list[str] = ()) -> Config:
    """--set overrides, then the shorthand flags (they win), validated; ConfigError names the key."""
    shorthand = []
    if args.topology:
        shorthand.append(f'topology.name="{args.topology}"')
    if args.hidden is not None:
        shorthand.append(f"policy.hidden={args.hidden}")
    if args.policy:
        if args.policy in POLICY_KINDS:
            shorthand.append(f'policy.kind="{args.policy}"')
        else:
            shorthand += ['policy.kind="network"', f"policy.path={json.dumps(args.policy)}"]
    if args.viz:
        mode, *rest = args.viz
        shorthand.append(f'viz.mode="{mode}"')
        if rest:
            shorthand.append(f"viz.url={json.dumps(rest[0])}")
    if getattr(args, "no_figures", False):
        shorthand.append("viz.figures=false")
    args.overrides = [*args.overrides, *shorthand, *extra]
    cfg = config_from_args(args)
    if args.seconds is not None:  # in control steps of the configured length
        args.overrides.append(f"world.episode_steps={max(1, round(args.seconds / cfg.world.ctrl_dt_s))}")
        cfg = config_from_args(args)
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
    except ConfigError as exc:
        return report_config_error(parser.prog, exc)
    from zenfleet.twin.runner import run_episode

    interrupt_on_sigterm()
    try:
        record = RunRecord("sim", cfg, ["sim", *(argv if argv is not None else sys.argv[1:])], root=args.runs_dir,
                           run_id=args.run_id, path=args.out)
    except FileExistsError as exc:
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
