"""The 81-dim observation's layout: what the trainer, the policy and the robots agree on (built in robot_agent).

Built only from the robot's own sensors, its own map and memories, and the messages it received: a robot
knows the others only through communication (and whatever its LiDAR happens to hit).

| name             | slice | what (units)                                        | normalisation              |
| ---------------- | ----- | --------------------------------------------------- | -------------------------- |
| lidar_sectors    | 0:24  | min range per 15 deg sector, sector 0 ahead, CCW (m) | / max_range: [0, 1]        |
| odom_xy          | 24:26 | odometry position estimate (m)                      | / (arena/2), clip [-1, 1]  |
| odom_heading     | 26:28 | cos, sin of the odometry yaw                        | [-1, 1]                    |
| odom_motion      | 28:30 | ds (m), dyaw (rad) over the last step               | / (speed*dt), clip [-1, 1] |
| imu              | 30:32 | gyro (rad/s), forward acceleration (m/s^2)          | / turn rate, / 5; clip     |
| action_history   | 32:47 | last 3 actions one-hot, most recent first           | {0, 1}                     |
| neighbours_heard | 47:48 | in-neighbours heard this tick                       | / in-degree: [0, 1]        |
| neighbours_near  | 48:56 | 2 nearest recently heard: range, cos, sin bearing,  | range / arena, age /       |
|                  |       | age in ticks; absent: (1, 0, 0, 1)                  | memory: [0, 1], [-1, 1]    |
| map_patch        | 56:72 | own map on a robot-aligned 4 x 4 grid, 0.4 m apart  | tanh(L/2): -1 free,        |
|                  |       |                                                     | 0 unknown, +1 occupied     |
| target_box       | 72:77 | the robot's box (below): known, range, cos, sin     | range / arena, age / 50:   |
|                  |       | bearing, age; absent: (0, 1, 0, 0, 1)               | [0, 1], [-1, 1]            |
| target_goal      | 77:80 | its goal seen from the box: cos, sin of direction   | distance / arena: [0, 1]   |
|                  |       | (relative to the heading), distance; absent: 0,0,1  |                            |
| episode_clock    | 80:81 | ticks since reset                                   | / episode_steps: [0, 1]    |

The robot's box is chosen by `policy.target_box`, and a checkpoint records which (its layout version):
- `nearest` (v1): the nearest known box not believed delivered;
- `assigned` (v2): the nearest of those that fewer than BOX_CREW recently heard neighbours are nearer to (from
  the poses they report), so the robots of a fleet that hear each other spread over the boxes as the
  scripted baseline's claims spread them; absent when every known box has its crew nearer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zenfleet.robot_io.actions import N_ACTIONS

TARGET_BOX_RULES = ("nearest", "assigned")  # index + 1 is the layout version a checkpoint records
BOX_CREW = 2  # robots per box: the baseline claims no box that has this many, the assigned box rule likewise
N_SECTORS = 24
HISTORY = 3


@dataclass(frozen=True)
class Feature:
    name: str
    size: int
    low: float  # documented range of every entry
    high: float


LAYOUT: tuple[Feature, ...] = (
    Feature("lidar_sectors", N_SECTORS, 0.0, 1.0),
    Feature("odom_xy", 2, -1.0, 1.0),
    Feature("odom_heading", 2, -1.0, 1.0),
    Feature("odom_motion", 2, -1.0, 1.0),
    Feature("imu", 2, -1.0, 1.0),
    Feature("action_history", HISTORY * N_ACTIONS, 0.0, 1.0),
    Feature("neighbours_heard", 1, 0.0, 1.0),
    Feature("neighbours_near", 8, -1.0, 1.0),
    Feature("map_patch", 16, -1.0, 1.0),
    Feature("target_box", 5, -1.0, 1.0),
    Feature("target_goal", 3, -1.0, 1.0),
    Feature("episode_clock", 1, 0.0, 1.0),
)


def _slices() -> dict[str, slice]:
    out, start = {}, 0
    for f in LAYOUT:
        out[f.name] = slice(start, start + f.size)
        start += f.size
    return out


SLICES = _slices()
OBS_DIM = sum(f.size for f in LAYOUT)
assert OBS_DIM == 81, OBS_DIM
OBS_LOW = np.concatenate([np.full(f.size, f.low) for f in LAYOUT])
OBS_HIGH = np.concatenate([np.full(f.size, f.high) for f in LAYOUT])


def layout_version(target_box: str) -> int:
    """The observation layout version of a `policy.target_box` rule."""
    return TARGET_BOX_RULES.index(target_box) + 1


def box_crew(target_box: str) -> int:
    """The observation kernel's crew argument: BOX_CREW for `assigned`, 0 (no crew rule) for `nearest`."""
    return BOX_CREW if target_box == "assigned" else 0
