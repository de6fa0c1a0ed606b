"""The detection behind the fleet tests' skips (optional system parts), both answers of each."""

from __future__ import annotations

import subprocess


def _allowed() -> None:
    return None


def _refused() -> None:
    raise subprocess.CalledProcessError(1, ["ip", "netns", "add"], stderr="Operation not permitted")


def test_network_namespaces_are_usable_as_root_with_iproute2_where_the_sandbox_allows(netns_problem):
    assert netns_problem(0, "/usr/sbin/ip", _allowed) is None


def test_network_namespaces_are_not_usable_otherwise_and_the_reason_says_why(netns_problem):
    assert netns_problem(1000, "/usr/sbin/ip", _allowed) == "needs root (network namespaces)"
    assert netns_problem(0, None, _allowed) == "needs iproute2 (`ip netns`)"
    assert "Operation not permitted" in netns_problem(0, "/usr/sbin/ip", _refused)
