"""`zenfleet router`: a Zenoh router process (router mode, ACL and password file from its config)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

from zenfleet.comm.zenoh_session import init_logging, open_router
from zenfleet.proc import name_process, report_resources


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet router", description=__doc__)
    parser.add_argument("--config", required=True, help="router config (JSON5/JSON), e.g. RUN/zenoh/router.json5")
    args = parser.parse_args(argv)
    name_process("zf-router")
    try:
        cfg = json.loads(Path(args.config).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        print(f"zenfleet router: cannot read {args.config}: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    init_logging()
    session = open_router(cfg)
    endpoint = cfg["listen"]["endpoints"][0]
    print(f"READY router {endpoint}", flush=True)
    while not stop.wait(0.2):
        pass
    report_resources("router")
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
