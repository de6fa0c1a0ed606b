"""The one module that imports zenoh: router and client configs, and a small session wrapper (Bus).

Callbacks from zenoh run on zenoh's threads; Bus hands every sample to a thread-safe queue instead, so the
processes do their work on their main thread and wait in short slices (SIGTERM can then be handled)."""

from __future__ import annotations

import base64
import json
import queue
import threading
from collections import Counter
from typing import NamedTuple

import zenoh

# Reconnect fast after a router restart (inserted as a whole object: single sub-keys are rejected).
RETRY = {"period_init_ms": 100, "period_max_ms": 200, "period_increase_factor": 1.5}
# No shared-memory transport: it costs a 16 MB pool per process, and messages then travel the same way
# whether the processes share a host or not.
NO_SHM = {"enabled": False}
# Zenoh's own default is 1 GiB; runs set theirs from the largest valid message (MessageLimits.max_message_bytes).
DEFAULT_MAX_MESSAGE_BYTES = 1 << 20
# Zenoh's own close can block ~10 s (a client mid-reconnect to a router that is gone: eclipse-zenoh/zenoh#2675):
# a process that is leaving anyway waits this long for it, then leaves without it (close_within).
CLOSE_WAIT_S = 2.0
# When a session's router link goes, zenoh reports it and the liveliness tokens it takes with it in either order
# (measured), within this: a token gone this shortly before the link went went with the link. 50 ms held on a
# quiet machine; under CI load a router restart once had a token go more than 50 ms before the link did (a
# robot counted lost that never left), so the margin is wider. Only unplanned losses wait for it: a kill the
# world asked for counts at once.
LINK_RACE_S = 0.25


def _b64(pem: str) -> str:
    return base64.b64encode(pem.encode()).decode()


def router_config(listen: str, access_control: dict | None = None, dictionary_file: str | None = None,
                  tls: dict | None = None, max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES) -> dict:
    """A router listening on `listen` (e.g. tcp/127.0.0.1:7447 or tls/...), scouting off, optional ACL, usrpwd
    auth (dictionary_file) or mutual TLS (`tls`: ca_pem, cert_pem, key_pem; clients must present a
    certificate of the same authority)."""
    cfg: dict = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}, "delay": 0},
        "transport": {"shared_memory": NO_SHM, "link": {"rx": {"max_message_size": max_message_bytes}}},
    }
    if dictionary_file:
        cfg["transport"]["auth"] = {"usrpwd": {"dictionary_file": dictionary_file}}
    if tls is not None:
        cfg["transport"]["link"]["tls"] = {"root_ca_certificate_base64": _b64(tls["ca_pem"]),
                                            "listen_certificate_base64": _b64(tls["cert_pem"]),
                                            "listen_private_key_base64": _b64(tls["key_pem"]),
                                            "enable_mtls": True}
    if access_control is not None:
        cfg["access_control"] = access_control
    return cfg


def client_config(connect: str, user: str | None = None, password: str | None = None, lease_ms: int = 1000,
                  tls: dict | None = None, max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES) -> dict:
    """A client of one router only: multicast and gossip scouting off, so it cannot reach peers directly.
    Authenticated by user and password, or by its certificate (`tls`: ca_pem, cert_pem, key_pem) over mTLS."""
    cfg: dict = {
        "mode": "client",
        "connect": {"endpoints": [connect], "retry": RETRY},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}, "rx": {"max_message_size": max_message_bytes}},
                      "shared_memory": NO_SHM},
    }
    if user is not None:
        cfg["transport"]["auth"] = {"usrpwd": {"user": user, "password": password}}
    if tls is not None:
        cfg["transport"]["link"]["tls"] = {"root_ca_certificate_base64": _b64(tls["ca_pem"]),
                                           "connect_certificate_base64": _b64(tls["cert_pem"]),
                                           "connect_private_key_base64": _b64(tls["key_pem"]),
                                           "enable_mtls": True}
    return cfg


def client_config_for(creds: dict, connect: str | None = None, lease_ms: int = 1000,
                      max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES) -> dict:
    """The client config a credentials file (zenfleet.comm.credentials) describes; `connect` overrides its
    endpoint (another host's address)."""
    endpoint = connect or creds["connect"]
    if creds.get("auth", "usrpwd") == "tls":
        return client_config(endpoint, lease_ms=lease_ms, tls=creds, max_message_bytes=max_message_bytes)
    return client_config(endpoint, creds["user"], creds["password"], lease_ms=lease_ms,
                         max_message_bytes=max_message_bytes)


def to_zenoh(cfg: dict) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(cfg))


class Message(NamedTuple):
    """A sample as the processes see it: kind is "put", "delete" (data), "alive", "gone" (liveliness) or
    "link_up", "link_down" (this session's connection to its router; key "")."""

    key: str
    payload: bytes
    kind: str


# Per key, at most this many samples (and bytes) wait in the inbox; more are dropped and counted (a KEEP_ALL
# queue of bounded depth, as a ROS 2 subscription's): a flood on one key costs that key, never memory or the
# other keys. Liveliness and link events share the queue under their own keys.
QUEUE_DEPTH = 64
QUEUE_BYTES = 8 * 1024 * 1024
MAX_PER_DRAIN = 256  # messages handled per Bus.drain
MAX_QUEUED_KEYS = 4096  # distinct keys with samples waiting (the ACL bounds them far lower)


