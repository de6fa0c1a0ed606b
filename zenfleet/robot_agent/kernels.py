"""Compiled (numba) kernels of the robot core's hot loops: scan insertion, gossip merge and delta, classes.

Each works on robot rows of plain arrays and changes them in place, so a robot process (one row) and the twin
(B x N rows) run the same machine code. Compiled once into numba's cache (`cache=True`: next to this file, or
in the user's cache folder where that is not writable); `zenfleet.robot_agent.brain.warm` compiles what is
missing and later processes only load it. A kernel calls compiled functions of this file only: the cache
would not notice a change in another file (tests/robot_agent/test_kernels.py checks every kernel module).
The plain numpy versions they replaced live on in tests/robot_agent/test_kernels.py as the reference."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

Q_MAX = 127  # quantised log-odds on the wire: int8 in [-127, 127] for [-l_max, l_max]


@njit(cache=True, nogil=True)
def integrate_scans(logodds, rows, poses, ranges_m, max_range_m, pat_x, pat_y, pat_start, pat_prefix, beam_cos,
                    beam_sin, cell_m, x0_m, y0_m, nx, ny, l_free, l_occ, l_max, delta, cells):
    """Add one scan to each map row rows[i] (logodds (R, cells) float32) from poses[i] (x, y, yaw) and ranges_m[i].

    Free space from a fixed ray pattern (cell units, robot frame: beam b's samples pat_x/y[pat_start[b]:...] by
    ring; pat_prefix[b, c] of them lie on rings < c) out to half a cell short of each return; the cell a quarter
    cell beyond each return is occupied instead (beam b's direction in the robot frame: beam_cos/sin[b]). Each
    cell changes at most once per scan (occupied wins).
    `delta` (cells + 1,) float32 zeros and `cells` (samples per beam,) int32 are scratch space."""
    n_scans, n_beams = ranges_m.shape
    n_cells = logodds.shape[1]
    n_rings = pat_prefix.shape[1] - 1
    inv = 1.0 / cell_m
    f_free, f_occ, f_max = np.float32(l_free), np.float32(l_occ), np.float32(l_max)
    # int32 cell arithmetic and float32 bounds: twice the lanes of int64 in the vectorised loop
    fnx, fny, nx32, off_map = np.float32(nx), np.float32(ny), np.int32(nx), np.int32(n_cells)
    for i in range(n_scans):
        x, y, yaw = poses[i, 0], poses[i, 1], poses[i, 2]
        r = rows[i]
        c = np.float32(math.cos(yaw))
        s = np.float32(math.sin(yaw))
        ox = np.float32((x - x0_m) * inv)
        oy = np.float32((y - y0_m) * inv)
        for b in range(n_beams):
            count = int(min(max(math.floor(ranges_m[i, b] * inv - 0.5), 0.0), float(n_rings)))
            first = pat_start[b]
            n = pat_prefix[b, count]
            # Two loops: cell indices computed branch-free (vectorised; off the map -> the spare slot at
            # delta[n_cells]), then written. Truncation is floor for the non-negative; negatives are off the map.
            for k in range(n):
                px, py = pat_x[first + k], pat_y[first + k]
                u = ox + c * px - s * py
                v = oy + s * px + c * py
                inside = (u >= 0) & (v >= 0) & (u < fnx) & (v < fny)
                cells[k] = np.int32(v) * nx32 + np.int32(u) if inside else off_map
            for k in range(n):
                delta[cells[k]] = f_free
        reach_extra = cell_m / 4
        cy, sy = math.cos(yaw), math.sin(yaw)  # each beam's direction is the heading's turned by the beam's own
        for b in range(n_beams):
            rng = ranges_m[i, b]
            if not rng < max_range_m:
                continue
            reach = rng + reach_extra
            col = math.floor((x + reach * (cy * beam_cos[b] - sy * beam_sin[b]) - x0_m) / cell_m)
            row = math.floor((y + reach * (sy * beam_cos[b] + cy * beam_sin[b]) - y0_m) / cell_m)
            if 0 <= col < nx and 0 <= row < ny:
                delta[row * nx + col] = f_occ
        row_map = logodds[r]
        for cell in range(n_cells):  # branch-free (vectorised): a cell without news adds zero, and stays in range
            row_map[cell] = min(max(row_map[cell] + delta[cell], -f_max), f_max)
            delta[cell] = 0
        delta[n_cells] = 0


@njit(cache=True, nogil=True)
def merge_cells(logodds_row, cells, values_q, l_max):
    """Adopt a neighbour's quantised values wherever they are more confident (|q| larger) than this robot's own
    value, quantised the same way (so an echo never inflates it). cells strictly increasing. Returns how many
    cells were adopted."""
    to_q = np.float32(Q_MAX / l_max)
    from_q = np.float32(l_max / Q_MAX)
    adopted = 0
    for k in range(len(cells)):
        cell = cells[k]
        own = abs(int(np.rint(logodds_row[cell] * to_q)))
        v = int(values_q[k])
        if abs(v) > own:
            logodds_row[cell] = np.float32(v) * from_q
            adopted += 1
    return adopted


@njit(cache=True, nogil=True)
def hear_messages(rows, which, senders, ticks, poses, intents, cell_start, cells, values, box_start, box_ids, box_x,
                  box_y, box_age, logodds, l_max, nb_pose, nb_heard_tick, nb_intent, box_xy, box_seen_tick, heard_now):
    """Deliveries k = 0.. in order, delivery k: robot row rows[k] hears message m = which[k]: its map cells merged
    (merge_cells), the sender's pose, tick and intent kept if not older than what the row has, each box sighting
    adopted where it is newer than the row's belief, and the row's count of messages heard this tick raised.
    Message m's cells are cells[cell_start[m]:cell_start[m + 1]], its sightings box_*[box_start[m]:...]."""
    for k in range(len(rows)):
        r, m = rows[k], which[k]
        j, t = senders[m], ticks[m]
        merge_cells(logodds[r], cells[cell_start[m]:cell_start[m + 1]], values[cell_start[m]:cell_start[m + 1]],
                    l_max)
        if t >= nb_heard_tick[r, j]:
            nb_pose[r, j, 0], nb_pose[r, j, 1], nb_pose[r, j, 2] = poses[m, 0], poses[m, 1], poses[m, 2]
            nb_heard_tick[r, j] = t
            nb_intent[r, j] = intents[m]
        for b in range(box_start[m], box_start[m + 1]):
            box = box_ids[b]
            when = t - box_age[b]
            if when > box_seen_tick[r, box]:
                box_xy[r, box, 0], box_xy[r, box, 1] = box_x[b], box_y[b]
                box_seen_tick[r, box] = when
        heard_now[r] += 1


@njit(cache=True, nogil=True, inline="always")
def _round_even(x):
    """np.rint of a float32 x with |x| < 2**22, in two additions the vectoriser keeps: adding 1.5 * 2**23
    leaves no fraction bits, so the sum is rounded to an integer, ties to even, as rint rounds."""
    return (x + np.float32(12582912.0)) - np.float32(12582912.0)


@njit(cache=True, nogil=True)
def take_delta(logodds_row, sent_q_row, threshold, max_cells, l_max, q, change, cells_out, values_out):
    """Cells whose quantised value moved by at least `threshold` since last sent, the largest changes first (ties:
    lower index) and at most `max_cells`, written in index order into cells_out / values_out and marked sent.
    Returns how many. q (cells,) int8 and change (cells,) uint8 are scratch space (|q| <= Q_MAX, so a change
    fits a byte: narrow scratch keeps the pass in cache)."""
    to_q = np.float32(Q_MAX / l_max)
    n_cells = len(logodds_row)
    n_candidates = 0
    th = np.int32(threshold)
    for cell in range(n_cells):  # branch-free: vectorised (np.rint is not: _round_even is)
        v = np.int32(_round_even(logodds_row[cell] * to_q))
        d = abs(v - np.int32(sent_q_row[cell]))
        q[cell] = v
        change[cell] = d
        n_candidates += np.int32(d >= th)
    # The cut: every change above `cut` goes, and the first `at_cut` (by index) of those equal to it.
    cut, at_cut = threshold, n_candidates
    if n_candidates > max_cells:
        hist = np.zeros(256, dtype=np.int64)  # the candidates' changes (few cells: the branch predicts well)
        for cell in range(n_cells):
            d = change[cell]
            if d >= th:
                hist[d] += 1
        above = 0
        cut = 255
        while above + hist[cut] < max_cells:
            above += hist[cut]
            cut -= 1
        at_cut = max_cells - above
    n = 0
    for cell in range(n_cells):
        d = change[cell]
        if d < cut:
            continue
        if d == cut:
            if at_cut == 0:
                continue
            at_cut -= 1
        cells_out[n] = cell
        values_out[n] = q[cell]
        sent_q_row[cell] = q[cell]
        n += 1
    return n


@njit(cache=True, nogil=True)
def take_deltas(logodds, sent_q, rows, max_cells, threshold, l_max, q, change, cells_out, values_out, counts):
    """take_delta of each row rows[k] (distinct) with its own max_cells[k], into cells_out[k] / values_out[k]
    ((R, at least max(max_cells))); counts[k]: how many."""
    for k in range(len(rows)):
        r = rows[k]
        counts[k] = take_delta(logodds[r], sent_q[r], threshold, max_cells[k], l_max, q, change, cells_out[k],
                               values_out[k])


@njit(cache=True, nogil=True)
def observe_boxes(rows, poses, visible, range_m, bearing, ticks, box_xy, seen_tick):
    """Row rows[i]'s own detections (visible[i, b], at range_m and bearing from poses[i]) placed in the arena
    frame as its beliefs of box b at ticks[i]."""
    for i in range(len(rows)):
        r = rows[i]
        for b in range(visible.shape[1]):
            if visible[i, b]:
                heading = poses[i, 2] + bearing[i, b]
                box_xy[r, b, 0] = poses[i, 0] + range_m[i, b] * math.cos(heading)
                box_xy[r, b, 1] = poses[i, 1] + range_m[i, b] * math.sin(heading)
                seen_tick[r, b] = ticks[i]


@njit(cache=True, nogil=True, inline="always")
def _class_of(v, th):
    """+1 occupied (L > th), -1 free (L < -th), 0 unknown."""
    return 1 if v > th else (-1 if v < -th else 0)


@njit(cache=True, nogil=True)
def classify(logodds, threshold, out):
    """out (R, cells) int8: each cell's class (_class_of)."""
    th = np.float32(threshold)
    for r in range(logodds.shape[0]):
        for c in range(logodds.shape[1]):
            out[r, c] = _class_of(logodds[r, c], th)


@njit(cache=True, nogil=True)
def count_agreeing(logodds, threshold, truth, out):
    """out (R,) int64: how many cells of each row classify (_class_of) as `truth` (cells,) int8 says, without
    building the rows' class maps (a reward reads this every step)."""
    th = np.float32(threshold)
    for r in range(logodds.shape[0]):
        n = 0
        for c in range(logodds.shape[1]):  # branch-free: vectorised
            n += _class_of(logodds[r, c], th) == truth[c]
        out[r] = n
