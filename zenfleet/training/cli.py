"""`zenfleet train`: PPO with a centralised critic on batched twin fleets; checkpoints robots load as they are."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from zenfleet.cluster import ADDRESS_HELP, ClusterError, check_address
from zenfleet.config import Config, config_to_dict, dumps_toml, load_config
from zenfleet.config.cli import add_config_args, report_config_error
from zenfleet.config.errors import ConfigError
from zenfleet.run_record import CONFIG, RunRecord, interrupt_on_sigterm, run_location
from zenfleet.sim import with_flags


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="zenfleet train", description=__doc__)
    add_config_args(parser)
    parser.add_argument("--topology", help="fc | ring | sw | sw4 | mh | rgg | custom (= --set topology.name=...)")
    parser.add_argument("--hidden", type=int, help="policy width H (= --set policy.hidden=...)")
    parser.add_argument("--steps", type=int, help="env steps to train (= --set train.steps=...; default 2e6)")
    parser.add_argument("--envs", type=int, help="fleets stepped together (= --set train.n_envs=...)")
    parser.add_argument("--init", choices=("fresh", "bc"), help="what PPO starts from: fresh weights or a clone of "
                                                               "the scripted baseline (= --set train.init=...)")
    parser.add_argument("--workers", type=int, help="rollout workers sharing the fleets (= --set train.workers=...)")
    parser.add_argument("--cluster", metavar="ADDRESS", help=f"rollout workers as actors on a Ray cluster: "
                                                              f"{ADDRESS_HELP} (default: in this process)")
    parser.add_argument("--out", metavar="DIR", help="the training run folder (default: RUNS_DIR/<run id>)")
    parser.add_argument("--runs-dir", default="runs", help="where run folders go (default: ./runs)")
    parser.add_argument("--run-id", help="name of the run folder")
    parser.add_argument("--resume", metavar="DIR", help="continue the training run in DIR (its config; "
                                                           "--steps may extend it)")
    parser.add_argument("--viz", nargs="+", metavar="MODE", help="Rerun scalars: save | spawn | connect URL | serve")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    return parser


def resolve(args: argparse.Namespace) -> Config:
    shorthand = []
    if args.topology:
        shorthand.append(("--topology", f"topology.name={json.dumps(args.topology)}"))
    if args.hidden is not None:
        shorthand.append(("--hidden", f"policy.hidden={args.hidden}"))
    if args.steps is not None:
        shorthand.append(("--steps", f"train.steps={args.steps}"))
    if args.envs is not None:
        shorthand.append(("--envs", f"train.n_envs={args.envs}"))
    if args.init is not None:
        shorthand.append(("--init", f"train.init={json.dumps(args.init)}"))
    if args.workers is not None:
        shorthand.append(("--workers", f"train.workers={args.workers}"))
    if args.cluster is not None:
        try:
            check_address(args.cluster)
        except ValueError as exc:
            raise ConfigError("--cluster", str(exc)) from None
    if args.viz:
        mode, *rest = args.viz
        shorthand.append(("--viz", f"viz.mode={json.dumps(mode)}"))
        if rest:
            shorthand.append(("--viz", f"viz.url={json.dumps(rest[0])}"))
    if args.resume:
        if (args.config or args.overrides or args.topology or args.hidden is not None or args.seed is not None
                or args.workers is not None or args.envs is not None or args.init is not None):
            raise ConfigError("--resume", "--resume takes the run's own config; only --steps, --viz and --cluster "
                                          "may change")
        if not (Path(args.resume) / CONFIG).is_file():
            raise ConfigError("--resume", f"no training run at {args.resume}")
        args.config = str(Path(args.resume) / CONFIG)
    cfg = with_flags(args, shorthand)
    if cfg.policy.path:
        from zenfleet.policy.checkpoint import check_checkpoint

        check_checkpoint(cfg.policy.path, cfg.policy.target_box)
    from zenfleet.topologies import build_topology

    build_topology(cfg.topology, cfg.world.n_robots)
    return cfg


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    argv = list(sys.argv[1:] if argv is None else argv)
    run_id = run_dir = None
    try:
        cfg = resolve(args)
        if not args.resume:
            run_id, run_dir = run_location("train", cfg.seed, args.runs_dir, args.run_id, args.out)
        from zenfleet.viz.session import VizPlan

        VizPlan.check(cfg)  # a viewer that cannot start fails before the run folder exists
    except ConfigError as exc:
        return report_config_error(parser.prog, exc)
    try:
        with _cluster(args.cluster, cfg) as on_cluster:  # a cluster that cannot take it fails before the folder
            record = _open_record(args, argv, cfg, run_id, run_dir)
            result = _train(args, cfg, record, on_cluster)
    except (ClusterError, ConfigError, _FolderError) as exc:
        started = "record" in locals()
        print(f"{parser.prog}: {exc}" + (f"; the run continues from its last checkpoint with `zenfleet train "
                                         f"--resume {record.path}`" if started else ""), file=sys.stderr)
        return 1 if started else 2
    except KeyboardInterrupt:
        where = f": `zenfleet train --resume {record.path}` continues it" if "record" in locals() else ""
        print(f"{parser.prog}: interrupted{where}", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        e = result["final_eval"]
        print(f"trained {result['env_steps']:,} env steps ({result['updates']} updates, {result['episodes']} "
              f"episodes) in {result['wall_s']:.0f} s; eval over {len(cfg.train.eval_seeds)} seeds: score "
              f"{e['score']:.1f}, transport {e['transport']:.2f}, map {e['map_accuracy']:.1f} %, energy "
              f"{e['energy_j']:.1f} J\n  checkpoint: {result['policy']}")
    return 0


class _FolderError(Exception):
    """The run folder cannot be made or reopened (not empty, not writable)."""


def _open_record(args: argparse.Namespace, argv: list[str], cfg: Config, run_id: str | None,
                 run_dir: Path | None) -> RunRecord:
    """The training run's folder: new, or reopened with --resume (keeping a changed --steps or --viz)."""
    try:
        if args.resume:
            record = RunRecord.reopen(args.resume, ["train", *argv])
            if cfg != load_config(Path(args.resume) / CONFIG):
                (record.path / CONFIG).write_text(dumps_toml(config_to_dict(cfg)))
                record.update_manifest(config=config_to_dict(cfg))
            return record
        return RunRecord("train", cfg, ["train", *argv], run_id=run_id, path=run_dir, extra={"kind": "training"})
    except OSError as exc:
        raise _FolderError(str(exc)) from None


