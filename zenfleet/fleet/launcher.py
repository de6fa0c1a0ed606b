"""`zenfleet run`: the distributed fleet. A router, a world server and one process per robot, over Zenoh.

The router enforces the topology with an ACL compiled from the adjacency (zenoh/router.json5 in the run
folder, credentials per subject in zenoh/credentials/, mode 0600, written before anything starts).
Processes start in order (router, world, robots) on their READY lines; the world starts tick 0 once every
robot's liveliness token is up. Ctrl-C or a crash ends the run cleanly: the world writes what it has, every
process group is stopped, the manifest says why."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from zenfleet.config import Config
from zenfleet.config.cli import add_config_args, report_config_error
from zenfleet.config.errors import ConfigError
from zenfleet.fleet.supervisor import FleetSupervisor
from zenfleet.proc import free_port
from zenfleet.run_record import RunRecord, cpu_flags, interrupt_on_sigterm, new_run_id
from zenfleet.sim import add_episode_args, resolve_config
from zenfleet.topologies import build_topology


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="zenfleet run", description=__doc__)
    add_config_args(parser)
    add_episode_args(parser)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), help="= --set fleet.mode=...")
    parser.add_argument("--rtf", type=float, help="real-time factor for --mode realtime (= --set fleet.rtf=...)")
    parser.add_argument("--backend", choices=("numpy", "torch"), help="policy inference in robot processes")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    parser.add_argument("--listen", metavar="ENDPOINT",
                        help="router endpoint (default tcp/127.0.0.1:<free port>); e.g. tcp/0.0.0.0:7447 to take "
                             "robots from other hosts")
    parser.add_argument("--external", metavar="IDS", default="",
                        help="robot ids started elsewhere (e.g. 5-9 or 3,7): the launcher writes their credentials "
                             "and waits for them to join instead of starting them")
    parser.add_argument("--transport", choices=("tcp", "tls"),
                        help="tcp with per-run passwords (default), or tls: mutual TLS with a certificate per "
                             "process, the ACL matched on certificate common names (implied by --listen tls/...)")
    parser.add_argument("--tls-host", action="append", default=[], metavar="HOST",
                        help="tls: a name or address other hosts reach the router by (repeatable; the router's "
                             "certificate must name it)")
    parser.add_argument("--certs", metavar="DIR", help="tls: reuse the authority and certificates of DIR "
                                                        "(zenfleet certs) instead of a new authority for the run")
    return parser


def transport_of(args: argparse.Namespace) -> tuple[str, str]:
    """(transport, endpoint) from --transport and --listen; ConfigError when they disagree."""
    scheme = args.listen.split("/", 1)[0] if args.listen else None
    transport = args.transport or (scheme if scheme == "tls" else "tcp")
    if scheme is not None and scheme != transport:
        raise ConfigError("--listen", f"endpoint {args.listen!r} does not use --transport {transport}")
    if transport == "tcp" and (args.certs or args.tls_host):
        raise ConfigError("--transport", "--certs and --tls-host need --transport tls")
    return transport, args.listen or f"{transport}/127.0.0.1:{free_port()}"


def router_hosts(endpoint: str, extra: list[str]) -> tuple[str, ...]:
    """Names the router's certificate must carry: its listening address (unless a wildcard) and --tls-host."""
    host = endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
    return tuple(dict.fromkeys([*([host] if host not in ("0.0.0.0", "::") else []), *extra]))


def parse_ids(text: str, n: int) -> list[int]:
    """'5-9' or '3,7' or '' -> robot ids; ConfigError (naming --external) for ids outside 0..n-1."""
    ids: set[int] = set()
    for part in filter(None, (p.strip() for p in text.split(","))):
        lo, _, hi = part.partition("-")
        if not lo.isdigit() or (hi and not hi.isdigit()):
            raise ConfigError("--external", f"not a robot id or range: {part!r}")
        ids.update(range(int(lo), int(hi or lo) + 1))
    bad = sorted(i for i in ids if i >= n)
    if bad:
        raise ConfigError("--external", f"robots {bad} are not in this fleet of {n}")
    return sorted(ids)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    extra = [f'fleet.mode="{args.mode}"'] if args.mode else []
    extra += [f"fleet.rtf={args.rtf}"] if args.rtf is not None else []
    extra += [f'fleet.backend="{args.backend}"'] if args.backend else []
    try:
        cfg = resolve_config(args, extra)
        topology = build_topology(cfg.topology, cfg.world.n_robots)
        external = parse_ids(args.external, cfg.world.n_robots)
        transport, endpoint = transport_of(args)
        if args.certs:
            from zenfleet.comm.acl import subjects
            from zenfleet.comm.certs import ROUTER, check_certificates

            check_certificates(Path(args.certs), [*subjects(cfg.world.n_robots), ROUTER])
    except ConfigError as exc:
        return report_config_error(parser.prog, exc)
    except ValueError as exc:  # unusable --certs
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    run_id = args.run_id or (Path(args.out).name if args.out else new_run_id("run", cfg.seed))
    run_dir = Path(args.out) if args.out else Path(args.runs_dir) / run_id
    fresh_policy = cfg.policy.kind == "network" and not cfg.policy.path
    if fresh_policy:  # robots load weights with numpy: write the fresh ones as a checkpoint first
        from zenfleet.config import load_config

        policy_path = (run_dir / "policy" / "init.npz").resolve()
        cfg = load_config(args.config, [*args.overrides, *extra, f"policy.path={json.dumps(str(policy_path))}"])
    interrupt_on_sigterm()
    try:
        record = RunRecord("run", cfg, ["run", *(argv if argv is not None else sys.argv[1:])], path=run_dir,
                           run_id=run_id, extra={"router_endpoint": endpoint, "transport": transport,
                                                 "mode": cfg.fleet.mode, "cpu_flags": cpu_flags()})
    except FileExistsError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    if fresh_policy:
        _write_fresh_policy(cfg, Path(cfg.policy.path))
    tls = {"hosts": router_hosts(endpoint, args.tls_host), "certs": args.certs} if transport == "tls" else None
    return FleetSupervisor(cfg, record, topology, endpoint, quiet=args.quiet, external=external, tls=tls).run(
        json_out=args.json)


def _write_fresh_policy(cfg: Config, path: Path) -> None:
    from zenfleet.policy.checkpoint import PolicyMeta, save_checkpoint, torch_weights
    from zenfleet.policy.network import init_policy

    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, torch_weights(init_policy(cfg.policy.hidden, cfg.seed)),
                    PolicyMeta(hidden=cfg.policy.hidden, topology=cfg.topology.name, training_seed=-1,
                               extra={"untrained": True, "init_seed": cfg.seed}))



if __name__ == "__main__":
    raise SystemExit(main())
