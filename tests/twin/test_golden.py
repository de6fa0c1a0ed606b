"""Golden bits: a short baseline twin episode's world state, maps and ledger, pinned. They change only when the
arithmetic does (a kernel reordered, the physics model changed): then re-pin on purpose, and say why. Like
MuJoCo's own determinism they hold within one CPU class (x86-64 here)."""

from __future__ import annotations

import hashlib

import numpy as np

from zenfleet.config import load_config
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.twin.fleet_env import FleetEnv

# Pinned 2026-12-15 with the compiled robot core (numba kernels), the sphere contact proxy and elliptic friction
# cones (issue 15; the numba ray caster returns MuJoCo's rays bit for bit, so it changed nothing here).
GOLDEN = {
    "world": "97d487c0a756e581b18d752da3f7020620ce8a5274736b19e25b198f28c8c710",
    "maps": "e2f7b0c3d1470667a996d7a24a737e1f68220890627120c735204a9442382267",
    "ledger": "c33ec456f9bc305d9d2da69ed49347d9fdfb74e852d1f74e3143c54a8dedd097",
}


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
    got = _episode()
    assert got == GOLDEN, got
