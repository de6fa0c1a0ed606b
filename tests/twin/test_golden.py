"""Golden bits: a short baseline twin episode's world state, maps and ledger, pinned. They change only when the
arithmetic does (a kernel reordered, the physics model changed): then re-pin on purpose, and say why. Like
MuJoCo's own determinism they hold within one CPU class (x86-64 here)."""

from __future__ import annotations

import hashlib

import numpy as np

from zenfleet.config import load_config
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.twin.fleet_env import FleetEnv

# Pinned 2026-12-15 with the compiled robot core (numba kernels) and the sphere contact proxy (issue 15).
GOLDEN = {
    "world": "3e2d2ecd9e13f83b0eb8b4d97f9ca1d71d63204ebd740f4239144c446d84f950",
    "maps": "e4a7f4e466ed0b0490c7b4eaf20e68cff226b1c8238e3f97216a9c4213466c20",
    "ledger": "808874695670f9d176d294942777488845fe815eb840a20a3f79348e34765594",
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