def _train(args: argparse.Namespace, cfg: Config, record: RunRecord, on_cluster: bool) -> dict:
    """The trainer in the run folder; the folder's status says how it ended."""
    from zenfleet.training.trainer import Trainer

    interrupt_on_sigterm()
    recorder = _recorder(cfg, record)
    with record:
        try:
            trainer = Trainer(cfg, record, recorder, progress=not args.quiet, cluster=on_cluster)
            result = trainer.train()
        finally:
            if recorder is not None:
                recorder.close()
        record.manifest["summary"] = result
    return result


@contextmanager
def _cluster(address: str | None, cfg: Config) -> Iterator[bool]:
    """Whether the rollout workers are Ray actors: inside, this process drives the cluster at `address`."""
    if address is None:
        yield False
        return
    from zenfleet.cluster import connect

    with connect(address) as cluster:
        need = cfg.train.workers * cfg.train.threads
        if cfg.train.threads > cluster.largest_node_cpus or need > cluster.cpus:
            raise ConfigError("train.workers", f"{cfg.train.workers} rollout workers of train.threads = "
                              f"{cfg.train.threads} CPUs need {need} CPUs, {cfg.train.threads} on one node; the "
                              f"cluster at {address} has {cluster.cpus:g} ({cluster.largest_node_cpus:g} on its "
                              "largest node)")
        yield True


def _recorder(cfg: Config, record: RunRecord):
    if cfg.viz.mode == "none":
        return None
    from zenfleet.viz.recorder import TrainingRecorder
    from zenfleet.viz.session import VizPlan

    plan = VizPlan(cfg, record.path, single_process=True)
    plan.start()
    return TrainingRecorder(record.run_id, **plan.target("train"))


if __name__ == "__main__":
    raise SystemExit(main())
