"""Specialisation index and inter-module correlation on hand-made logs."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.analysis.behaviour import (
    action_frequencies,
    module_correlation,
    read_trajectory,
    run_behaviour,
    specialisation_index,
    velocity_correlation,
)


def test_specialisation_is_one_for_fixed_roles_and_one_fifth_for_uniform_use():
    fixed = np.array([[0, 3], [0, 3], [0, 3], [0, 3]])
    assert specialisation_index(fixed) == pytest.approx(1.0)
    uniform = np.tile(np.arange(5), 4)[:, None].repeat(3, axis=1)  # every robot uses all 5 actions equally
    assert specialisation_index(uniform) == pytest.approx(0.2)


def test_specialisation_by_hand_and_restricted_to_robots():
    # robot 0: actions 0,0,1,1 -> p = (.5, .5): sum p^2 = .5; robot 1: 2,2,2,4 -> (.75, .25): .625
    actions = np.array([[0, 2], [0, 2], [1, 2], [1, 4]])
    assert action_frequencies(actions)[1].tolist() == [0, 0, 0.75, 0, 0.25]
    assert specialisation_index(actions) == pytest.approx((0.5 + 0.625) / 2)
    assert specialisation_index(actions, robots=[1]) == pytest.approx(0.625)


def test_missing_entries_do_not_count():
    actions = np.array([[0, -1], [0, -1], [1, 2]])
    assert action_frequencies(actions)[1].tolist() == [0, 0, 1, 0, 0]


def test_velocity_correlation_of_copies_opposites_and_still_robots():
    t = np.linspace(0, 6, 200)
    vx = np.column_stack([np.sin(t), np.sin(t), -np.sin(t), np.zeros_like(t)])
    vy = np.column_stack([np.cos(t), np.cos(t), -np.cos(t), np.zeros_like(t)])
    c = velocity_correlation(vx, vy)
    assert c[0, 1] == pytest.approx(1.0)
    assert c[0, 2] == pytest.approx(-1.0)
    assert np.isnan(c[0, 3])


def test_module_matrix_separates_within_and_between():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 500))
    noise = 0.3 * rng.normal(size=(500, 4))
    vx = np.column_stack([a, a, b, b]) + noise  # robots 0,1 move together, 2,3 together, the groups independent
    vy = np.column_stack([b, b, a, a]) * 0 + 0.3 * rng.normal(size=(500, 4))
    m = module_correlation(vx, vy, [[0, 1], [2, 3]])
    expected_x = 1 / (1 + 0.3**2)  # corr of two copies of a unit signal with independent noise of std 0.3
    assert m[0, 0] == pytest.approx(expected_x / 2, abs=0.05)  # y components are uncorrelated: mean of the two
    assert abs(m[0, 1]) < 0.06 and m[0, 1] == pytest.approx(m[1, 0])


def test_run_behaviour_reads_a_trajectory_file(tmp_path):
    lines = ["tick,robot,x_m,y_m,yaw_rad,vx_mps,vy_mps,yaw_rate_radps,action"]
    for tick in range(6):
        for robot in range(4):
            v = (tick % 3) * (1 if robot < 2 else -1)
            lines.append(f"{tick},{robot},0,0,0,{v},{tick % 2},0,{robot % 2}")
    path = tmp_path / "trajectory.csv"
    path.write_text("\n".join(lines) + "\n")
    traj = read_trajectory(path)
    assert traj["action"].shape == (6, 4)
    out = run_behaviour(path, [[0, 1], [2, 3]], robots=[0, 1, 2, 3])
    assert out["specialisation"] == pytest.approx(1.0)
    assert out["corr_m00"] == pytest.approx(1.0)
    assert out["corr_m01"] == pytest.approx(0.0)  # x: -1, y: +1
    assert out["corr_intra"] == pytest.approx(1.0) and out["corr_inter"] == pytest.approx(0.0)
