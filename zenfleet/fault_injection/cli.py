"""`zenfleet fault --run RUN COMMAND`: inject a fault into a running fleet, live, as the operator.

  loss P [LINK]     Bernoulli loss on every link (or one: A-B both ways, A>B one way)
  burst L [B]       Gilbert-Elliott loss: mean loss L, mean burst length B messages (default 1)
  delay D [J]       delivery D (+ up to J) ticks late in lockstep, milliseconds in real time
  cut LINK          a link delivers nothing;  heal [LINK]: undo cuts and partitions (or one cut)
  partition G/G     e.g. 0-4/5-9: links between groups deliver nothing
  silence R         robot R stops sending;  unsilence R
  kill R            SIGKILL robot R's process;  hang R [S]: SIGSTOP it (for S simulated seconds)
  revive R          respawn a killed robot (it remembers nothing) or SIGCONT a hung one
  status            the faults in force and the robots alive

The command goes over the run's control key with the operator's credentials; the world applies it at the
next tick boundary, records it in events.jsonl and acknowledges it (printed here). A command the world would
refuse (a bad word, a number out of range, a robot not in the run's config.toml) fails here, before any
connection is made."""

from __future__ import annotations

import argparse
import json
import secrets
import sys
import time
from pathlib import Path

from zenfleet.comm import keys
from zenfleet.comm.credentials import read_credentials
from zenfleet.comm.messages import ControlMessage, encode_control
from zenfleet.config import ConfigError, load_config
from zenfleet.config.errors import WAIT_S
from zenfleet.fault_injection.state import ACTIONS, GRAMMAR, FaultState, apply


def parse_words(words: list[str]) -> ControlMessage:
    """Command words to a control message: a required target first, then the numbers, then an optional target
    (`loss P [LINK]`, `hang R [S]`, `heal [LINK]`). ValueError on a bad command; the target and the numbers'
    ranges are checked by `check_command`."""
    if not words or words[0] not in (*GRAMMAR, "status"):
        raise ValueError(f"unknown command {words[0] if words else ''!r}; commands: {', '.join((*ACTIONS, 'status'))}")
    command, rest = words[0], list(words[1:])
    kind, lo, hi = GRAMMAR.get(command, ("", 0, 0))
    required = bool(kind) and not kind.endswith("?")
    fewest, most = lo + required, hi + bool(kind)
    if not fewest <= len(rest) <= most:
        raise ValueError(f"{command} takes {fewest}..{most} arguments, got {len(rest)}")
    target = rest.pop(0) if required else ""
    numbers, rest = rest[:hi], rest[hi:]
    if rest:
        target = rest[0]
    try:
        args = [float(x) for x in numbers]
    except ValueError:
        raise ValueError(f"{command}: numbers expected, got {numbers}") from None
    return ControlMessage(secrets.randbelow(2**62), command, {"target": target, "args": args})


def check_command(msg: ControlMessage, n: int) -> None:
    """The world's own check of a live command (FaultError, a ValueError, if it would refuse it)."""
    if msg.command != "status":
        apply(FaultState(), msg.command, msg.args["target"], tuple(msg.args["args"]), n)


def run_dir_of(run: str) -> Path:
    path = Path(run)
    if not (path / "zenoh").is_dir() and (Path("runs") / run / "zenoh").is_dir():
        path = Path("runs") / run
    if not (path / "zenoh" / "credentials" / "operator.json").is_file():
        raise ValueError(f"{run} is not a fleet run folder (no zenoh/credentials/operator.json)")
    return path


def fleet_size(run_dir: Path) -> int:
    """The run's number of robots, from the config.toml it was started with."""
    try:
        return load_config(run_dir / "config.toml").world.n_robots
    except ConfigError as exc:
        raise ValueError(f"{run_dir / 'config.toml'}: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet fault", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", required=True, help="the run folder (or its id under ./runs)")
    parser.add_argument("--connect", help="router endpoint (default: from the run's credentials)")
    parser.add_argument("--timeout", type=WAIT_S.flag(), default=15.0,
                        help="seconds to wait for the acknowledgement")
    parser.add_argument("--json", action="store_true", help="print the acknowledgement as JSON")
    parser.add_argument("command", nargs=argparse.REMAINDER, help=f"one of: {', '.join((*ACTIONS, 'status'))}")
    args = parser.parse_args(argv)
    try:
        msg = parse_words(args.command)
        run_dir = run_dir_of(args.run)
        creds = read_credentials(run_dir / "zenoh" / "credentials" / "operator.json")
        if not isinstance(creds["run"], str):
            raise ValueError(f"{run_dir / 'zenoh' / 'credentials' / 'operator.json'}: run is not a string")
        keys.check_run_id(creds["run"])
        check_command(msg, fleet_size(run_dir))
    except ValueError as exc:
        print(f"zenfleet fault: {exc}", file=sys.stderr)
        return 2
    from zenfleet.comm.zenoh_session import Bus, client_config_for

    try:
        bus = Bus(client_config_for(creds, args.connect))
    except Exception as exc:  # zenoh.ZError: the router is gone, or refuses us
        print(f"zenfleet fault: cannot reach the run's router: {exc}", file=sys.stderr)
        return 1
    with bus:
        bus.subscribe(keys.world(creds["run"], f"ack/{msg.seq}"))
        bus.watch_alive(keys.alive(creds["run"], "world"))
        deadline = time.monotonic() + args.timeout
        sent = False
        while time.monotonic() < deadline:
            m = bus.get(0.05)
            if m is not None and m.kind == "alive" and not sent:
                bus.put(keys.control(creds["run"], msg.command), encode_control(msg))
                sent = True
            elif m is not None and m.kind == "gone":
                print("zenfleet fault: the world went away", file=sys.stderr)
                return 1
            elif m is not None and m.kind == "put":
                ack = json.loads(m.payload)
                print(json.dumps(ack, indent=2) if args.json else _describe(msg.command, ack))
                return 0 if ack.get("ok") else 1
        print(f"zenfleet fault: no {'world' if not sent else 'acknowledgement'} within {args.timeout} s",
              file=sys.stderr)
        return 1


def _describe(command: str, ack: dict) -> str:
    if not ack.get("ok"):
        return f"refused: {ack.get('error')}"
    if command == "status":
        f = ack["faults"]
        return (f"tick {ack['tick']}: robots alive {ack['alive']}, dropped {ack['dropped']}; loss {f['loss']}, "
                f"burst {f['burst_loss']} x {f['burst_length']}, delay {f['delay']}+{f['jitter']}, cuts {f['cuts']}, "
                f"partition {f['partition']}, silenced {f['silenced']}")
    extra = f" ({ack['latency_ms']} ms)" if "latency_ms" in ack else ""
    return f"{command}: in effect from tick {ack['effective_tick']}{extra}"


if __name__ == "__main__":
    raise SystemExit(main())
