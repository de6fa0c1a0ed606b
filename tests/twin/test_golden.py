"""Golden bits: a short baseline twin episode's world state, maps and ledger, pinned. They change only when the
arithmetic does (a kernel reordered, the physics model changed): then re-pin on purpose, and say why. Like
MuJoCo's own determinism they hold within one CPU class (x86-64 here)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.twin.fleet_env import FleetEnv

# Pinned per CPU class, where they were measured: bit-identical physics holds within one class, not across them
# (SIMD paths differ: an AVX-512 machine and an AVX2 one drift apart in the world's last bits, the robots'
# maps and the ledger stay equal). A class with no pin skips, naming itself: pin it here on such a machine.
GOLDEN = {
    # 2026-12-15, the compiled robot core (numba kernels), the sphere contact proxy and elliptic friction cones
    # (issue 15; the numba ray caster returns MuJoCo's rays bit for bit, so it changed nothing here), on the
    # development machine then (Intel, AVX-512 and AMX).
    "GenuineIntel avx512": {
        "world": "97d487c0a756e581b18d752da3f7020620ce8a5274736b19e25b198f28c8c710",
        "maps": "e2f7b0c3d1470667a996d7a24a737e1f68220890627120c735204a9442382267",
        "ledger": "c33ec456f9bc305d9d2da69ed49347d9fdfb74e852d1f74e3143c54a8dedd097",
    },
    # 2026-12-21, the same code on an AMD EPYC with AVX2 and no AVX-512.
    "AuthenticAMD avx2": {
        "world": "2da4b5e0b6737f6bfa5b32d91dc4a3ae078fb10e2bc37d92e279ef2e3c2a0e2b",
        "maps": "e2f7b0c3d1470667a996d7a24a737e1f68220890627120c735204a9442382267",
        "ledger": "c33ec456f9bc305d9d2da69ed49347d9fdfb74e852d1f74e3143c54a8dedd097",
    },
}


def cpu_class(cpuinfo: str) -> str:
    """The CPU's vendor and widest vector extension, from /proc/cpuinfo's text ("" where it says nothing)."""
    fields = dict(line.split(":", 1) for line in cpuinfo.splitlines() if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    if "vendor_id" not in fields:
        return ""
    flags = set(fields.get("flags", "").split())
    width = "avx512" if "avx512f" in flags else "avx2" if {"avx2", "fma"} <= flags else "base"
    return f"{fields['vendor_id']} {width}"


def this_cpu_class() -> str:
    try:
        return cpu_class(Path("/proc/cpuinfo").read_text())
    except OSError:
        return ""


def _episode(ticks: int = 120) -> dict[str, str]:
    cfg = load_config(None, ["policy.kind=baseline", "seed=3", "topology.name=mh"])
    env = FleetEnv(cfg)
    env.reset(3)
    controller = make_controller(cfg, env.n)
    rngs = [robot_rng(3, i) for i in range(env.n)]
    for _ in range(ticks):
        d = controller.decide(env.brains.view(), env.obs, np.stack([r.random(N_UNIFORMS) for r in rngs]))
        env.step_arrays(d.actions, d.intents, d.forget)
    ledger = env.ledger
    counts = np.stack([ledger.sent, ledger.delivered, ledger.dropped_fault, ledger.bytes_sent])
    return {"world": env.world.state_hash(),
            "maps": hashlib.sha256(env.brains.maps.logodds.tobytes()).hexdigest(),
            "ledger": hashlib.sha256(counts.astype("<i8").tobytes()).hexdigest()}


def test_a_short_baseline_episode_reproduces_its_pinned_bits():
    cls = this_cpu_class()
    if cls not in GOLDEN:
        pytest.skip(f"no golden bits pinned for this CPU class ({cls or 'unknown'}): pin them in GOLDEN")
    got = _episode()
    assert got == GOLDEN[cls], got


def test_the_cpu_class_is_the_vendor_and_the_widest_vector_extension():
    intel = "processor\t: 0\nvendor_id\t: GenuineIntel\nflags\t\t: fpu sse2 avx avx2 fma avx512f amx_tile\n"
    amd = "vendor_id\t: AuthenticAMD\nflags\t\t: fpu sse2 avx fma avx2 sse4a\n"
    assert cpu_class(intel) == "GenuineIntel avx512"
    assert cpu_class(amd) == "AuthenticAMD avx2"
    assert cpu_class("vendor_id : GenuineIntel\nflags : fpu sse2 avx\n") == "GenuineIntel base"
    assert cpu_class("Processor : ARMv8\n") == ""  # no vendor_id line: no class, so no pin applies
