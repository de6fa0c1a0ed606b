"""`zenfleet run`: the distributed fleet. A router, a world server and one process per robot, over Zenoh.

The router enforces the topology with an ACL compiled from the adjacency (zenoh/router.json5 in the run
folder, credentials per subject in zenoh/credentials/, mode 0600, written before anything starts).
Processes start in order (router, world, robots) on their READY lines; the world starts tick 0 once every
robot's liveliness token is up. Ctrl-C or a crash ends the run cleanly: the world writes what it has, every
process group is stopped, the manifest says why."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np

from zenfleet.comm import keys
from zenfleet.comm.acl import compile_acl, robot_subject
from zenfleet.comm.credentials import pems, read_credentials, write_router_config, write_run_credentials
from zenfleet.comm.zenoh_session import Bus, client_config_for, router_config
from zenfleet.config import Config
from zenfleet.config.cli import add_config_args, report_config_error
from zenfleet.config.errors import ConfigError
from zenfleet.fault_injection.plan import dropped_robots
from zenfleet.fleet.children import ChildFailed, Children
from zenfleet.proc import free_port
from zenfleet.run_record import METRICS, RunRecord, cpu_flags, interrupt_on_sigterm, new_run_id
from zenfleet.sim import add_episode_args, print_summary, resolve_config
from zenfleet.topologies import build_topology
from zenfleet.viz.session import VizPlan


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


def local_endpoint(endpoint: str) -> str:
    """How processes on the router's host reach it: a wildcard listening address becomes 127.0.0.1 (a TLS
    client checks the address it dials against the router's certificate)."""
    scheme, address = endpoint.split("/", 1)
    host, _, port = address.rpartition(":")
    return f"{scheme}/127.0.0.1:{port}" if host.strip("[]") in ("0.0.0.0", "::") else endpoint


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
    return Launch(cfg, record, topology, endpoint, quiet=args.quiet, external=external, tls=tls).run(
        json_out=args.json)


def _write_fresh_policy(cfg: Config, path: Path) -> None:
    from zenfleet.policy.checkpoint import PolicyMeta, save_checkpoint, torch_weights
    from zenfleet.policy.network import init_policy

    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, torch_weights(init_policy(cfg.policy.hidden, cfg.seed)),
                    PolicyMeta(hidden=cfg.policy.hidden, topology=cfg.topology.name, training_seed=-1,
                               extra={"untrained": True, "init_seed": cfg.seed}))


