"""The 81-dim observation: finite, within the documented ranges, and free of ground-truth leaks."""

from __future__ import annotations

import numpy as np

from tests.conftest import make_config
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.robot_io import observation_spec as spec
from zenfleet.twin.fleet_env import FleetEnv


def test_layout_is_81_contiguous_features():
    assert spec.OBS_DIM == 81
    starts = [spec.SLICES[f.name].start for f in spec.LAYOUT]
    stops = [spec.SLICES[f.name].stop for f in spec.LAYOUT]
    assert starts[0] == 0 and stops[-1] == 81 and starts[1:] == stops[:-1]
    for f in spec.LAYOUT:
        assert f.name in spec.__doc__  # every feature is in the documented table


def test_observations_are_finite_and_within_documented_ranges():
    for kind in ("baseline", "random"):
        cfg = make_config(f"policy.kind={kind}", "seed=4")
        env = FleetEnv(cfg)
        env.reset(4)
        ctrl = make_controller(cfg, env.n)
        rngs = [robot_rng(4, i) for i in range(env.n)]
        seen = []
        for _ in range(150):
            acts, intents = ctrl.act(env.brains, env.frame, env.obs, np.stack([r.random(N_UNIFORMS) for r in rngs]))
            env.step_arrays(acts, intents)
            seen.append(env.obs.copy())
        obs = np.stack(seen)
        assert obs.shape[-1] == 81 and obs.dtype == np.float32 and np.isfinite(obs).all()
        assert (obs >= spec.OBS_LOW - 1e-6).all() and (obs <= spec.OBS_HIGH + 1e-6).all()
        assert obs[..., spec.SLICES["action_history"]].sum(-1).max() == 3  # three one-hot actions
        assert obs[-1, :, spec.SLICES["episode_clock"]].max() == np.float32(150 / 1500)


def _run(far_pose, ticks: int, observer: int):
    """MH fleet, fixed actions; robot 9 alone in the NE corner at `far_pose`, the others in the SW. Returns the
    observer's observation and map at every tick."""
    cfg = make_config("topology.name=mh")
    env = FleetEnv(cfg)
    poses = np.array([[-4.6 + 0.3 * (i % 4), -4.6 + 0.3 * (i // 4), 0.5] for i in range(10)])
    poses[9] = far_pose
    boxes = np.array([[-1.0, -4.5, 0.0], [-2.0, -4.5, 0.0], [-3.0, -3.5, 0.0], [-1.5, -3.0, 0.0]])
    env.reset(1, options={"robot_poses": poses, "box_poses": boxes})
    obs, maps = [env.obs[observer].copy()], [env.brains.maps.logodds[observer].copy()]
    acts = np.array([0, 1, 2, 3, 4, 0, 1, 3, 2, 3])
    for _ in range(ticks):
        env.step_arrays(acts)
        obs.append(env.obs[observer].copy())
        maps.append(env.brains.maps.logodds[observer].copy())
    return np.stack(obs), np.stack(maps)


def test_a_distant_non_neighbour_does_not_leak_into_the_observation():
    # Robot 0 (module 0) is 3 hops from robot 9 (0-3-8-9) and far beyond LiDAR range of it: moving robot 9
    # changes nothing robot 0 holds until robot 9's news can have travelled the three hops.
    obs_a, map_a = _run((4.5, 4.5, 0.0), 3, observer=0)
    obs_b, map_b = _run((3.9, 4.6, 2.0), 3, observer=0)
    assert np.array_equal(obs_a[:3], obs_b[:3]) and np.array_equal(map_a[:3], map_b[:3])
    # The test can fail: robot 8, robot 9's neighbour, holds the difference as soon as 9's first message lands.
    _, map_c = _run((4.5, 4.5, 0.0), 1, observer=8)
    _, map_d = _run((3.9, 4.6, 2.0), 1, observer=8)
    assert np.array_equal(map_c[0], map_d[0]) and not np.array_equal(map_c[1], map_d[1])


def test_a_fleet_of_one_or_two_reports_absent_neighbours():
    for n in (1, 2):
        env = FleetEnv(make_config(f"world.n_robots={n}", 'topology.name="fc"'))
        env.reset(0)
        for _ in range(3):
            env.step_arrays(np.zeros(n, dtype=np.int64))
        near = env.obs[:, spec.SLICES["neighbours_near"]].reshape(n, 2, 4)
        assert near.shape == (n, 2, 4) and np.isfinite(env.obs).all()
        np.testing.assert_array_equal(near[:, n - 1], np.tile([1.0, 0.0, 0.0, 1.0], (n, 1)))  # the missing slot
        if n == 2:
            assert (near[:, 0, 0] < 1.0).all()  # the other robot is heard
