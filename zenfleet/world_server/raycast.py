"""LiDAR fans and sight lines cast in numba, result for result as mujoco.mj_ray on the arena's solid geoms."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numba import njit

from zenfleet.world_server.mjcf import GROUP_SOLID

BOX, CYLINDER = 0, 1  # geom kinds the kernel intersects
STATIC, PLANAR, FREE = 0, 1, 2  # how a geom's body moves: welded to the world, slide x + slide y + hinge z, free
MINVAL = 1e-15  # mjMINVAL: MuJoCo's thresholds, kept so that near-degenerate rays fall the same way
_KINDS = {int(mujoco.mjtGeom.mjGEOM_BOX): BOX, int(mujoco.mjtGeom.mjGEOM_CYLINDER): CYLINDER}
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}  # numpy errors: IEEE division, as MuJoCo's C


@dataclass(frozen=True)
class SolidGeoms:
    """The geoms rays see (one geom group, in id order: mj_ray's order on ties) and how to place them from qpos."""

    geom_id: np.ndarray  # (G,) int32 model geom ids, ascending
    kind: np.ndarray  # (G,) BOX / CYLINDER
    body: np.ndarray  # (G,) body ids (for the casting robot's exclusion)
    size: np.ndarray  # (G, 3) MuJoCo geom_size: half-extents / (radius, half-height, 0)
    source: np.ndarray  # (G,) STATIC / PLANAR / FREE
    qadr: np.ndarray  # (G,) first qpos address of the body's joints (x, y, yaw or the free joint's 7)
    base: np.ndarray  # (G, 3) STATIC: world geom position; PLANAR: body position
    qpos0: np.ndarray  # (G, 3) PLANAR: the joints' reference qpos (x, y, yaw)
    static_mat: np.ndarray  # (G, 9) STATIC: world geom orientation

    @classmethod
    def from_model(cls, m: mujoco.MjModel, group: int = GROUP_SOLID) -> SolidGeoms:
        """Raises ValueError for a geom type or a body motion the kernel does not reproduce."""
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)  # static geoms' world poses, as every ray call recomputes them
        rows = []
        for g in range(m.ngeom):
            rgba_a = m.mat_rgba[m.geom_matid[g], 3] if m.geom_matid[g] >= 0 else m.geom_rgba[g, 3]
            if min(max(int(m.geom_group[g]), 0), 5) != group or rgba_a == 0:  # mj_ray skips invisible geoms
                continue
            kind = _KINDS.get(int(m.geom_type[g]))
            if kind is None:
                raise ValueError(f"ray caster: geom {m.geom(g).name!r} of group {group} is neither box nor cylinder")
            rows.append((g, kind, *_placement(m, d, g)))
        cols = list(zip(*rows, strict=True)) if rows else [()] * 6
        ids = np.array(cols[0], dtype=np.int32)
        return cls(ids, np.array(cols[1], dtype=np.int64), m.geom_bodyid[ids].astype(np.int64),
                   m.geom_size[ids].astype(np.float64).reshape(-1, 3), np.array(cols[2], dtype=np.int64),
                   np.array(cols[3], dtype=np.int64), np.array(cols[4], float).reshape(-1, 3),
                   np.array(cols[5], float).reshape(-1, 3), d.geom_xmat[ids].astype(np.float64).reshape(-1, 9))

    def poses(self, qpos: np.ndarray, out_pos: np.ndarray | None = None, out_mat: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """World poses (W, G, 3) and (W, G, 9) of the solid geoms from qpos (W, nq), as mj_kinematics places them."""
        n, g = qpos.shape[0], len(self.geom_id)
        out_pos = np.empty((n, g, 3)) if out_pos is None else out_pos
        out_mat = np.empty((n, g, 9)) if out_mat is None else out_mat
        place_geoms(self.source, self.qadr, self.base, self.qpos0, self.static_mat, qpos, out_pos, out_mat)
        return out_pos, out_mat

    def cast(self, geom_pos: np.ndarray, geom_mat: np.ndarray, origins: np.ndarray, yaw: np.ndarray, n_beams: int,
             extra_dirs: np.ndarray, exclude_body: np.ndarray, out_dist: np.ndarray, out_geom: np.ndarray) -> None:
        """cast_scans on these geoms (see there)."""
        cast_scans(self.kind, self.size, self.body, self.geom_id, geom_pos, geom_mat, origins, yaw, n_beams,
                   extra_dirs, exclude_body, out_dist, out_geom)


def _placement(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> tuple:
    """(source, qadr, base, qpos0) of geom g; ValueError for a geom or body that moves some other way."""
    b = int(m.geom_bodyid[g])
    if m.body_weldid[b] == 0 and m.body_mocapid[b] < 0:
        return STATIC, 0, tuple(d.geom_xpos[g]), (0.0,) * 3
    name = m.geom(g).name
    if m.geom_sameframe[g] != 1 or m.body_parentid[b] != 0 or m.body_mocapid[b] >= 0:  # 1: mjSAMEFRAME_BODY
        raise ValueError(f"ray caster: geom {name!r} is not in the frame of a jointed child of the world")
    j0, nj = int(m.body_jntadr[b]), int(m.body_jntnum[b])
    types = [int(m.jnt_type[j]) for j in range(j0, j0 + nj)]
    if types == [int(mujoco.mjtJoint.mjJNT_FREE)]:
        return FREE, int(m.jnt_qposadr[j0]), (0.0,) * 3, (0.0,) * 3
    slide, hinge = int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE)
    axes = [tuple(m.jnt_axis[j]) for j in range(j0, j0 + nj)]
    planar = (types == [slide, slide, hinge] and axes == [(1, 0, 0), (0, 1, 0), (0, 0, 1)]
              and not m.jnt_pos[j0 + 2].any() and tuple(m.body_quat[b]) == (1, 0, 0, 0))
    qa = int(m.jnt_qposadr[j0]) if nj else 0
    if not planar or list(m.jnt_qposadr[j0:j0 + 3]) != [qa, qa + 1, qa + 2]:
        raise ValueError(f"ray caster: geom {name!r}'s body is neither free nor planar (slide x, y, hinge z)")
    return PLANAR, qa, tuple(m.body_pos[b]), tuple(m.qpos0[qa:qa + 3])


@njit(**_JIT)
def _quat2mat(w, x, y, z, out):
    """mju_quat2Mat, operation for operation (MuJoCo 3.3+: the diagonal's sums paired)."""
    if w == 1 and x == 0 and y == 0 and z == 0:
        out[:] = 0.0
        out[0] = out[4] = out[8] = 1.0
        return
    q00, q01, q02, q03 = w * w, w * x, w * y, w * z
    q11, q12, q13, q22, q23, q33 = x * x, x * y, x * z, y * y, y * z, z * z
    out[0], out[4], out[8] = (q00 - q22) + (q11 - q33), (q00 + q22) - (q11 + q33), (q00 - q22) - (q11 - q33)
    out[1], out[2], out[3] = 2 * (q12 - q03), 2 * (q13 + q02), 2 * (q12 + q03)
    out[5], out[6], out[7] = 2 * (q23 - q01), 2 * (q13 - q02), 2 * (q23 + q01)


@njit(**_JIT)
def place_geoms(source, qadr, base, qpos0, static_mat, qpos, out_pos, out_mat):
    """Solid geom world poses of each world from its qpos row, as mj_kinematics computes them (see SolidGeoms)."""
    for w in range(qpos.shape[0]):
        for g in range(source.shape[0]):
            pos, mat = out_pos[w, g], out_mat[w, g]
            if source[g] == STATIC:
                pos[:] = base[g]
                mat[:] = static_mat[g]
                continue
            a = qadr[g]
            if source[g] == PLANAR:
                # mj_kinematics: body pos, plus each slide's axis times its travel from qpos0 (0 on the others)
                px, py, pz = base[g, 0] + (qpos[w, a] - qpos0[g, 0]), base[g, 1] + (qpos[w, a + 1] - qpos0[g, 1]), \
                    base[g, 2]
                half = (qpos[w, a + 2] - qpos0[g, 2]) * 0.5
                qw, qx, qy, qz = (1.0, 0.0, 0.0, 0.0) if half == 0 else (math.cos(half), 0.0, 0.0, math.sin(half))
            else:
                px, py, pz = qpos[w, a], qpos[w, a + 1], qpos[w, a + 2]
                qw, qx, qy, qz = qpos[w, a + 3], qpos[w, a + 4], qpos[w, a + 5], qpos[w, a + 6]
            norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)  # mju_normalize4
            if norm < MINVAL:
                qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
            elif abs(norm - 1) > MINVAL:
                inv = 1 / norm
                qw, qx, qy, qz = qw * inv, qx * inv, qy * inv, qz * inv
            _quat2mat(qw, qx, qy, qz, mat)
            pos[0], pos[1], pos[2] = px, py, pz


