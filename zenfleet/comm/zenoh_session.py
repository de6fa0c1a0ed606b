"""The one module that imports zenoh: router and client configs, and a small session wrapper (Bus).

Callbacks from zenoh run on zenoh's threads; Bus hands every sample to a thread-safe queue instead, so the
processes do their work on their main thread and wait in short slices (SIGTERM can then be handled)."""

from __future__ import annotations

import base64
import json
import queue
import threading
from typing import NamedTuple

import zenoh

# Reconnect fast after a router restart (inserted as a whole object: single sub-keys are rejected).
RETRY = {"period_init_ms": 100, "period_max_ms": 200, "period_increase_factor": 1.5}
# No shared-memory transport: it costs a 16 MB pool per process, and messages then travel the same way
# whether the processes share a host or not.
NO_SHM = {"enabled": False}


def _b64(pem: str) -> str:
    return base64.b64encode(pem.encode()).decode()


def router_config(listen: str, access_control: dict | None = None, dictionary_file: str | None = None,
                  tls: dict | None = None) -> dict:
    """A router listening on `listen` (e.g. tcp/127.0.0.1:7447 or tls/...), scouting off, optional ACL, usrpwd
    auth (dictionary_file) or mutual TLS (`tls`: ca_pem, cert_pem, key_pem; clients must present a
    certificate of the same authority)."""
    cfg: dict = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}, "delay": 0},
        "transport": {"shared_memory": NO_SHM},
    }
    if dictionary_file:
        cfg["transport"]["auth"] = {"usrpwd": {"dictionary_file": dictionary_file}}
    if tls is not None:
        cfg["transport"]["link"] = {"tls": {"root_ca_certificate_base64": _b64(tls["ca_pem"]),
                                            "listen_certificate_base64": _b64(tls["cert_pem"]),
                                            "listen_private_key_base64": _b64(tls["key_pem"]),
                                            "enable_mtls": True}}
    if access_control is not None:
        cfg["access_control"] = access_control
    return cfg


def client_config(connect: str, user: str | None = None, password: str | None = None, lease_ms: int = 1000,
                  tls: dict | None = None) -> dict:
    """A client of one router only: multicast and gossip scouting off, so it cannot reach peers directly.
    Authenticated by user and password, or by its certificate (`tls`: ca_pem, cert_pem, key_pem) over mTLS."""
    cfg: dict = {
        "mode": "client",
        "connect": {"endpoints": [connect], "retry": RETRY},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}, "shared_memory": NO_SHM},
    }
    if user is not None:
        cfg["transport"]["auth"] = {"usrpwd": {"user": user, "password": password}}
    if tls is not None:
        cfg["transport"]["link"]["tls"] = {"root_ca_certificate_base64": _b64(tls["ca_pem"]),
                                           "connect_certificate_base64": _b64(tls["cert_pem"]),
                                           "connect_private_key_base64": _b64(tls["key_pem"]),
                                           "enable_mtls": True}
    return cfg


def client_config_for(creds: dict, connect: str | None = None, lease_ms: int = 1000) -> dict:
    """The client config a credentials file (zenfleet.comm.credentials) describes; `connect` overrides its
    endpoint (another host's address)."""
    endpoint = connect or creds["connect"]
    if creds.get("auth", "usrpwd") == "tls":
        return client_config(endpoint, lease_ms=lease_ms, tls=creds)
    return client_config(endpoint, creds["user"], creds["password"], lease_ms=lease_ms)


def to_zenoh(cfg: dict) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(cfg))


class Message(NamedTuple):
    """A sample as the processes see it: kind is "put", "delete" (data) or "alive", "gone" (liveliness)."""

    key: str
    payload: bytes
    kind: str


class Bus:
    """A zenoh session whose incoming samples all land in one queue (`inbox`)."""

    def __init__(self, cfg: dict):
        self.session = zenoh.open(to_zenoh(cfg))
        # SimpleQueue: the callbacks run on zenoh's threads and hold the GIL while they put; keep them short.
        self.inbox: queue.SimpleQueue[Message] = queue.SimpleQueue()
        self._handles: list = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()

    def subscribe(self, key_expr: str, remote_only: bool = True) -> None:
        """Samples on key_expr go to the inbox. remote_only: ignore this session's own puts, which would
        otherwise reach its own subscribers without passing the router (and its ACL)."""
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY

        put, delete = zenoh.SampleKind.PUT, "delete"

        def on_sample(sample: zenoh.Sample) -> None:
            self.inbox.put(Message(str(sample.key_expr), sample.payload.to_bytes(),
                                   "put" if sample.kind == put else delete))

        self._handles.append(self.session.declare_subscriber(key_expr, on_sample, allowed_origin=origin))

    def watch_alive(self, key_expr: str) -> None:
        """Liveliness tokens matching key_expr: present ones now and every change later, as alive/gone."""

        def on_token(sample: zenoh.Sample) -> None:
            kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
            self.inbox.put(Message(str(sample.key_expr), b"", kind))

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

    def get(self, timeout_s: float) -> Message | None:
        try:
            return self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            return None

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


def open_router(cfg: dict) -> zenoh.Session:
    return zenoh.open(to_zenoh(cfg))


def init_logging() -> None:
    """Zenoh's own logs from RUST_LOG (e.g. zenoh::net::routing::interceptor::access_control=trace shows
    ACL denials, which are otherwise silent)."""
    zenoh.try_init_log_from_env()