class Launch:
    def __init__(self, cfg: Config, record: RunRecord, topology, endpoint: str, quiet: bool = False,
                 external: list[int] = (), tls: dict | None = None):
        self.cfg = cfg
        self.tls = tls  # {hosts, certs}: mutual TLS instead of passwords
        self.external = list(external)
        self.record = record
        self.topology = topology
        self.endpoint = endpoint
        self.quiet = quiet
        self.run_dir = record.path
        self.children = Children(self.run_dir / "logs")
        self.viz = VizPlan(cfg, self.run_dir)
        self.progress: dict = {}
        self.robot_args: dict[str, list[str]] = {}
        self.operator: Bus | None = None
        self.resume_at: dict[str, float] = {}  # hung robots to SIGCONT at a monotonic time
        self.hang_ticks: dict[str, int] = {}
        self.interrupted = False

    def _on_sigint(self, signum, frame) -> None:
        # Raised wherever the main thread is; if that is inside a Zenoh callback the binding may swallow the
        # KeyboardInterrupt, so the flag makes the watch loop raise it again at its next turn.
        self.interrupted = True
        raise KeyboardInterrupt

    def _zenoh_files(self) -> dict[str, Path]:
        run, n = self.record.run_id, self.cfg.world.n_robots
        auth = "tls" if self.tls is not None else "usrpwd"
        creds = write_run_credentials(self.run_dir, run, n, local_endpoint(self.endpoint), auth,
                                      **({"router_hosts": self.tls["hosts"],
                                          "certs_dir": Path(self.tls["certs"]) if self.tls["certs"] else None}
                                         if self.tls is not None else {}))
        alive = np.ones(n, dtype=bool)
        alive[dropped_robots(self.cfg.seed, n, self.cfg.faults.dropout)] = False
        adjacency = (self.topology.after_dropout(alive, self.cfg.topology.dropout_mode) if not alive.all()
                     else self.topology.adjacency)  # pre-run dropout rewires what the router enforces
        if auth == "tls":
            router = router_config(self.endpoint, compile_acl(run, adjacency, "tls"),
                                   tls=pems(self.run_dir / "zenoh" / "tls", "router"))
        else:
            router = router_config(self.endpoint, compile_acl(run, adjacency),
                                   str((self.run_dir / "zenoh" / "passwords.txt").resolve()))
        creds["router"] = write_router_config(self.run_dir, router)
        return creds

    def run(self, json_out: bool = False) -> int:
        cfg, n = self.cfg, self.cfg.world.n_robots
        started = time.perf_counter()
        status, error, code = "completed", None, 0
        previous = signal.signal(signal.SIGINT, self._on_sigint)
        try:
            files = self._zenoh_files()
            config_path = str(self.run_dir / "config.toml")
            self.children.spawn("router", ["router", "--config", str(files["router"])])
            self.children.wait_ready(["router"], cfg.fleet.startup_timeout_s)
            self.viz.start()
            self.children.spawn("world", ["world", "--config", config_path, "--credentials", str(files["world"]),
                                          "--run-dir", str(self.run_dir), *self.viz.cli_args("world")])
            self.children.wait_ready(["world"], cfg.fleet.startup_timeout_s)
            operator = read_credentials(files["operator"])
            self.operator = Bus(client_config_for(operator))
            self.operator.subscribe(keys.world(self.record.run_id, "process"))
            dropped = set(dropped_robots(cfg.seed, n, cfg.faults.dropout))
            for i in range(n):
                name = robot_subject(i)
                self.robot_args[name] = ["robot", "--id", str(i), "--config", config_path,
                                         "--credentials", str(files[name]), *self.viz.cli_args(name)]
                if i in self.external or i in dropped:
                    continue
                self.children.spawn(name, self.robot_args[name])
            if self.external:
                print(f"zenfleet run: waiting for external robots {self.external}; on their hosts run\n  zenfleet "
                      f"robot --id ID --config {config_path} --credentials {files[robot_subject(0)].parent}/"
                      f"robot_ID.json --connect {self.endpoint.split('/')[0]}/<this host>:<port of {self.endpoint}>",
                      file=sys.stderr)
            self.record.update_manifest(processes={name: c.pid for name, c in self.children.children.items()})
            world_code = self._watch(started)
            if world_code != 0:
                status, error, code = "failed", f"world server exited with {world_code}", 1
        except KeyboardInterrupt:
            status, error, code = "interrupted", "interrupted", 130
        except ChildFailed as exc:
            status, error, code = "failed", str(exc), 1
        finally:
            signal.signal(signal.SIGINT, previous)
            self._teardown()
            self._finish_viz()
        metrics = self._metrics()
        if status == "completed" and not metrics.get("ledger_ok", False):
            status, error, code = "invalid", "the message ledger does not balance", 1
        self.record.finish(status, **({"error": error} if error else {}),
                           startup_s=self.progress.get("startup_s"),
                           summary={k: metrics.get(k) for k in ("transport", "map_accuracy", "energy_j", "score")})
        self._print_end(metrics, status, error, json_out)
        return code

    def _watch(self, started: float) -> int:
        """Relay the world's progress until it exits; a crashed child ends the run."""
        world = self.children.children["world"]
        while world.proc.poll() is None:
            if self.interrupted:
                raise KeyboardInterrupt
            for child, line in self.children.poll_lines(0.01):  # short: fault requests are served here too
                if child.name != "world":
                    continue
                if line.startswith("STARTED"):
                    self.progress["startup_s"] = round(time.perf_counter() - started, 3)
                    self.record.event("fleet_started", 0, startup_s=self.progress["startup_s"])
                elif line.startswith("PROGRESS"):
                    self.progress.update(json.loads(line.split(" ", 1)[1]))
                    self._show_progress()
            self._process_faults()
            crashed = [c for c in self.children.crashed() if c.name != "world"]
            if crashed:
                names = ", ".join(f"{c.name} (exit {c.proc.returncode})" for c in crashed)
                self.record.event("process_crashed", self.progress.get("tick", 0), processes=names)
                raise ChildFailed(f"{names} exited during the run; see {self.run_dir / 'logs'}")
        for _ in range(3):  # the world's last lines
            self.children.poll_lines(0.05)
        if not self.quiet and sys.stderr.isatty():
            print(file=sys.stderr)
        return world.proc.returncode

    def _process_faults(self) -> None:
        """Kill, hang and revive requests from the world (scheduled or from `zenfleet fault`)."""
        now = time.monotonic()
        for name, due in list(self.resume_at.items()):
            if now >= due:
                self.children.signal(name, signal.SIGCONT)
                del self.resume_at[name]
                self.record.event("robot_resumed", self.hang_ticks.pop(name, 0), robot=name, t_mono=now)
        while self.operator is not None and (m := self.operator.get(0.0)) is not None:
            try:
                req = json.loads(m.payload)
                name, action = robot_subject(int(req["robot"])), req["action"]
            except (ValueError, KeyError, TypeError):
                continue
            tick = int(req.get("tick", 0))
            child = self.children.children.get(name)
            if action == "kill" and child and child.proc.poll() is None:
                child.expected_exit = True
                self.children.signal(name, signal.SIGKILL)
                self.record.event("robot_kill_sent", tick, robot=name, t_mono=time.monotonic())
            elif action == "hang" and child and child.proc.poll() is None:
                self.children.signal(name, signal.SIGSTOP)
                if req.get("args"):
                    self.resume_at[name] = time.monotonic() + float(req["args"][0])
                    self.hang_ticks[name] = tick
                self.record.event("robot_stop_sent", tick, robot=name, t_mono=time.monotonic())
            elif action == "revive" and name in self.robot_args:
                if child and child.proc.poll() is None:  # hung: let it go on
                    self.children.signal(name, signal.SIGCONT)
                    self.resume_at.pop(name, None)
                    self.record.event("robot_resumed", tick, robot=name, t_mono=time.monotonic())
                else:  # killed (or never started): a fresh process that remembers nothing
                    self.children.spawn(name, self.robot_args[name])
                    self.record.event("robot_respawned", tick, robot=name, t_mono=time.monotonic())

    def _show_progress(self) -> None:
        if self.quiet:
            return
        p, steps = self.progress, self.cfg.world.episode_steps
        line = (f"tick {p['tick']}/{steps}  sim {p['sim_time_s']:.1f} s  wall {p['wall_s']:.1f} s  boxes "
                f"{p['delivered']}  robots {p['alive']}  msgs/s {p['messages_per_s']:.0f}  missed {p['missed']}")
        if sys.stderr.isatty():
            print(f"\r{line}   ", end="", file=sys.stderr, flush=True)
        elif p["tick"] % max(1, steps // 10) < self.cfg.fleet.progress_every_ticks:
            print(line, file=sys.stderr, flush=True)

    def _teardown(self) -> None:
        """The world first (it writes what it has), then robots and the router."""
        kids = self.children.children
        for name in list(self.resume_at):  # a stopped process cannot act on SIGTERM
            self.children.signal(name, signal.SIGCONT)
        if self.operator is not None:
            self.operator.close()
            self.operator = None
        if "world" in kids and kids["world"].proc.poll() is None:
            self.children.stop("world", grace_s=10.0)
        robots = [name for name in kids if name.startswith("robot_")]
        # Robots leave on their own when the world says done or disappears: give them a moment.
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and any(kids[r].proc.poll() is None for r in robots):
            self.children.poll_lines(0.05)
        self.children.stop_all([*robots, "router"] if "router" in kids else robots)

    def _finish_viz(self) -> None:
        """One recording.rrd from the processes' parts (save mode), even of a cut-short run."""
        if not self.viz.enabled:
            return
        try:
            out = self.viz.finish()
            if out is not None:
                self.record.event("recording_saved", self.progress.get("tick", 0), path=str(out))
        except (OSError, RuntimeError) as exc:
            self.record.event("recording_failed", self.progress.get("tick", 0), error=str(exc))
            print(f"zenfleet run: could not merge the Rerun recordings: {exc}", file=sys.stderr)

    def _metrics(self) -> dict:
        try:
            return json.loads((self.run_dir / METRICS).read_text())
        except (OSError, ValueError):
            return {}

    def _print_end(self, metrics: dict, status: str, error: str | None, json_out: bool) -> None:
        if json_out:
            print(json.dumps(metrics | {"status": status, "run_dir": str(self.run_dir),
                                        "startup_s": self.progress.get("startup_s")}, indent=2))
            return
        if status != "completed" or "messages" not in metrics:
            print(f"zenfleet run: {status}: {error or ''} (partial results in {self.run_dir})", file=sys.stderr)
            if "messages" not in metrics:
                return
        print_summary(metrics | {"run_dir": str(self.run_dir), "controller": self.cfg.policy.kind,
                                 "controller_ms_per_tick": None, "world_ms_per_tick": None})
        print(f"  fleet: {self.cfg.fleet.mode}, {self.cfg.world.n_robots} robot processes, startup "
              f"{self.progress.get('startup_s')} s, missed deadlines {metrics.get('missed_deadlines')}")


if __name__ == "__main__":
    raise SystemExit(main())
