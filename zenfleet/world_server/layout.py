"""Seeded initial layouts: non-overlapping robot start poses and box positions (pure numpy)."""

from __future__ import annotations

import math

import numpy as np

from zenfleet.config.schema import Rect, WorldConfig

# Random sequential placement tries this many candidates per robot before the lattice fallback.
_TRIES_PER_ITEM = 200


def sample_start_poses(
    rng: np.random.Generator, cfg: WorldConfig, keep_out: list[tuple[float, float, float]] = ()
) -> np.ndarray:
    """(N, 3) poses (x, y, yaw) in the start zone, at least `start_clearance_m` apart, yaw uniform [0, 2pi).

    Uniform random sequential placement; when the zone is crowded (it fails) randomly chosen sites of a hexagonal
    lattice are used, which validation guarantees has room. `keep_out` discs
    (x, y, radius) such as boxes and obstacles are avoided as well.
    """
    r, gap = cfg.robot.radius_m, cfg.robot.start_clearance_m
    n = cfg.n_robots
    discs = list(keep_out) + [(ob.x_m, ob.y_m, ob.radius_m) for ob in cfg.obstacles]
    xy = _random_sequential(rng, cfg.start_zone, n, r, 2 * r + gap, discs, gap)
    if xy is None:
        xy = _lattice(rng, cfg.start_zone, n, r, 2 * r + gap, discs, gap)
    yaw = rng.uniform(0.0, 2 * math.pi, size=n)
    return np.column_stack([xy, yaw])


def sample_box_poses(rng: np.random.Generator, cfg: WorldConfig) -> np.ndarray:
    """(B, 3) box poses (x, y, yaw) inside the box region, clear of obstacles and of each other."""
    half_diag = cfg.box.size_m * math.sqrt(2) / 2
    clearance = cfg.box.min_clearance_m
    discs = [(ob.x_m, ob.y_m, ob.radius_m) for ob in cfg.obstacles]
    n = len(cfg.goal_zones)
    xy = _random_sequential(rng, cfg.box_region, n, half_diag, 2 * half_diag + clearance, discs, clearance)
    if xy is None:
        raise ValueError(
            f"could not place {n} boxes {clearance} m apart in world.box_region clear of obstacles: "
            "enlarge the region or lower world.box.min_clearance_m"
        )
    yaw = rng.uniform(0.0, math.pi / 2, size=n)
    return np.column_stack([xy, yaw])


def _random_sequential(rng, zone: Rect, n, radius, min_dist, discs, clearance) -> np.ndarray | None:
    x0, x1, y0, y1 = zone.bounds
    lo = np.array([x0 + radius, y0 + radius])
    hi = np.array([x1 - radius, y1 - radius])
    if np.any(hi < lo):
        return None
    placed: list[np.ndarray] = []
    for _ in range(n):
        for _ in range(_TRIES_PER_ITEM):
            p = rng.uniform(lo, hi)
            if _is_free(p, placed, min_dist, discs, radius, clearance):
                placed.append(p)
                break
        else:
            return None
    return np.array(placed).reshape(n, 2)


def _lattice(rng, zone: Rect, n, radius, spacing, discs, clearance) -> np.ndarray:
    x0, x1, y0, y1 = zone.bounds
    row_pitch = spacing * math.sqrt(3) / 2
    sites = []
    y = y0 + radius
    row = 0
    while y <= y1 - radius + 1e-9:
        x = x0 + radius + (spacing / 2 if row % 2 else 0.0)
        while x <= x1 - radius + 1e-9:
            if _is_free(np.array([x, y]), [], 0.0, discs, radius, clearance):
                sites.append((x, y))
            x += spacing
        y += row_pitch
        row += 1
    if len(sites) < n:
        raise ValueError(
            f"the start zone has room for {len(sites)} robots clear of obstacles and boxes, not {n}: "
            "enlarge world.start_zone or lower world.n_robots"
        )
    # Sites are exactly the minimum distance apart, so they are not jittered: randomness comes from which
    # sites are taken (and the yaws).
    return np.array(sites)[rng.choice(len(sites), size=n, replace=False)]


def _is_free(p, placed, min_dist, discs, radius, clearance) -> bool:
    for q in placed:
        if (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 < min_dist**2:
            return False
    for dx, dy, dr in discs:
        if (p[0] - dx) ** 2 + (p[1] - dy) ** 2 < (radius + dr + clearance) ** 2:
            return False
    return True