@njit(inline="always", **_JIT)
def _face(x, side, lpi, lvi, si, lpj, lvj, sj, lpk, lvk, sk):
    """ray_box's face side * size[i] normal to local axis i, folded into the nearest hit so far x."""
    sol = (side * si - lpi) / lvi
    ok = (abs(lvi) > MINVAL) & (sol >= 0) & (abs(lpj + sol * lvj) <= sj) & (abs(lpk + sol * lvk) <= sk)
    return sol if ok & ((x < 0) | (sol < x)) else x


@njit(inline="always", **_JIT)
def _seen(a, b, c, inside):
    """MuJoCo's bounding-sphere pre-test, quadratic a t^2 + 2 b t + c (passed without a look when `inside`):
    ray_quad (MuJoCo 3.3+) rejects det < 0 or a < mjMINVAL, then only the larger root's sign counts."""
    det = b * b - a * c
    return inside | ((det >= 0) & (a >= MINVAL) & (math.sqrt(det) >= b))


@njit(inline="always", **_JIT)
def _box_hit(s0, s1, s2, p0, p1, p2, v0, v1, v2, a, b, c, inside):
    """mj_ray's ray_box on scalars: local origin p, local direction v, the world ray's sphere quadratic (_seen);
    the distance to the surface (the exit from inside), or -1. Branch-free, the losers masked (IEEE division makes
    computing them harmless), so that a sweep over beams vectorises; likewise _cylinder_hit."""
    x = _face(-1.0, -1.0, p0, v0, s0, p1, v1, s1, p2, v2, s2)
    x = _face(x, 1.0, p0, v0, s0, p1, v1, s1, p2, v2, s2)
    x = _face(x, -1.0, p1, v1, s1, p0, v0, s0, p2, v2, s2)
    x = _face(x, 1.0, p1, v1, s1, p0, v0, s0, p2, v2, s2)
    x = _face(x, -1.0, p2, v2, s2, p0, v0, s0, p1, v1, s1)
    x = _face(x, 1.0, p2, v2, s2, p0, v0, s0, p1, v1, s1)
    return x if _seen(a, b, c, inside) else -1.0


