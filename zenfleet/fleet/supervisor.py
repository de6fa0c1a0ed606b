"""The fleet's supervisor: starts the router, world and robots in order, watches them, tears them down."""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

from zenfleet.comm import keys
from zenfleet.comm.acl import compile_acl, robot_subject
from zenfleet.comm.credentials import pems, read_credentials, write_router_config, write_run_credentials
from zenfleet.comm.messages import MessageLimits
from zenfleet.comm.zenoh_session import Bus, client_config_for, router_config
from zenfleet.config import Config
from zenfleet.fault_injection.outages import CONTINUE, KILL, RESPAWN, STOP
from zenfleet.fault_injection.plan import dropped_robots
from zenfleet.fleet.children import ChildFailed, Children, describe_exit, exit_status
from zenfleet.run_record import METRICS, RunRecord
from zenfleet.sim import next_steps, print_next_steps, print_summary
from zenfleet.viz.session import ViewerUnavailable, VizPlan

ROUTER_RESTART_LIMIT = 3  # per run: a router that keeps dying is a failed run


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
        self.interrupted = False
        self.world_ended = False  # the world's ENDED line: its last tick is done
        self.router_args: list[str] = []
        self.router_restarts = 0
        self.pids: list[dict] = []
        self.killed: set[str] = set()  # robots this launcher killed for fault injection: the only ones it respawns
        self.stopped: set[str] = set()  # robots it stopped (SIGSTOP) and has not continued

    def _on_sigint(self, signum, frame) -> None:
        # Raised wherever the main thread is; if that is inside a Zenoh callback the binding may swallow the
        # KeyboardInterrupt, so the flag makes the watch loop raise it again at its next turn.
        self.interrupted = True
        raise KeyboardInterrupt

    def _on_sighup(self, signum, frame) -> None:
        self.interrupted = True
        raise KeyboardInterrupt

    def _zenoh_files(self) -> dict[str, Path]:
        run, n = self.record.run_id, self.cfg.world.n_robots
        auth = "tls" if self.tls is not None else "usrpwd"
        creds = write_run_credentials(self.run_dir, run, n, local_endpoint(self.endpoint), auth,
                                      **({"router_hosts": self.tls["hosts"],
                                          "certs_dir": Path(self.tls["certs"]) if self.tls["certs"] else None}
                                         if self.tls is not None else {}))
        # pre-run dropout rewires what the router enforces
        adjacency = self.topology.for_run(dropped_robots(self.cfg.seed, n, self.cfg.faults.dropout),
                                          self.cfg.topology.dropout_mode)
        max_bytes = MessageLimits.of_run(self.cfg).max_message_bytes
        if auth == "tls":
            router = router_config(self.endpoint, compile_acl(run, adjacency, "tls"),
                                   tls=pems(self.run_dir / "zenoh" / "tls", "router"), max_message_bytes=max_bytes)
        else:
            router = router_config(self.endpoint, compile_acl(run, adjacency),
                                   str((self.run_dir / "zenoh" / "passwords.txt").resolve()),
                                   max_message_bytes=max_bytes)
        creds["router"] = write_router_config(self.run_dir, router)
        return creds

    def run(self, json_out: bool = False) -> int:
        cfg, n = self.cfg, self.cfg.world.n_robots
        started = time.perf_counter()
        status, error, code = "completed", None, 0
        previous = signal.signal(signal.SIGINT, self._on_sigint)
        previous_hup = signal.signal(signal.SIGHUP, self._on_sighup)  # a closed terminal: tear down, like SIGTERM
        try:
            files = self._zenoh_files()
            config_path = str(self.run_dir / "config.toml")
            # The robots' stack and compiled kernels, loaded (or compiled into numba's cache, the first time)
            # once, while the router and the world start: robots are forked from it.
            self.children.start_forkserver()
            if self.children.forkserver_pid is not None:
                self.pids.append({"process": "forkserver", "pid": self.children.forkserver_pid})
            self.router_args = ["router", "--config", str(files["router"])]
            self._spawn("router", self.router_args)
            self.children.wait_ready(["router"], cfg.fleet.startup_timeout_s)
            self.viz.start()
            self._spawn("world", ["world", "--config", config_path, "--credentials", str(files["world"]),
                                  "--run-dir", str(self.run_dir), *self.viz.cli_args("world")])
            self.children.wait_ready(["world"], cfg.fleet.startup_timeout_s)
            operator = read_credentials(files["operator"])
            self.operator = Bus(client_config_for(operator))
            self.operator.subscribe(keys.world(self.record.run_id, "process"))
            self.children.await_forkserver(cfg.fleet.startup_timeout_s)
            dropped = set(dropped_robots(cfg.seed, n, cfg.faults.dropout))
            for i in range(n):
                name = robot_subject(i)
                self.robot_args[name] = ["robot", "--id", str(i), "--config", config_path,
                                         "--credentials", str(files[name]), *self.viz.cli_args(name)]
                if i in self.external or i in dropped:
                    continue
                self._spawn(name, self.robot_args[name])
            if self.external:
                print(f"zenfleet run: waiting for external robots {self.external}; on their hosts run\n  zenfleet "
                      f"robot --id ID --config {config_path} --credentials {files[robot_subject(0)].parent}/"
                      f"robot_ID.json --connect {self.endpoint.split('/')[0]}/<this host>:<port of {self.endpoint}>",
                      file=sys.stderr)
            self._watch(started)
            if self.router_restarts:
                status, error = "degraded", f"the router was restarted {self.router_restarts} time(s)"
        except KeyboardInterrupt:
            status, error, code = "interrupted", "interrupted", 130
        except ChildFailed as exc:
            status, error, code = "failed", str(exc), 1
        except ViewerUnavailable as exc:  # it went between the launcher's check and its start
            status, error, code = "failed", str(exc), 2
        finally:
            signal.signal(signal.SIGINT, previous)
            signal.signal(signal.SIGHUP, previous_hup)
            self._teardown()
            self._finish_viz()
        metrics = self._metrics()
        if status in ("completed", "degraded") and not metrics.get("ledger_ok", False):
            status, error, code = "invalid", "the message ledger does not balance", 1
        self.record.finish(status, **({"error": error} if error else {}),
                           startup_s=self.progress.get("startup_s"), router_restarts=self.router_restarts,
                           summary={k: metrics.get(k) for k in ("transport", "map_accuracy", "energy_j", "score")})
        self._print_end(metrics, status, error, json_out)
        return code

    def _spawn(self, name: str, args: list[str]) -> None:
        """Start a child and list it in the manifest (every pid this run ever started, for `ps` and tests)."""
        child = self.children.spawn(name, args)
        self.pids.append({"process": name, "pid": child.pid})
        self.record.update_manifest(processes={name: c.pid for name, c in self.children.children.items()},
                                    all_processes=self.pids)

    def _watch(self, started: float) -> None:
        """Relay the world's progress until it exits. The world must reach its end of run (its ENDED line) and
        exit 0; any other process that exits before then, for any reason, is recorded (process_exited) and
        ends the run failed, except the router, which is restarted (the run goes on, degraded)."""
        world = self.children.children["world"]
        while world.proc.poll() is None:
            if self.interrupted:
                raise KeyboardInterrupt
            self._relay(self.children.poll_lines(0.01), started)  # short: fault requests are served here too
            self._process_faults()
            self._check_exits(started)
        for _ in range(3):  # the world's last lines
            self._relay(self.children.poll_lines(0.05), started)
        if not self.quiet and sys.stderr.isatty():
            print(file=sys.stderr)
        code = world.proc.returncode
        if code != 0 or not self.world_ended:
            self._exited(world, "before its end of run" if code == 0 else "")
            raise ChildFailed(f"the world server {describe_exit(code)} before the end of the run; see "
                              f"{world.log_path}")

    def _relay(self, lines, started: float) -> None:
        for child, line in lines:
            if child.name != "world":
                continue
            if line.startswith("STARTED"):
                self.progress["startup_s"] = round(time.perf_counter() - started, 3)
                self.record.event("fleet_started", 0, startup_s=self.progress["startup_s"])
            elif line.startswith("PROGRESS"):
                self.progress.update(json.loads(line.split(" ", 1)[1]))
                self._show_progress()
            elif line.startswith("ENDED"):
                self.world_ended = True

    def _check_exits(self, started: float) -> None:
        exited = [c for c in self.children.exited() if c.name != "world"]  # _watch's loop ends on the world
        if exited and not self.world_ended:
            # The world prints ENDED before it lets the robots go: read what it has said before judging.
            self._relay(self.children.poll_lines(0.0), started)
        for child in exited:
            if child.name.startswith("robot_") and self.world_ended:
                if child.proc.returncode != 0:  # after the end of run: recorded, the run stands
                    self._exited(child, "after the end of run")
                child.expected_exit = True  # robots leave once the world says the run is done
                continue
            self._exited(child)
            if child.name == "router":
                self._restart_router()
                continue
            raise ChildFailed(f"{child.name} {describe_exit(child.proc.returncode)} during the run; see "
                              f"{child.log_path}")

    def _exited(self, child, note: str = "") -> None:
        child.expected_exit = True
        self.record.event("process_exited", self.progress.get("tick", 0), process=child.name, pid=child.pid,
                          **exit_status(child.proc.returncode), **({"note": note} if note else {}))

    def _restart_router(self) -> None:
        """The same router again: same endpoint, same config (ACL, passwords, certificates); the clients
        reconnect by themselves (zenoh_session.RETRY). As systemd's Restart=on-failure with a start limit."""
        if self.router_restarts >= ROUTER_RESTART_LIMIT:
            raise ChildFailed(f"the router exited {self.router_restarts + 1} times; not restarting it again")
        down = time.monotonic()
        self._spawn("router", self.router_args)
        self.children.wait_ready(["router"], self.cfg.fleet.startup_timeout_s)
        self.router_restarts += 1
        self.record.event("router_restarted", self.progress.get("tick", 0), restarts=self.router_restarts,
                          restart_s=round(time.monotonic() - down, 3))

    def _process_faults(self) -> None:
        """The process operations the world asks for on world/process: the robot faults it decided (scheduled
        or from `zenfleet fault`, docs/faults.md), carried out on the processes this launcher owns. Recorded as
        robot_kill_sent, robot_stop_sent, robot_continue_sent, robot_respawned, or robot_fault_refused where
        the process is not one it can do that to (an external robot, one it did not kill or stop)."""
        while self.operator is not None and (m := self.operator.get(0.0)) is not None:
            if m.kind != "put":
                continue
            try:
                req = json.loads(m.payload)
                robot, operation, tick = int(req["robot"]), str(req["operation"]), int(req.get("tick", 0))
            except (ValueError, KeyError, TypeError):
                continue
            if 0 <= robot < self.cfg.world.n_robots:
                self._operate(robot, operation, tick)

    def _operate(self, robot: int, operation: str, tick: int) -> None:
        name = robot_subject(robot)
        child = self.children.children.get(name)  # None: never started here (external, dropped out)
        running = child is not None and child.proc.poll() is None
        if operation == KILL and running:
            child.expected_exit = True
            self.children.signal(name, signal.SIGKILL)  # a stopped process dies of it too
            self.stopped.discard(name)
            self.killed.add(name)
            kind = "robot_kill_sent"
        elif operation == STOP and running:
            self.children.signal(name, signal.SIGSTOP)
            self.stopped.add(name)
            kind = "robot_stop_sent"
        elif operation == CONTINUE and running and name in self.stopped:
            self.children.signal(name, signal.SIGCONT)
            self.stopped.discard(name)
            kind = "robot_continue_sent"
        elif operation == RESPAWN and name in self.killed and not running:
            self.killed.discard(name)
            self._spawn(name, self.robot_args[name])  # a fresh process that remembers nothing
            kind = "robot_respawned"
        else:
            self.record.event("robot_fault_refused", tick, robot=robot, process=name, operation=operation,
                              reason=f"{name} is not a process this launcher can {operation}")
            return
        self.record.event(kind, tick, robot=robot, process=name, t_mono=time.monotonic())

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
        self.children.stop_forkserver()  # robots it forked live on until stopped below
        kids = self.children.children
        for name in sorted(self.stopped):  # a stopped process cannot act on SIGTERM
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
            if self.viz.lost:
                self.record.event("viewer_lost", self.progress.get("tick", 0), error=self.viz.lost)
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
        print_next_steps(next_steps(self.run_dir, self.record.manifest["argv"], n_robots=self.cfg.world.n_robots,
                                    mode=self.cfg.fleet.mode, status=status))
