"""`zenfleet run`: the distributed fleet. A router, a world server and one process per robot, over Zenoh.

The router enforces the topology with an ACL compiled from the adjacency (zenoh/router.json5 in the run
folder, credentials per subject in zenoh/credentials/, mode 0600, written before anything starts).
Processes start in order (router, world, robots) on their READY lines; the world starts tick 0 once every
robot's liveliness token is up. Ctrl-C or a crash ends the run cleanly: the world writes what it has, every
process group is stopped, the manifest says why."""

from __future__ import annotations

import argparse
import dataclasses
import re
import shlex
import sys
from pathlib import Path

from zenfleet.config import Config
from zenfleet.config.cli import add_config_args, report_config_error
from zenfleet.config.errors import ConfigError
from zenfleet.fleet.supervisor import FleetSupervisor
from zenfleet.proc import free_port
from zenfleet.run_record import RunRecord, cpu_flags, interrupt_on_sigterm, run_location
from zenfleet.sim import add_episode_args, resolve_config
from zenfleet.topologies import build_topology
from zenfleet.topologies.ids import RobotIdError, parse_ids
from zenfleet.viz.session import VizPlan

_ENDPOINT = re.compile(r"(tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):([0-9]{1,5})")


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
    if args.listen is not None:
        m = _ENDPOINT.fullmatch(args.listen)
        if not m or not 1 <= int(m.group(3)) <= 65535:
            raise ConfigError("--listen", f"not an endpoint like tcp/0.0.0.0:7447 or tls/[::]:7447: {args.listen!r}")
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


def external_ids(text: str, n: int) -> list[int]:
    """--external's robot ids (ConfigError naming --external)."""
    try:
        return parse_ids(text, n)
    except RobotIdError as exc:
        raise ConfigError("--external", str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    extra = [("--mode", f'fleet.mode="{args.mode}"')] if args.mode else []
    extra += [("--rtf", f"fleet.rtf={args.rtf!r}")] if args.rtf is not None else []
    extra += [("--backend", f'fleet.backend="{args.backend}"')] if args.backend else []
    try:
        cfg = resolve_config(args, extra)
        run_id, run_dir = run_location("run", cfg.seed, args.runs_dir, args.run_id, args.out)
        topology = build_topology(cfg.topology, cfg.world.n_robots)
        external = external_ids(args.external, cfg.world.n_robots)
        transport, endpoint = transport_of(args)
        if transport == "tls":
            from zenfleet.comm.certs import check_host

            for host in args.tls_host:
                try:
                    check_host(host)
                except ValueError as exc:
                    raise ConfigError("--tls-host", str(exc)) from None
        if args.certs:
            from zenfleet.comm.acl import subjects
            from zenfleet.comm.certs import ROUTER, check_certificates

            try:
                check_certificates(Path(args.certs), [*subjects(cfg.world.n_robots), ROUTER])
            except (OSError, ValueError) as exc:
                raise ConfigError("--certs", str(exc)) from None
        VizPlan.check(cfg)  # a viewer that cannot start fails before the run folder exists
    except ConfigError as exc:
        return report_config_error(parser.prog, exc)
    fresh_policy = cfg.policy.kind == "network" and not cfg.policy.path
    if fresh_policy:  # robots load weights with numpy: write the fresh ones as a checkpoint first
        policy_path = (run_dir / "policy" / "init.npz").resolve()
        cfg = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, path=str(policy_path)))
    interrupt_on_sigterm()
    try:
        record = RunRecord("run", cfg, ["run", *(argv if argv is not None else sys.argv[1:])], path=run_dir,
                           run_id=run_id, extra={"router_endpoint": endpoint, "transport": transport,
                                                 "mode": cfg.fleet.mode, "cpu_flags": cpu_flags()})
    except OSError as exc:  # not empty, or not writable
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    if not args.json:  # even with --quiet: the folder to give `zenfleet fault` in a second terminal
        folder = shlex.quote(str(record.path))
        print(f"run folder: {folder}  (live faults from another terminal: zenfleet fault --run {folder} status)",
              flush=True)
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
                    PolicyMeta.of(cfg.policy, topology=cfg.topology.name, training_seed=-1,
                               extra={"untrained": True, "init_seed": cfg.seed}))


if __name__ == "__main__":
    raise SystemExit(main())
