"""A client on a test host (network namespace): subscribe to keys and/or put on one, report what arrived as JSON.

python tests/fleet/netns_probe.py --credentials FILE --connect EP [--sub KEY ...] [--put KEY] [--seconds S]
Prints {"opened": bool, "error": str, "received": {key: count}}."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--credentials", required=True)
    parser.add_argument("--connect", required=True)
    parser.add_argument("--sub", nargs="*", default=[])
    parser.add_argument("--put")
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()
    from zenfleet.comm.credentials import read_credentials
    from zenfleet.comm.zenoh_session import Bus, client_config_for

    try:
        bus = Bus(client_config_for(read_credentials(args.credentials), args.connect))
    except Exception as exc:  # noqa: BLE001 - a refused session is the result
        print(json.dumps({"opened": False, "error": str(exc)[:300], "received": {}}))
        return 0
    for key in args.sub:
        bus.subscribe(key)
    got: Counter = Counter()
    deadline = time.monotonic() + args.seconds
    while time.monotonic() < deadline:
        if args.put:
            bus.put(args.put, b"probe")
        end = time.monotonic() + 0.05
        while (m := bus.get(max(0.0, end - time.monotonic()))) is not None:
            got[m.key] += 1
    bus.close()
    print(json.dumps({"opened": True, "error": "", "received": dict(got)}))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
    raise SystemExit(main())
