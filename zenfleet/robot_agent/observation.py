"""The 81-dim observation, built identically in the trainer, the twin and the robot process (a compiled kernel;
the layout is zenfleet/robot_io/observation_spec.py, and the plain numpy reference is in the tests)."""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from zenfleet.robot_io.actions import N_ACTIONS
from zenfleet.robot_io.observation_spec import HISTORY, N_SECTORS, OBS_DIM, SLICES

BOX_AGE_SCALE_TICKS = 50
ACCEL_SCALE_MPS2 = 5.0
PATCH_OFFSETS_M = np.array([-0.6, -0.2, 0.2, 0.6])
PATCH_X, PATCH_Y = (a.ravel() for a in np.meshgrid(PATCH_OFFSETS_M, PATCH_OFFSETS_M, indexing="ij"))

# Where each feature starts (compile-time constants of the kernel).
_LIDAR, _XY, _HEADING, _MOTION, _IMU, _HIST, _HEARD, _NEAR, _PATCH, _BOX, _GOAL, _CLOCK = (
    SLICES[k].start for k in ("lidar_sectors", "odom_xy", "odom_heading", "odom_motion", "imu", "action_history",
                              "neighbours_heard", "neighbours_near", "map_patch", "target_box", "target_goal",
                              "episode_clock"))


@functools.cache
def sector_of_beam(n_beams: int) -> np.ndarray:
    """(n_beams,) the 15-degree sector of each beam; sector s is centred on beam direction s * 15 degrees."""
    idx = np.arange(n_beams)
    return np.floor(((idx + 0.5 * n_beams / N_SECTORS) % n_beams) / (n_beams / N_SECTORS)).astype(np.int64)


@njit(cache=True, nogil=True)
def _clip(v, lo, hi):
    return min(max(v, lo), hi)