class Bus:
    """A zenoh session whose incoming samples all land in one bounded queue (`get`); `overflow` counts, per
    key, the samples dropped because that key's share of the queue was full."""

    def __init__(self, cfg: dict, depth: int = QUEUE_DEPTH, max_bytes: int = QUEUE_BYTES):
        try:
            self.session = zenoh.open(to_zenoh(cfg))
        except zenoh.ZError as exc:  # no router there, or it refuses us
            raise ConnectionError(f"cannot open a zenoh session to {cfg['connect']['endpoints']}: {exc}") from None
        # queue.Queue, not SimpleQueue: CPython 3.11's SimpleQueue.get(timeout) can wait forever when its
        # deadline passes inside its own retry loop (it then passes a negative timeout, which means "no
        # timeout"): seen here twice, a test stuck 20 minutes in get(timeout=0.0001) on a loaded machine.
        self.inbox: queue.Queue[Message] = queue.Queue()
        self.depth, self.max_bytes = depth, max_bytes
        self.overflow: Counter[str] = Counter()
        self._queued: dict[str, list[int]] = {}  # key -> [samples, bytes] waiting in the inbox
        self._handles: list = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()
        self.link_up = threading.Event()
        self._link_messages = False

        def on_transport(event) -> None:
            if event.transport.whatami == zenoh.WhatAmI.ROUTER:
                up = event.kind == zenoh.SampleKind.PUT
                self.link_up.set() if up else self.link_up.clear()
                if self._link_messages:
                    self._offer(Message("", b"", "link_up" if up else "link_down"))

        self._handles.append(self.session.info.declare_transport_events_listener(on_transport, history=True))
        if self.session.info.routers_zid():  # connected now (the listener's history may come a moment later)
            self.link_up.set()

    def watch_link(self) -> None:
        """From now on, this session's link to its router going down or up arrives as link_down / link_up."""
        self._link_messages = True

    @property
    def connected(self) -> bool:
        """Whether this session is connected to its router now."""
        return self.link_up.is_set()

    def _offer(self, m: Message) -> None:
        """Queue `m` unless its key's share is full (then count it dropped)."""
        size = len(m.payload)
        with self._lock:
            slot = self._queued.get(m.key)
            if slot is None:
                if len(self._queued) >= MAX_QUEUED_KEYS:
                    self.overflow["*"] += 1
                    return
                slot = self._queued[m.key] = [0, 0]
            if slot[0] >= self.depth or slot[1] + size > self.max_bytes:
                self.overflow[m.key] += 1
                return
            slot[0] += 1
            slot[1] += size
        self.inbox.put(m)

    def take_overflow(self) -> Counter[str]:
        """The overflow counts since the last call (and resets them)."""
        with self._lock:
            out, self.overflow = self.overflow, Counter()
        return out

    def subscribe(self, key_expr: str, remote_only: bool = True) -> None:
        """Samples on key_expr go to the inbox. remote_only: ignore this session's own puts, which would
        otherwise reach its own subscribers without passing the router (and its ACL)."""
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY

        put, delete = zenoh.SampleKind.PUT, "delete"

        def on_sample(sample: zenoh.Sample) -> None:
            self._offer(Message(str(sample.key_expr), sample.payload.to_bytes(),
                                "put" if sample.kind == put else delete))

        self._handles.append(self.session.declare_subscriber(key_expr, on_sample, allowed_origin=origin))

    def watch_alive(self, key_expr: str) -> None:
        """Liveliness tokens matching key_expr: present ones now and every change later, as alive/gone."""

        def on_token(sample: zenoh.Sample) -> None:
            kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
            self._offer(Message(str(sample.key_expr), b"", kind))

        self._handles.append(self.session.liveliness().declare_subscriber(key_expr, on_token, history=True))

    def declare_alive(self, key: str) -> None:
        self._handles.append(self.session.liveliness().declare_token(key))

    def put(self, key: str, payload: bytes) -> None:
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                self._publishers[key] = pub
        pub.put(payload)

    def drain(self, timeout_s: float, handle, limit: int = MAX_PER_DRAIN) -> None:
        """`handle` whatever arrives within timeout_s (at least one message if any comes), at most `limit`
        messages: bounded, so that a flood cannot keep the caller's loop in here."""
        for k in range(limit):
            m = self.get(timeout_s if k == 0 else 0.0)
            if m is None:
                return
            handle(m)

    def get(self, timeout_s: float) -> Message | None:
        try:
            m = self.inbox.get(timeout=timeout_s) if timeout_s > 0 else self.inbox.get_nowait()
        except queue.Empty:
            return None
        with self._lock:
            slot = self._queued[m.key]
            slot[0] -= 1
            slot[1] -= len(m.payload)
            if slot[0] == 0:
                del self._queued[m.key]
        return m

    def close(self) -> None:
        for pub in self._publishers.values():
            pub.undeclare()
        for handle in self._handles:
            try:
                handle.undeclare()
            except zenoh.ZError:
                pass
        self._handles.clear()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def close_within(close, timeout_s: float = CLOSE_WAIT_S) -> bool:
    """Run `close` (a Bus's or a session's) for at most timeout_s, on a thread of its own; True if it finished.
    If not, the caller should leave with os._exit (zenfleet.proc.leave_now): the interpreter's own teardown
    would wait on the same close."""
    done = threading.Event()

    def run() -> None:
        try:
            close()
        except zenoh.ZError:
            pass
        finally:
            done.set()

    threading.Thread(target=run, name="zenoh-close", daemon=True).start()
    return done.wait(timeout_s)


def open_router(cfg: dict) -> zenoh.Session:
    """A router session; ValueError when zenoh refuses the config (a bad key, an endpoint it cannot bind)."""
    try:
        return zenoh.open(to_zenoh(cfg))
    except zenoh.ZError as exc:
        raise ValueError(f"zenoh refused the router config: {exc}") from None


def init_logging() -> None:
    """Zenoh's own logs from RUST_LOG (e.g. zenoh::net::routing::interceptor::access_control=trace shows
    ACL denials, which are otherwise silent)."""
    zenoh.try_init_log_from_env()
