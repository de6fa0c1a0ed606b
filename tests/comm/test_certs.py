"""TLS material: the per-run authority, certificates named for their subjects, private keys 0600, checks."""

from __future__ import annotations

import ipaddress
import json
import os
import stat

import pytest
from cryptography import x509

from zenfleet.comm.acl import compile_acl, subjects
from zenfleet.comm.certs import ROUTER, check_certificates, common_name, create_authority, issue, write_certificates
from zenfleet.comm.credentials import read_credentials, write_run_credentials
from zenfleet.topologies import graphs


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_a_run_authority_signs_one_certificate_per_subject(tmp_path):
    ids = write_certificates(tmp_path / "tls", "r1", subjects(3), ["10.77.1.1", "fleet.lab"])
    assert set(ids) == {*subjects(3), ROUTER}
    ca = x509.load_pem_x509_certificate((tmp_path / "tls" / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for subject, ident in ids.items():
        cert = x509.load_pem_x509_certificate(ident.cert.read_bytes())
        assert common_name(ident.cert) == subject
        cert.verify_directly_issued_by(ca)
        assert mode(ident.key) == 0o600
    san = x509.load_pem_x509_certificate(ids[ROUTER].cert.read_bytes()).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert set(san.get_values_for_type(x509.IPAddress)) == {ipaddress.ip_address("127.0.0.1"),
                                                            ipaddress.ip_address("10.77.1.1")}
    assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "fleet.lab"}
    assert mode(tmp_path / "tls" / "ca.key") == 0o600 and mode(tmp_path / "tls") == 0o700


def test_check_certificates_names_what_is_wrong(tmp_path):
    write_certificates(tmp_path / "good", "lab", subjects(2), [])
    check_certificates(tmp_path / "good", [*subjects(2), ROUTER])
    with pytest.raises(ValueError, match="lacks robot_02.pem"):
        check_certificates(tmp_path / "good", subjects(3))
    # a certificate from another authority under a valid name
    key, ca = create_authority(tmp_path / "evil", "evil")
    issue(tmp_path / "evil", "evil", "robot_01", key, ca)
    (tmp_path / "good" / "robot_01.pem").write_bytes((tmp_path / "evil" / "robot_01.pem").read_bytes())
    with pytest.raises(ValueError, match="not signed by"):
        check_certificates(tmp_path / "good", subjects(2))
    # a file whose common name is another subject's
    (tmp_path / "good" / "robot_01.pem").write_bytes((tmp_path / "good" / "robot_00.pem").read_bytes())
    with pytest.raises(ValueError, match="common name 'robot_00'"):
        check_certificates(tmp_path / "good", subjects(2))


def test_tls_credentials_are_self_contained_and_private(tmp_path):
    files = write_run_credentials(tmp_path, "r1", 2, "tls/127.0.0.1:7447", "tls")
    assert set(files) == set(subjects(2))
    creds = read_credentials(files["robot_01"])
    assert creds["auth"] == "tls" and creds["connect"] == "tls/127.0.0.1:7447"
    assert creds["cert_pem"] == (tmp_path / "zenoh" / "tls" / "robot_01.pem").read_text()
    assert "PRIVATE KEY" in creds["key_pem"] and mode(files["robot_01"]) == 0o600
    assert not (tmp_path / "zenoh" / "passwords.txt").exists()
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"auth": "tls", "connect": "tls/x:1", "run": "r1", "cert_pem": "x"}))
    with pytest.raises(ValueError, match="ca_pem"):
        read_credentials(bad)


def test_reusing_a_certificates_folder(tmp_path):
    write_certificates(tmp_path / "lab", "lab", subjects(2), ["10.0.0.5"])
    write_run_credentials(tmp_path / "run", "r1", 2, "tls/10.0.0.5:7447", "tls", certs_dir=tmp_path / "lab")
    copied = tmp_path / "run" / "zenoh" / "tls"
    assert (copied / "router.pem").read_bytes() == (tmp_path / "lab" / "router.pem").read_bytes()
    assert mode(tmp_path / "run" / "zenoh" / "tls" / "world.key") == 0o600


def test_the_tls_acl_matches_certificate_common_names():
    acl = compile_acl("r1", graphs.ring(4), "tls")
    assert all(set(s) == {"id", "cert_common_names"} and s["cert_common_names"] == [s["id"]] for s in acl["subjects"])
    plain = compile_acl("r1", graphs.ring(4))
    assert acl["rules"] == plain["rules"] and acl["policies"] == plain["policies"]
    with pytest.raises(ValueError):
        compile_acl("r1", graphs.ring(4), "kerberos")


def test_an_authority_for_the_longest_run_id_is_made(tmp_path):
    """Run ids go to 64 characters, a common name only to 64 in all: the run stays whole in the organisation."""
    run = "r" * 64
    create_authority(tmp_path, run)
    assert len(common_name(tmp_path / "ca.pem")) == 64
    assert run in x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes()).subject.rfc4514_string()
