"""The fleet's supervisor: starts the router, world and robots in order, watches them, tears them down."""

from __future__ import annotations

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
from zenfleet.fault_injection.plan import dropped_robots
from zenfleet.fleet.children import ChildFailed, Children
from zenfleet.run_record import METRICS, RunRecord
from zenfleet.sim import print_summary
from zenfleet.viz.session import VizPlan


def local_endpoint(endpoint: str) -> str:
    """How processes on the router's host reach it: a wildcard listening address becomes 127.0.0.1 (a TLS
    client checks the address it dials against the router's certificate)."""
    scheme, address = endpoint.split("/", 1)
    host, _, port = address.rpartition(":")
    return f"{scheme}/127.0.0.1:{port}" if host.strip("[]") in ("0.0.0.0", "::") else endpoint


class FleetSupervisor:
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