@njit(cache=True, nogil=True)
def build_observations(out, rows, lidar_m, sector, max_range_m, poses, odom_delta, gyro_radps, accel_mps2, history,
                       heard_now, in_degree, ids, nb_pose, nb_heard_tick, tick, memory_ticks, logodds, x0_m, y0_m,
                       cell_m, nx, ny, box_xy, box_seen_tick, zone_lo, zone_hi, goal_xy, half_m, size_m, step_ds_m,
                       step_dyaw_rad, turn_rate_radps, episode_steps, box_crew):
    """out[r] (81 float32) of each robot row r in `rows`, from its readings, memories and map (layout: the spec).
    box_crew > 0: the target box is one that fewer than box_crew recently heard neighbours are nearer to."""
    n_beams = lidar_m.shape[1]
    n_robots = nb_pose.shape[1]
    n_boxes = box_xy.shape[1]
    row = np.zeros(OBS_DIM)
    for r in rows:
        row[:] = 0.0
        x, y, yaw = poses[r, 0], poses[r, 1], poses[r, 2]
        c, s = math.cos(yaw), math.sin(yaw)
        t = tick[r]
        for k in range(N_SECTORS):
            row[_LIDAR + k] = np.inf
        for b in range(n_beams):
            k = _LIDAR + sector[b]
            row[k] = min(row[k], lidar_m[r, b])
        for k in range(N_SECTORS):
            row[_LIDAR + k] /= max_range_m
        row[_XY] = _clip(x / half_m, -1.0, 1.0)
        row[_XY + 1] = _clip(y / half_m, -1.0, 1.0)
        row[_HEADING], row[_HEADING + 1] = c, s
        row[_MOTION] = _clip(odom_delta[r, 0] / step_ds_m, -1.0, 1.0)
        row[_MOTION + 1] = _clip(odom_delta[r, 1] / step_dyaw_rad, -1.0, 1.0)
        row[_IMU] = _clip(gyro_radps[r] / turn_rate_radps, -1.0, 1.0)
        row[_IMU + 1] = _clip(accel_mps2[r, 0] / ACCEL_SCALE_MPS2, -1.0, 1.0)
        for h in range(HISTORY):
            if history[r, h] >= 0:
                row[_HIST + h * N_ACTIONS + history[r, h]] = 1.0
        row[_HEARD] = _clip(heard_now[r] / max(in_degree[r], 1.0), 0.0, 1.0)
        # the two nearest neighbours heard from recently (ties: lower id)
        best_d = np.array([np.inf, np.inf])
        best_j = np.array([-1, -1])
        for j in range(n_robots):
            heard = nb_heard_tick[r, j]
            if j == ids[r] or heard < 0 or t - heard > memory_ticks:
                continue
            d = math.hypot(nb_pose[r, j, 0] - x, nb_pose[r, j, 1] - y)
            if d < best_d[0]:
                best_d[1], best_j[1] = best_d[0], best_j[0]
                best_d[0], best_j[0] = d, j
            elif d < best_d[1]:
                best_d[1], best_j[1] = d, j
        for m in range(2):
            k = _NEAR + 4 * m
            j = best_j[m]
            if j < 0:
                row[k], row[k + 3] = 1.0, 1.0
                continue
            bearing = math.atan2(nb_pose[r, j, 1] - y, nb_pose[r, j, 0] - x) - yaw
            row[k] = _clip(best_d[m] / size_m, 0.0, 1.0)
            row[k + 1], row[k + 2] = math.cos(bearing), math.sin(bearing)
            row[k + 3] = _clip((t - nb_heard_tick[r, j]) / memory_ticks, 0.0, 1.0)
        # own map on the robot-aligned patch: tanh(L / 2), +1 off the map
        for p in range(len(PATCH_X)):
            px = x + c * PATCH_X[p] - s * PATCH_Y[p]
            py = y + s * PATCH_X[p] + c * PATCH_Y[p]
            col = math.floor((px - x0_m) / cell_m)
            cr = math.floor((py - y0_m) / cell_m)
            if 0 <= col < nx and 0 <= cr < ny:
                row[_PATCH + p] = math.tanh(logodds[r, cr * nx + col] / np.float32(2.0))
            else:
                row[_PATCH + p] = 1.0
        # the nearest known box not believed delivered (and, with a crew, not already crewed), and its goal
        target, target_d = -1, np.inf
        for k in range(n_boxes):
            bx, by = box_xy[r, k, 0], box_xy[r, k, 1]
            if box_seen_tick[r, k] < 0:
                continue
            if zone_lo[k, 0] <= bx <= zone_hi[k, 0] and zone_lo[k, 1] <= by <= zone_hi[k, 1]:
                continue
            d = math.sqrt((bx - x) ** 2 + (by - y) ** 2)
            if d >= target_d:
                continue
            nearer = 0
            for j in range(n_robots if box_crew > 0 else 0):
                heard = nb_heard_tick[r, j]
                if j == ids[r] or heard < 0 or t - heard > memory_ticks:
                    continue
                if math.hypot(nb_pose[r, j, 0] - bx, nb_pose[r, j, 1] - by) < d:
                    nearer += 1
            if nearer < box_crew or box_crew == 0:
                target, target_d = k, d
        if target < 0:
            row[_BOX + 1], row[_BOX + 4] = 1.0, 1.0
            row[_GOAL + 2] = 1.0
        else:
            bx, by = box_xy[r, target, 0], box_xy[r, target, 1]
            bearing = math.atan2(by - y, bx - x) - yaw
            row[_BOX] = 1.0
            row[_BOX + 1] = _clip(math.hypot(bx - x, by - y) / size_m, 0.0, 1.0)
            row[_BOX + 2], row[_BOX + 3] = math.cos(bearing), math.sin(bearing)
            row[_BOX + 4] = _clip((t - box_seen_tick[r, target]) / BOX_AGE_SCALE_TICKS, 0.0, 1.0)
            gx, gy = goal_xy[target, 0] - bx, goal_xy[target, 1] - by
            direction = math.atan2(gy, gx) - yaw
            row[_GOAL], row[_GOAL + 1] = math.cos(direction), math.sin(direction)
            row[_GOAL + 2] = _clip(math.hypot(gx, gy) / size_m, 0.0, 1.0)
        row[_CLOCK] = min(t / episode_steps, 1.0)
        for k in range(OBS_DIM):
            out[r, k] = row[k]
