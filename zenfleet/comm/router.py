"""`zenfleet router`: a Zenoh router process (router mode, ACL and password file from its config)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

from zenfleet.comm.zenoh_session import close_within, init_logging, open_router
from zenfleet.proc import die_with_supervisor, leave_now, name_process, report_resources


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet router", description=__doc__)
    parser.add_argument("--config", required=True, help="router config (JSON5/JSON), e.g. RUN/zenoh/router.json5")
    args = parser.parse_args(argv)
    name_process("zf-router")
    die_with_supervisor(signal.SIGTERM)
    try:
        cfg = json.loads(Path(args.config).read_text())
        endpoints = cfg.get("listen", {}).get("endpoints") if isinstance(cfg, dict) else None
        if not isinstance(cfg, dict) or cfg.get("mode") != "router" or not (
                isinstance(endpoints, list) and endpoints and all(isinstance(e, str) for e in endpoints)):
            raise ValueError("not a router config (mode \"router\" and listen.endpoints expected)")
    except (OSError, ValueError) as exc:
        print(f"zenfleet router: --config {args.config}: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    init_logging()
    try:
        session = open_router(cfg)
    except ValueError as exc:
        print(f"zenfleet router: --config {args.config}: {exc}", file=sys.stderr)
        return 2
    endpoint = cfg["listen"]["endpoints"][0]
    print(f"READY router {endpoint}", flush=True)
    while not stop.wait(0.2):
        pass
    report_resources("router")
    if not close_within(session.close):
        leave_now(0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
