"""Per-run credentials and the router's files: random passwords or TLS certificates, written mode 0600."""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

from zenfleet.comm import keys
from zenfleet.comm.acl import subjects

DIR = "zenoh"


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.chmod(path, 0o600)


def write_run_credentials(run_dir: Path, run: str, n_robots: int, endpoint: str, auth: str = "usrpwd",
                          router_hosts: tuple[str, ...] = (), certs_dir: Path | None = None) -> dict[str, Path]:
    """One `zenoh/credentials/<subject>.json` per subject, mode 0600. Returns subject -> file.

    `usrpwd`: {auth, user, password, connect, run, subject} and the router's `zenoh/passwords.txt`.
    `tls`: {auth, subject, connect, run, ca_pem, cert_pem, key_pem}, one self-contained file to copy to another
    host, from the certificates in `zenoh/tls/` (a per-run authority, or those of `certs_dir` made by
    `zenfleet certs`); the router's certificate is valid for localhost, 127.0.0.1 and `router_hosts`."""
    cred_dir = Path(run_dir) / DIR / "credentials"
    cred_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(cred_dir, 0o700)
    if auth == "tls":
        return _write_tls_credentials(Path(run_dir), run, n_robots, endpoint, router_hosts, certs_dir)
    if auth != "usrpwd":
        raise ValueError(f"unknown auth {auth!r}")
    files, lines = {}, []
    for subject in subjects(n_robots):
        password = secrets.token_urlsafe(18)
        lines.append(f"{subject}:{password}")
        path = cred_dir / f"{subject}.json"
        _write_private(path, json.dumps({"auth": "usrpwd", "user": subject, "password": password,
                                         "connect": endpoint, "run": run, "subject": subject}, indent=2) + "\n")
        files[subject] = path
    _write_private(Path(run_dir) / DIR / "passwords.txt", "\n".join(lines) + "\n")
    return files


def _write_tls_credentials(run_dir: Path, run: str, n_robots: int, endpoint: str, router_hosts: tuple[str, ...],
                           certs_dir: Path | None) -> dict[str, Path]:
    from zenfleet.comm.certs import ROUTER, TLS_DIR, copy_certificates, write_run_certificates

    tls_dir = run_dir / DIR / TLS_DIR
    if certs_dir is not None:
        copy_certificates(Path(certs_dir), tls_dir, [*subjects(n_robots), ROUTER])
    else:
        write_run_certificates(run_dir, run, subjects(n_robots), list(router_hosts))
    files = {}
    for subject in subjects(n_robots):
        path = run_dir / DIR / "credentials" / f"{subject}.json"
        _write_private(path, json.dumps({"auth": "tls", "subject": subject, "connect": endpoint, "run": run,
                                         **pems(tls_dir, subject)}, indent=2) + "\n")
        files[subject] = path
    return files


def pems(tls_dir: Path, subject: str) -> dict[str, str]:
    """ca_pem, cert_pem and key_pem of one subject from a certificates folder."""
    return {"ca_pem": (tls_dir / "ca.pem").read_text(), "cert_pem": (tls_dir / f"{subject}.pem").read_text(),
            "key_pem": (tls_dir / f"{subject}.key").read_text()}


def read_credentials(path: str | Path) -> dict:
    """A credentials file; ValueError unless it has what its auth needs (user and password, or the PEMs),
    connect and run."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read credentials {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"credentials {path} are not a JSON object")
    needed = {"ca_pem", "cert_pem", "key_pem"} if data.get("auth") == "tls" else {"user", "password"}
    missing = (needed | {"connect", "run"}) - set(data)
    if missing:
        raise ValueError(f"credentials {path} lack {sorted(missing)}")
    if not isinstance(data["run"], str):
        raise ValueError(f"credentials {path}: run must be a string")
    try:
        keys.check_run_id(data["run"])
    except ValueError as exc:
        raise ValueError(f"credentials {path}: {exc}") from None
    return data


def write_router_config(run_dir: Path, config: dict) -> Path:
    """zenoh/router.json5: the router's whole config, the compiled ACL included (mode 0600: it names the
    password file)."""
    path = Path(run_dir) / DIR / "router.json5"
    _write_private(path, json.dumps(config, indent=2) + "\n")
    return path
