"""A scripted baseline (not the paper's method): push known boxes to their goals, explore frontiers otherwise.

It uses only what a robot has: its LiDAR, its odometry, its own map and memories, and what neighbours told
it (their poses and the box each works on). Coordination is through those intents: a robot claims the
nearest known box that fewer than two others work on, and a second pusher takes the slot beside the first
(two robots push a box about twice as fast as one). Without a box to push it drives to the nearest frontier
of its own map (a free cell next to unknown ones), preferring frontiers away from the robots it hears of."""

from __future__ import annotations

import math

import numpy as np

from zenfleet.config.schema import Config
from zenfleet.robot_agent.brain import Decision, RobotView
from zenfleet.robot_io.actions import Action
from zenfleet.robot_io.observation_spec import BOX_CREW

FRONT_DEG = 25.0
AVOID_M = 0.28  # turn away when anything is this close ahead (ranges from the robot centre)
HEADING_TOL_RAD = 0.3
PUSH_ALIGN_RAD = 0.3
REPLAN_TICKS = 25
STUCK_TICKS = 12
GOAL_DEPTH_M = 0.25  # push until the box is believed this close to its zone centre
FORGET_BOX_M = 0.8  # at this distance a box that should be visible but is not is forgotten


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class BaselineController:
    def __init__(self, cfg: Config, n_rows: int):
        self.cfg = cfg
        w = cfg.world
        self.half_diag = w.box.size_m * math.sqrt(2) / 2
        self.radius = w.robot.radius_m
        self.target = np.full(n_rows, -1)
        self.pushing = np.zeros(n_rows, dtype=bool)
        self.explore_goal = np.full((n_rows, 2), np.nan)
        self.replan_at = np.zeros(n_rows, dtype=np.int64)
        self.backoff = np.zeros(n_rows, dtype=np.int64)
        self.progress_pose = np.zeros((n_rows, 3))
        self.progress_tick = np.zeros(n_rows, dtype=np.int64)
        n_beams = w.lidar.n_beams
        idx = np.arange(n_beams)
        half = int(round(n_beams * FRONT_DEG / 360))
        self._front = np.flatnonzero((idx <= half) | (idx >= n_beams - half))  # beam indices, in order
        self._left = np.flatnonzero((idx > half) & (idx <= n_beams // 4 + half))
        self._right = np.flatnonzero((idx < n_beams - half) & (idx >= 3 * n_beams // 4 - half))

    def reset(self) -> None:
        self.target[:] = -1
        self.pushing[:] = False
        self.explore_goal[:] = np.nan
        self.replan_at[:] = 0
        self.backoff[:] = 0
        self.progress_tick[:] = 0

    def decide(self, view: RobotView, obs: np.ndarray, uniforms: np.ndarray) -> Decision:
        n = len(view.ids)
        actions = np.full(n, int(Action.STOP))
        self._stale = np.zeros(view.box_seen_tick.shape, dtype=bool)
        # Python numbers of what is read element by element (one conversion each, not one per read)
        self._box_xy, self._nb_pose = view.box_xy.tolist(), view.neighbour_pose.tolist()
        self._claims_now = self._all_claims(view)
        # Every row's sector minimum and means at once. take() gives C-ordered rows, so each row's mean is the
        # pairwise sum a lone row gets (a boolean mask on axis 1 gives F order: a sequential sum, other bits).
        lidar = view.lidar_m
        self._front_min = lidar.take(self._front, axis=1).min(axis=1).tolist()
        self._left_mean = lidar.take(self._left, axis=1).mean(axis=1).tolist()
        self._right_mean = lidar.take(self._right, axis=1).mean(axis=1).tolist()
        for r in range(n):
            actions[r] = self._act_one(r, view, view.box_visible[r], view.box_in_goal[r],
                                       uniforms[r])
        return Decision(actions, self.target.copy(), self._stale)

    # --- per robot -------------------------------------------------------------------------------------

    def _act_one(self, r, view, visible, in_goal, u) -> int:
        tick = int(view.tick[r])
        pose = view.pose[r]
        if self.backoff[r] > 0:
            self.backoff[r] -= 1
            return int(Action.REVERSE) if self.backoff[r] % 3 else int(Action.TURN_LEFT if u[1] < 0.5
                                                                        else Action.TURN_RIGHT)
        if self._stuck(r, pose, tick):
            self.backoff[r] = 4
            self.pushing[r] = False
            self.explore_goal[r] = np.nan
            return int(Action.REVERSE)
        self._choose_target(r, view, pose, visible, in_goal, tick)
        if self.target[r] >= 0:
            return self._push(r, view, pose)
        self.pushing[r] = False
        return self._explore(r, view, pose, tick, u)

    def _stuck(self, r, pose, tick) -> bool:
        """No progress (position or heading) for STUCK_TICKS while trying to move."""
        moved = math.hypot(pose[0] - self.progress_pose[r, 0], pose[1] - self.progress_pose[r, 1]) > 0.05
        turned = abs(_wrap(pose[2] - self.progress_pose[r, 2])) > 0.3
        if moved or turned or tick == 0:
            self.progress_pose[r] = pose
            self.progress_tick[r] = tick
            return False
        return tick - self.progress_tick[r] > STUCK_TICKS

    def _choose_target(self, r, view, pose, visible, in_goal, tick) -> None:
        box_xy, px, py = self._box_xy[r], float(pose[0]), float(pose[1])
        known = view.box_seen_tick[r] >= 0
        k = int(self.target[r])
        if k >= 0:
            (bx, by), goal = box_xy[k], view.goal_xy[k]
            d = math.hypot(bx - px, by - py)
            near_goal = math.hypot(bx - goal[0], by - goal[1]) < GOAL_DEPTH_M
            if not known[k] or near_goal:
                if near_goal and self.pushing[r]:
                    self.backoff[r] = 3  # leave the delivered box where it is
                self._release(r)
            elif d < FORGET_BOX_M and not visible[k] and abs(self._bearing(pose, box_xy[k])) < 0.6:
                self._stale[r, k] = True  # it should be right ahead and is not: the belief is stale
                self._release(r)
        claims = self._claims(r)
        k = int(self.target[r])
        if k >= 0:
            (bx, by), nb = box_xy[k], self._nb_pose[r]
            mine = math.hypot(bx - px, by - py)
            closer = [j for j in claims[k] if math.hypot(bx - nb[j][0], by - nb[j][1]) < mine]
            if len(closer) >= BOX_CREW:
                self._release(r)
        if self.target[r] < 0:
            free = [k for k in np.flatnonzero(known & ~in_goal).tolist() if len(claims[k]) < BOX_CREW]
            if free:
                dists = [math.hypot(box_xy[k][0] - px, box_xy[k][1] - py) for k in free]
                self.target[r] = free[int(np.argmin(dists))]
                self.pushing[r] = False

    def _release(self, r) -> None:
        self.target[r] = -1
        self.pushing[r] = False

    def _claims(self, r) -> list[list[int]]:
        """Per box, the neighbours heard recently that say they work on it (row r's, this tick)."""
        return self._claims_now[r]

    @staticmethod
    def _all_claims(view) -> list[list[list[int]]]:
        """_claims of every row."""
        out = []
        for recent, intent in zip(view.neighbour_recent.tolist(), view.neighbour_intent.tolist(), strict=True):
            row: list[list[int]] = [[] for _ in range(view.box_xy.shape[1])]
            for j, (heard, k) in enumerate(zip(recent, intent, strict=True)):
                if heard and k >= 0:
                    row[k].append(j)
            out.append(row)
        return out

    def _push(self, r, view, pose) -> int:
        k = self.target[r]
        bx, by = self._box_xy[r][k]
        gx, gy = view.goal_xy[k].tolist()
        norm = max(math.hypot(gx - bx, gy - by), 1e-6)
        ux, uy = (gx - bx) / norm, (gy - by) / norm  # towards the goal
        nx, ny = -uy, ux
        slot = self._slot(r, view, k)
        reach = self.half_diag + self.radius + 0.06
        behind_x, behind_y = bx - ux * reach + nx * slot, by - uy * reach + ny * slot
        px, py, yaw = pose.tolist()
        rx, ry = px - bx, py - by
        box_dist = math.hypot(rx, ry)
        along, across = rx * ux + ry * uy, rx * nx + ry * ny
        push_heading = math.atan2(uy, ux)
        box = np.array([bx, by])
        if self.pushing[r]:
            bearing = self._bearing(pose, box)
            lateral = across - slot
            if box_dist > self.half_diag + self.radius + 0.3 or abs(bearing) > 0.9 or abs(lateral) > 0.2 \
                    or along > 0:
                self.pushing[r] = False  # contact lost or the box slid off: approach again
            else:
                err = _wrap(push_heading - yaw)
                if abs(err) > PUSH_ALIGN_RAD:
                    return int(Action.TURN_LEFT if err > 0 else Action.TURN_RIGHT)
                return int(Action.FORWARD)
        if math.hypot(px - behind_x, py - behind_y) < 0.12:
            err = _wrap(push_heading - yaw)
            if abs(err) <= PUSH_ALIGN_RAD:
                self.pushing[r] = True
                return int(Action.FORWARD)
            return int(Action.TURN_LEFT if err > 0 else Action.TURN_RIGHT)
        waypoint = np.array([behind_x, behind_y])
        if along > -0.1 and box_dist < 1.0:
            # On the goal side of the box: go round it on the side the robot is on.
            side = 1.0 if across >= 0 else -1.0
            off = self.half_diag + self.radius + 0.25
            waypoint = np.array([bx + nx * side * off - ux * 0.2, by + ny * side * off - uy * 0.2])
        return self._steer(r, pose, waypoint, ignore=(box, self.half_diag + 0.1))

    def _slot(self, r, view, k) -> float:
        """Lateral offset behind the box: 0 alone, +-0.12 m (by robot id) when another robot pushes it too."""
        others = self._claims(r)[k]
        if not others:
            return 0.0
        me = int(view.ids[r])
        return 0.12 if me < min(others) else -0.12

    def _explore(self, r, view, pose, tick, u) -> int:
        goal = self.explore_goal[r]
        reached = not np.isnan(goal[0]) and np.hypot(*(goal - pose[:2])) < 0.4
        if np.isnan(goal[0]) or reached or tick >= self.replan_at[r]:
            self.explore_goal[r] = self._frontier(r, view, pose, u)
            self.replan_at[r] = tick + REPLAN_TICKS
        return self._steer(r, pose, self.explore_goal[r])

    def _frontier(self, r, view, pose, u) -> np.ndarray:
        g = view.grid
        cls = view.map_classes(r).reshape(g.ny, g.nx)
        free = cls < 0
        unknown = cls == 0
        near_unknown = np.zeros_like(unknown)
        near_unknown[1:, :] |= unknown[:-1, :]
        near_unknown[:-1, :] |= unknown[1:, :]
        near_unknown[:, 1:] |= unknown[:, :-1]
        near_unknown[:, :-1] |= unknown[:, 1:]
        rows, cols = np.nonzero(free & near_unknown)
        half = self.cfg.world.arena.size_m / 2
        if len(rows) == 0:  # nothing left to discover: wander to a random spot
            return np.array([(u[2] * 2 - 1) * (half - 1), (u[3] * 2 - 1) * (half - 1)])
        xs, ys = g.cell_centres()
        cells = np.column_stack([xs[cols], ys[rows]])
        score = np.hypot(*(cells - pose[:2]).T)
        for j in np.flatnonzero(view.neighbour_recent[r]):
            score = score + 2.0 * np.exp(-np.hypot(*(cells - view.neighbour_pose[r, j, :2]).T) / 1.0)
        return cells[int(np.argmin(score))]

    # --- motion primitives -----------------------------------------------------------------------------

    def _bearing(self, pose, xy) -> float:
        return _wrap(math.atan2(xy[1] - pose[1], xy[0] - pose[0]) - pose[2])

    def _steer(self, r, pose, waypoint, ignore=None) -> int:
        """Turn row r towards the waypoint, drive when facing it; turn away from obstacles close ahead (except
        the disc `ignore` = (centre, radius): the box being approached)."""
        err = self._bearing(pose, waypoint)
        front = self._front_min[r]
        blocked = front < AVOID_M
        if blocked and ignore is not None:
            centre, radius = ignore
            d = math.hypot(centre[0] - pose[0], centre[1] - pose[1])
            blocked = not (abs(self._bearing(pose, centre)) < 0.6 and d < front + radius + 0.2)
        if blocked and abs(err) < math.pi / 2:
            return int(Action.TURN_LEFT if self._left_mean[r] >= self._right_mean[r] else Action.TURN_RIGHT)
        if abs(err) > HEADING_TOL_RAD:
            return int(Action.TURN_LEFT if err > 0 else Action.TURN_RIGHT)
        return int(Action.FORWARD) if not blocked else int(Action.TURN_LEFT)