@njit(inline="always", **_JIT)
def _cylinder_hit(s0, s1, s2, p0, p1, p2, v0, v1, v2, a, b, c, inside):
    """mj_ray's ray_cylinder (see _box_hit): flat ends, then the round side."""
    x = -1.0
    for side in (-1.0, 1.0):
        sol = (side * s1 - p2) / v2
        q0, q1 = p0 + sol * v0, p1 + sol * v1
        ok = (abs(v2) > MINVAL) & (sol >= 0) & (q0 * q0 + q1 * q1 <= s0 * s0) & ((x < 0) | (sol < x))
        x = sol if ok else x
    qa, qb, qc = v0 * v0 + v1 * v1, v0 * p0 + v1 * p1, p0 * p0 + p1 * p1 - s0 * s0
    det = qb * qb - qa * qc
    root = math.sqrt(det)
    x0, x1 = (-qb - root) / qa, (-qb + root) / qa
    sol = x0 if x0 >= 0 else x1  # ray_quad's smallest non-negative root (negative: none)
    ok = (det >= 0) & (qa >= MINVAL) & (sol >= 0) & (abs(p2 + sol * v2) <= s1) & ((x < 0) | (sol < x))
    x = sol if ok else x
    return x if _seen(a, b, c, inside) else -1.0


