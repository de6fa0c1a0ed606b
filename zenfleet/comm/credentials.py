"""Per-run credentials and the router's files: random passwords, written mode 0600 (the audit trail)."""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

from zenfleet.comm.acl import subjects

DIR = "zenoh"


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.chmod(path, 0o600)


def write_run_credentials(run_dir: Path, run: str, n_robots: int, endpoint: str) -> dict[str, Path]:
    """One `zenoh/credentials/<subject>.json` per subject ({user, password, connect, run, subject}) and the
    router's `zenoh/passwords.txt` (user:password lines), all mode 0600. Returns subject -> file."""
    cred_dir = Path(run_dir) / DIR / "credentials"
    cred_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(cred_dir, 0o700)
    files, lines = {}, []
    for subject in subjects(n_robots):
        password = secrets.token_urlsafe(18)
        lines.append(f"{subject}:{password}")
        path = cred_dir / f"{subject}.json"
        _write_private(path, json.dumps({"user": subject, "password": password, "connect": endpoint, "run": run,
                                         "subject": subject}, indent=2) + "\n")
        files[subject] = path
    _write_private(Path(run_dir) / DIR / "passwords.txt", "\n".join(lines) + "\n")
    return files


def read_credentials(path: str | Path) -> dict:
    """A credentials file; ValueError unless it has user, password, connect and run."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read credentials {path}: {exc}") from None
    missing = {"user", "password", "connect", "run"} - set(data)
    if missing:
        raise ValueError(f"credentials {path} lack {sorted(missing)}")
    return data


def write_router_config(run_dir: Path, config: dict) -> Path:
    """zenoh/router.json5: the router's whole config, the compiled ACL included (mode 0600: it names the
    password file)."""
    path = Path(run_dir) / DIR / "router.json5"
    _write_private(path, json.dumps(config, indent=2) + "\n")
    return path
