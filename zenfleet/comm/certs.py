"""Per-run TLS material: a certificate authority and one certificate per subject (robots, world, operator, router)."""

from __future__ import annotations

import datetime
import ipaddress
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

TLS_DIR = "tls"
ROUTER = "router"
VALID_DAYS = 30  # a run's certificates need not outlive the run by much


@dataclass(frozen=True)
class Identity:
    """One subject's files: its certificate (PEM), private key (PEM, mode 0600) and the CA certificate."""

    subject: str
    cert: Path
    key: Path
    ca: Path


def _write(path: Path, data: bytes, private: bool) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600 if private else 0o644)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    # PKCS#8: what rustls (zenoh's TLS) reads.
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _name(common_name: str, run: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"zenfleet run {run}"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _alt_names(hosts: list[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in dict.fromkeys(hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def create_authority(directory: Path, run: str) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """ca.pem and ca.key (0600) in `directory`: a self-signed CA for this run only."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    name = _name(f"zenfleet CA {run}"[:64], run)  # a common name has at most 64 characters; O keeps the run
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False),
                           critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    _write(directory / "ca.key", _key_pem(key), private=True)
    _write(directory / "ca.pem", cert.public_bytes(serialization.Encoding.PEM), private=False)
    return key, cert


def issue(directory: Path, run: str, subject: str, ca_key, ca_cert: x509.Certificate,
          hosts: list[str] | None = None) -> Identity:
    """<subject>.pem and <subject>.key (0600), signed by the run's CA; common name = subject (what the router's
    ACL matches). `hosts` (names or IPs) become subject alternative names: the router's must include every
    address clients connect to, since they verify it."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    builder = (x509.CertificateBuilder().subject_name(_name(subject, run)).issuer_name(ca_cert.subject)
               .public_key(key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(now - datetime.timedelta(minutes=5))
               .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                     ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
               .add_extension(_alt_names(hosts or ["localhost", "127.0.0.1"]), critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                              critical=False))
    cert = builder.sign(ca_key, hashes.SHA256())
    _write(directory / f"{subject}.key", _key_pem(key), private=True)
    _write(directory / f"{subject}.pem", cert.public_bytes(serialization.Encoding.PEM), private=False)
    return Identity(subject, directory / f"{subject}.pem", directory / f"{subject}.key", directory / "ca.pem")


def write_certificates(directory: Path, run: str, subjects: list[str],
                       router_hosts: list[str]) -> dict[str, Identity]:
    """In `directory`: the CA, a certificate per subject and the router's (valid for localhost, 127.0.0.1 and
    `router_hosts`: every name or address clients connect to)."""
    directory = Path(directory)
    ca_key, ca_cert = create_authority(directory, run)
    out = {s: issue(directory, run, s, ca_key, ca_cert) for s in subjects}
    out[ROUTER] = issue(directory, run, ROUTER, ca_key, ca_cert, ["localhost", "127.0.0.1", *router_hosts])
    return out


def write_run_certificates(run_dir: Path, run: str, subjects: list[str],
                           router_hosts: list[str]) -> dict[str, Identity]:
    """RUN/zenoh/tls/: a certificate authority for this run only, and every subject's certificate."""
    return write_certificates(Path(run_dir) / "zenoh" / TLS_DIR, run, subjects, router_hosts)


def check_certificates(src: Path, subjects: list[str]) -> None:
    """ValueError naming what a certificates folder lacks, or a certificate whose common name is not its
    subject's or that the folder's authority did not sign."""
    missing = [f for f in ["ca.pem", *(f"{s}.{ext}" for s in subjects for ext in ("pem", "key"))]
               if not (src / f).is_file()]
    if missing:
        raise ValueError(f"{src} lacks {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    ca = x509.load_pem_x509_certificate((src / "ca.pem").read_bytes())
    for s in subjects:
        cert = x509.load_pem_x509_certificate((src / f"{s}.pem").read_bytes())
        if common_name(src / f"{s}.pem") != s:
            raise ValueError(f"{src / f'{s}.pem'} has common name {common_name(src / f'{s}.pem')!r}, not {s!r}")
        try:
            cert.verify_directly_issued_by(ca)
        except (ValueError, TypeError, InvalidSignature):
            raise ValueError(f"{src / f'{s}.pem'} is not signed by {src / 'ca.pem'}") from None


def copy_certificates(src: Path, dst: Path, subjects: list[str]) -> None:
    """A run's certificates from a folder made by `zenfleet certs` (checked first)."""
    check_certificates(src, subjects)
    dst.mkdir(parents=True, exist_ok=True)
    os.chmod(dst, 0o700)
    _write(dst / "ca.pem", (src / "ca.pem").read_bytes(), private=False)
    for s in subjects:
        _write(dst / f"{s}.pem", (src / f"{s}.pem").read_bytes(), private=False)
        _write(dst / f"{s}.key", (src / f"{s}.key").read_bytes(), private=True)


def common_name(cert_path: Path) -> str:
    cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    return cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


_HOST = re.compile(r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")


def check_host(host: str) -> str:
    """A name or address a certificate can be valid for (ValueError otherwise)."""
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    if len(host) > 253 or not _HOST.fullmatch(host):
        raise ValueError(f"not a host name or IP address: {host!r}")
    return host


def main(argv: list[str] | None = None) -> int:
    """`zenfleet certs`: a certificate authority and certificates for a fleet, to reuse with
    `zenfleet run --transport tls --certs DIR` (e.g. a router certificate valid for the lab's host names)."""
    import argparse

    from zenfleet.comm.acl import subjects
    from zenfleet.config.world import ROBOTS

    parser = argparse.ArgumentParser(prog="zenfleet certs", description=main.__doc__)
    parser.add_argument("--out", required=True, help="folder for ca.pem, ca.key and <subject>.pem/.key")
    parser.add_argument("--robots", type=ROBOTS.flag(), default=10, help="certificates robot_00 ... (default 10)")
    parser.add_argument("--router-host", action="append", default=[], metavar="HOST",
                        help="a name or address clients reach the router by (repeatable)")
    parser.add_argument("--name", default="lab", help="the authority's name")
    args = parser.parse_args(argv)
    out = Path(args.out)
    try:
        for host in args.router_host:
            check_host(host)
    except ValueError as exc:
        print(f"zenfleet certs: --router-host: {exc}", file=sys.stderr)
        return 2
    try:
        _name(f"zenfleet CA {args.name}", args.name)  # the authority's common name: at most 64 characters
    except ValueError as exc:
        print(f"zenfleet certs: --name: {exc}", file=sys.stderr)
        return 2
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        print(f"zenfleet certs: --out: {out} exists and is not an empty folder", file=sys.stderr)
        return 2
    try:
        ids = write_certificates(out, args.name, subjects(args.robots), args.router_host)
    except OSError as exc:  # e.g. a parent of --out is a file
        print(f"zenfleet certs: --out: {exc}", file=sys.stderr)
        return 2
    print(f"wrote a certificate authority and {len(ids)} certificates to {out} (keys mode 0600)")
    return 0