@njit(inline="always", **_JIT)
def _hit(box, s0, s1, s2, p0, p1, p2, v0, v1, v2, a, b, c, inside):
    """_box_hit or _cylinder_hit."""
    if box:
        return _box_hit(s0, s1, s2, p0, p1, p2, v0, v1, v2, a, b, c, inside)
    return _cylinder_hit(s0, s1, s2, p0, p1, p2, v0, v1, v2, a, b, c, inside)


@njit(**_JIT)
def _sweep(box, gid, s0, s1, s2, p0, p1, p2, m, dx, dy, c, inside, cs, sn, aa, lo, hi, dist, hit):
    """Beams lo..hi-1 against one geom, keeping each beam's nearest hit. With unsigned indices (no wraparound
    test) and no branch in the loop, it vectorises."""
    for b in range(np.uint64(lo), np.uint64(hi)):
        vx, vy = cs[b], sn[b]
        t = _hit(box, s0, s1, s2, p0, p1, p2, m[0] * vx + m[3] * vy, m[1] * vx + m[4] * vy, m[2] * vx + m[5] * vy,
                 aa[b], vx * dx + vy * dy, c, inside)
        closer = (t >= 0) & ((t < dist[b]) | (dist[b] < 0))
        dist[b] = t if closer else dist[b]
        hit[b] = gid if closer else hit[b]


@njit(**_JIT)
def _fan(kind, size, pos, mat, ox, oy):
    """Horizontal directions (centre angle, half-width) that can hit the geom from (ox, oy): its bounding sphere's
    (MuJoCo's own pre-test) or, from inside that, a box's projected corners'; half-width >= pi: every direction."""
    cx, cy = pos[0] - ox, pos[1] - oy
    d = math.hypot(cx, cy)
    s0, s1, s2 = size[0], size[1], size[2]
    if kind == CYLINDER:  # upright: its disc; tilted: the disc swept along the projected axis
        r = min(math.sqrt(s0 * s0 + s1 * s1), s0 + s1 * math.hypot(mat[2], mat[5]))
    else:
        r = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    centre = math.atan2(cy, cx)
    if d > r:
        return centre, math.asin(r / d)
    if kind == CYLINDER or d < 1e-9:
        return centre, math.pi
    lo, hi = 0.0, 0.0  # corner angles relative to the centre direction; a span < pi means o is outside
    for corner in range(4 if mat[2] == 0 and mat[5] == 0 else 8):  # upright: the top corners shade no more
        ex, ey = cx, cy
        for i in range(3):
            sign = 1.0 if (corner >> i) & 1 else -1.0
            ex += sign * size[i] * mat[i]  # column i: local axis i in the world
            ey += sign * size[i] * mat[3 + i]
        rel = math.atan2(cx * ey - cy * ex, cx * ex + cy * ey)
        lo, hi = min(lo, rel), max(hi, rel)
    if hi - lo >= math.pi - 1e-6:
        return centre, math.pi
    centre += (lo + hi) / 2
    return centre - 2 * math.pi if centre > math.pi else (centre + 2 * math.pi if centre < -math.pi else centre), \
        (hi - lo) / 2


