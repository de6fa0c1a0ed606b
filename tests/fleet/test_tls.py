"""Mutual TLS: the router's ACL on certificate common names, foreign authorities refused, the same run as TCP."""

from __future__ import annotations

import hashlib
import json
import threading
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from zenfleet.comm import keys
from zenfleet.comm.acl import robot_subject
from zenfleet.comm.certs import create_authority, issue
from zenfleet.comm.zenoh_session import Bus, client_config


@pytest.mark.parametrize("name", ["ring", "mh"])
def test_tls_deliveries_match_the_adjacency_exactly(name, tmp_path, zenoh, acl_check):
    a = acl_check.topology(name).adjacency
    with zenoh.router(f"tls-{name}", a, tmp_path, auth="tls") as r:
        assert r.endpoint.startswith("tls/")
        data, everything = acl_check.comm_matrix(r, a)
        assert r.proc.poll() is None
    acl_check.assert_matrix(data, everything, a)


def _open(endpoint: str, tls: dict, timeout_s: float = 10.0):
    out: dict = {}

    def go():
        try:
            out["bus"] = Bus(client_config(endpoint, tls=tls))
        except Exception as exc:  # noqa: BLE001 - the exception is the result
            out["error"] = exc

    t = threading.Thread(target=go, daemon=True)
    t.start()
    t.join(timeout_s)
    assert not t.is_alive(), "opening a TLS session hung"
    return ("bus", out["bus"]) if "bus" in out else ("error", out["error"])


def _pems(folder: Path, subject: str, ca_from: Path | None = None) -> dict:
    return {"ca_pem": ((ca_from or folder) / "ca.pem").read_text(),
            "cert_pem": (folder / f"{subject}.pem").read_text(), "key_pem": (folder / f"{subject}.key").read_text()}


def test_certificates_of_another_authority_or_name_move_nothing(tmp_path, zenoh, acl_check):
    a = acl_check.topology("ring").adjacency
    with zenoh.router("tls-bad", a, tmp_path, auth="tls") as r:
        run = r.run
        rx = r.bus(robot_subject(2))  # robot 2 hears robot 1
        rx.subscribe(keys.comm(run, 1))
        box = zenoh.Inbox(rx)
        # 1. a certificate named robot_01 from another authority: refused at the handshake
        key, ca = create_authority(tmp_path / "evil", "evil")
        issue(tmp_path / "evil", "evil", "robot_01", key, ca)
        kind, value = _open(r.endpoint, _pems(tmp_path / "evil", "robot_01", ca_from=r.run_dir / "zenoh" / "tls"))
        assert kind == "error" and isinstance(value, ConnectionError), value
        # 2. the same, trusting its own authority: the router's certificate is not from it
        kind, value = _open(r.endpoint, _pems(tmp_path / "evil", "robot_01"))
        assert kind == "error", value
        # 3. a genuine certificate of the run's authority for a name that is no subject: connects, moves nothing
        tls_dir = r.run_dir / "zenoh" / "tls"
        ca_key = serialization.load_pem_private_key((tls_dir / "ca.key").read_bytes(), None)
        ca_cert = x509.load_pem_x509_certificate((tls_dir / "ca.pem").read_bytes())
        (tmp_path / "stranger").mkdir()
        issue(tmp_path / "stranger", r.run, "mallory", ca_key, ca_cert)
        kind, stranger = _open(r.endpoint, _pems(tmp_path / "stranger", "mallory", ca_from=tls_dir))
        if kind == "bus":
            r.track(stranger)
            stranger.subscribe(keys.comm(run, 2))
            for _ in range(acl_check.K):
                stranger.put(keys.comm(run, 1), b"intruder")
            zenoh.settle([box, zenoh.Inbox(stranger)])
            assert not zenoh.Inbox(stranger).messages
        genuine = r.bus(robot_subject(1))
        zenoh.until_linked([(box, keys.comm(run, 1), lambda p: genuine.put(keys.comm(run, 1), p))])
        zenoh.settle([box])
        assert not [m for m in box.messages if m.payload == b"intruder"]
        assert r.proc.poll() is None


def why(run: Path) -> str:
    """A failed run's status, error and log tails, for the assertion message."""
    try:
        m = json.loads((run / "manifest.json").read_text())
    except (OSError, ValueError):
        return "no manifest"
    logs = {f.name: f.read_text()[-400:] for f in (run / "logs").glob("*.log")} if (run / "logs").is_dir() else {}
    return f"{m.get('status')}: {m.get('error')}; logs {logs}"


def _hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_tls_run_is_the_tcp_run(tmp_path, zenfleet_cli):
    args = ["--seconds", "6", "--topology", "ring", "--seed", "5", "--json", "--quiet", "--no-figures"]
    tcp = zenfleet_cli("run", *args, "--out", str(tmp_path / "tcp"))
    tls = zenfleet_cli("run", *args, "--transport", "tls", "--out", str(tmp_path / "tls"))
    assert tcp.returncode == 0, why(tmp_path / "tcp")
    assert tls.returncode == 0, why(tmp_path / "tls")
    assert _hash(tmp_path / "tcp" / "trajectory.csv") == _hash(tmp_path / "tls" / "trajectory.csv")
    a, b = json.loads(tcp.stdout), json.loads(tls.stdout)
    assert a["score"] == b["score"] and a["messages"] == b["messages"] and b["ledger_ok"]
    manifest = json.loads((tmp_path / "tls" / "manifest.json").read_text())
    assert manifest["transport"] == "tls" and manifest["router_endpoint"].startswith("tls/127.0.0.1:")
    router = json.loads((tmp_path / "tls" / "zenoh" / "router.json5").read_text())
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True
    assert {s["id"]: s["cert_common_names"] for s in router["access_control"]["subjects"]}["robot_03"] == ["robot_03"]
    assert not (tmp_path / "tls" / "zenoh" / "passwords.txt").exists()


def test_bad_transport_options_fail_before_anything_starts(tmp_path, zenfleet_cli):
    for args, text in ((["--transport", "tcp", "--tls-host", "10.0.0.1"], "need --transport tls"),
                       (["--transport", "tls", "--listen", "tcp/127.0.0.1:7999"], "does not use --transport tls"),
                       (["--transport", "tls", "--certs", str(tmp_path / "none")], "lacks ca.pem")):
        out = tmp_path / "r"
        done = zenfleet_cli("run", *args, "--seconds", "2", "--out", str(out))
        assert done.returncode == 2 and text in done.stderr, done.stderr
        assert not out.exists()


def test_zenfleet_certs_then_run_with_them(tmp_path, zenfleet_cli):
    made = zenfleet_cli("certs", "--out", str(tmp_path / "lab"), "--robots", "3", "--router-host", "10.0.0.5")
    assert made.returncode == 0, made.stderr
    assert zenfleet_cli("certs", "--out", str(tmp_path / "lab")).returncode == 2  # never overwrites
    done = zenfleet_cli("run", "--transport", "tls", "--certs", str(tmp_path / "lab"), "--set", "world.n_robots=3",
                        "--seconds", "2", "--out", str(tmp_path / "r"), "--json", "--quiet", "--no-figures")
    assert done.returncode == 0, why(tmp_path / "r")
    assert (tmp_path / "r" / "zenoh" / "tls" / "ca.pem").read_bytes() == (tmp_path / "lab" / "ca.pem").read_bytes()