@njit(**_JIT)
def cast_scans(kind, size, body, geom_id, geom_pos, geom_mat, origins, yaw, n_beams, extra_dirs, exclude_body,
               out_dist, out_geom):
    """Per world w and robot i: n_beams horizontal beams from origins[w, i] at angles b * (2 pi / n_beams) +
    yaw[w, i] (as sensors.beam_angles + yaw), then the rays along extra_dirs[w, i] (K, 3), each ignoring the geoms
    of body exclude_body[i]. Writes out_dist / out_geom (W, N, n_beams + K): distance and model geom id of the
    nearest hit, -1 / -1 for none, as mujoco's batch ray does. geom_pos / geom_mat (W, G, 3 / 9): SolidGeoms.poses.

    Each geom is tried only on the beams within its fan (_fan, one beam more each side), then on every extra ray;
    geoms go in id order and only a nearer hit replaces one, so ties go to the lower id, as in mj_ray's loop.
    Terms of a beam's zero z component are left out: adding them changes no result."""
    n_extra = extra_dirs.shape[2]
    step = 2 * math.pi / n_beams
    cs, sn, aa, azimuth = np.empty(n_beams), np.empty(n_beams), np.empty(n_beams), np.empty(n_extra)
    for w in range(origins.shape[0]):
        for i in range(origins.shape[1]):
            ox, oy, oz = origins[w, i, 0], origins[w, i, 1], origins[w, i, 2]
            dist, hit = out_dist[w, i], out_geom[w, i]
            dist[:] = -1.0
            hit[:] = -1
            for b in range(n_beams):
                angle = b * step + yaw[w, i]
                cs[b], sn[b] = math.cos(angle), math.sin(angle)
                aa[b] = cs[b] * cs[b] + sn[b] * sn[b]
            for k in range(n_extra):  # nearly vertical rays: no azimuth, no culling (nan)
                ex, ey = extra_dirs[w, i, k, 0], extra_dirs[w, i, k, 1]
                azimuth[k] = math.atan2(ey, ex) if ex * ex + ey * ey > 1e-12 else math.nan
            for g in range(kind.shape[0]):
                if body[g] == exclude_body[i]:
                    continue
                pos, m, kd, gid = geom_pos[w, g], geom_mat[w, g], kind[g], geom_id[g]
                s0, s1, s2 = size[g, 0], size[g, 1], size[g, 2]
                dx, dy, dz = ox - pos[0], oy - pos[1], oz - pos[2]  # ray_map's, shared by all rays from o
                p0, p1 = m[0] * dx + m[3] * dy + m[6] * dz, m[1] * dx + m[4] * dy + m[7] * dz
                p2 = m[2] * dx + m[5] * dy + m[8] * dz
                c = dx * dx + dy * dy + dz * dz - (s0 * s0 + s1 * s1 + (s2 * s2 if kd == BOX else 0.0))
                centre, half = _fan(kd, size[g], pos, m, ox, oy)
                first, count = 0, n_beams
                if half < math.pi:
                    rel = centre - yaw[w, i]
                    first = int(math.floor((rel - half) / step)) - 1
                    count = min(int(math.ceil((rel + half) / step)) + 1 - first + 1, n_beams)
                # From well inside the bounding sphere (walls' spheres hold the arena) every ray passes MuJoCo's
                # sphere test, det = b^2 - a c being then clearly above b^2: skipping it changes nothing.
                inside = c < -(1e-9 * (dx * dx + dy * dy + dz * dz) + 1e-12)
                first %= n_beams
                for lo, hi in ((first, min(first + count, n_beams)), (0, first + count - n_beams)):
                    if hi > lo:
                        _sweep(kd == BOX, gid, s0, s1, s2, p0, p1, p2, m, dx, dy, c, inside, cs, sn, aa, lo, hi,
                               dist, hit)
                for k in range(n_extra):
                    vx, vy, vz = extra_dirs[w, i, k, 0], extra_dirs[w, i, k, 1], extra_dirs[w, i, k, 2]
                    off = abs(azimuth[k] - centre)  # both in [-pi, pi]
                    if half < math.pi and min(off, 2 * math.pi - off) > half + 1e-6:  # any direction's shadow
                        continue
                    t = _hit(kd == BOX, s0, s1, s2, p0, p1, p2, m[0] * vx + m[3] * vy + m[6] * vz,
                             m[1] * vx + m[4] * vy + m[7] * vz, m[2] * vx + m[5] * vy + m[8] * vz,
                             vx * vx + vy * vy + vz * vz, vx * dx + vy * dy + vz * dz, c, False)
                    r = n_beams + k
                    if t >= 0 and (t < dist[r] or dist[r] < 0):
                        dist[r], hit[r] = t, gid
