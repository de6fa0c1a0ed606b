"""A run's communication topology: preset or file, its structure, and how it is rebuilt after dropout."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zenfleet.config.schema import TopologyConfig
from zenfleet.topologies import graphs
from zenfleet.topologies.adjacency_file import load_adjacency

# networkx watts_strogatz_graph(10, 2, 0.1, seed=1): the smallest seed that rewires anything (seeds 0, 10,
# 11, 13, 14, ... leave the plain ring: 11 of the first 30). Edge 8-9 became 0-8. Pinned here and in
# configs/topologies/sw_n10_k2_p0.1_seed1.edges so a networkx upgrade cannot silently change the preset.
SW10_EDGES = ((0, 1), (0, 8), (0, 9), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 7), (7, 8))
SW_K = {"sw": 2, "sw4": 4}


@dataclass(frozen=True)
class Topology:
    """Adjacency A (N x N bool, A[i, j]: robot i receives robot j's messages) with the structure that
    defines it (its family, MH modules, SW parameters), so dropout can preserve the principle."""

    name: str
    adjacency: np.ndarray
    modules: tuple[tuple[int, ...], ...] = ()
    bridges: int = 1
    sw_k: int = 0
    sw_p: float = 0.0
    sw_seed: int = 0

    @property
    def n(self) -> int:
        return len(self.adjacency)

    def senders_to(self, i: int) -> np.ndarray:
        """Robots whose messages robot i receives."""
        return np.flatnonzero(self.adjacency[i])

    def receivers_of(self, j: int) -> np.ndarray:
        """Robots that receive robot j's messages."""
        return np.flatnonzero(self.adjacency[:, j])

    def for_run(self, dropped, mode: str) -> np.ndarray:
        """The adjacency a run uses once robots `dropped` (ids) are gone before it starts, rebuilt per dropout
        `mode` (the topology's own when none are): what the router enforces and every robot and twin uses."""
        alive = np.ones(self.n, dtype=bool)
        alive[list(dropped)] = False
        return self.adjacency.copy() if alive.all() else self.after_dropout(alive, mode)

    def after_dropout(self, alive: np.ndarray, mode: str) -> np.ndarray:
        """Adjacency among the alive robots (dead rows and columns empty).

        `none`: plain removal (what percolation theory describes). `preserve` rebuilds the family's
        principle over the survivors (paper 4.10): FC stays complete; the ring closes over the survivors in id
        order; MH keeps module membership, modules complete, and restores each bridge on the surviving member
        nearest the lost bridge node; SW is regenerated with the same k, p and seed over the survivors. A
        custom file or a random geometric graph has no principle beyond its links: `preserve` is removal."""
        alive = np.asarray(alive, dtype=bool)
        keep = np.flatnonzero(alive)
        if mode == "none" or self.name in ("custom", "rgg"):
            return without_inactive(self.adjacency, alive)
        if mode != "preserve":
            raise ValueError(f"unknown dropout mode {mode!r}")
        m = len(keep)
        if self.name == "fc":
            sub = graphs.fully_connected(m)
        elif self.name == "ring":
            sub = graphs.ring(m)
        elif self.name in SW_K:
            sub = graphs.watts_strogatz(m, self.sw_k, self.sw_p, self.sw_seed)
        elif self.name == "mh":
            return _modular_after_dropout(self.n, self.modules, alive, self.bridges)
        else:
            raise ValueError(f"no dropout rule for topology {self.name!r}")
        out = np.zeros_like(self.adjacency)
        out[np.ix_(keep, keep)] = sub
        return out


def without_inactive(adjacency: np.ndarray, active: np.ndarray) -> np.ndarray:
    """A run's adjacency with robots that are down (killed, hung) cut out, without rewiring: live robot faults
    do not change the router's ACL, so the survivors keep only the links they had."""
    active = np.asarray(active, dtype=bool)
    return adjacency & active[:, None] & active[None, :]


def _modular_after_dropout(n: int, modules, alive: np.ndarray, bridges: int = 1) -> np.ndarray:
    survivors = []
    for module in modules:
        members = [i for i in module if alive[i]]
        if not members:
            continue
        # The surviving member nearest each original bridge node takes over its bridge (ties: lower id).
        lost = graphs.bridge_nodes(list(module), bridges)
        carriers = [min(members, key=lambda i, b=b: (abs(i - b), i)) for b in lost]
        survivors.append((members, carriers))
    a = np.zeros((n, n), dtype=bool)
    for members, _ in survivors:
        idx = np.array(members)
        a[np.ix_(idx, idx)] = True
    for (_, left), (_, right) in zip(survivors, survivors[1:], strict=False):
        for u, v in zip(left, right, strict=False):
            a[u, v] = a[v, u] = True
    np.fill_diagonal(a, False)
    return a


def build_topology(cfg: TopologyConfig, n: int) -> Topology:
    """The topology of a run of n robots (ConfigError for a bad custom file)."""
    if cfg.name == "fc":
        return Topology("fc", graphs.fully_connected(n))
    if cfg.name == "ring":
        return Topology("ring", graphs.ring(n))
    if cfg.name in SW_K:
        k = SW_K[cfg.name]
        pinned = cfg.name == "sw" and n == 10 and cfg.sw_p == 0.1 and cfg.sw_seed == 1
        adjacency = graphs.from_edges(n, SW10_EDGES) if pinned else graphs.watts_strogatz(n, k, cfg.sw_p, cfg.sw_seed)
        return Topology(cfg.name, adjacency, sw_k=k, sw_p=cfg.sw_p, sw_seed=cfg.sw_seed)
    if cfg.name == "mh":
        blocks = graphs.module_blocks(n, min(cfg.modules, n))
        adjacency = graphs.modular_from_blocks(n, blocks, cfg.bridges)
        return Topology("mh", adjacency, modules=tuple(tuple(b) for b in blocks), bridges=cfg.bridges)
    if cfg.name == "rgg":
        adjacency, _ = graphs.random_geometric_graph(n, cfg.rgg_degree, cfg.rgg_seed)
        return Topology("rgg", adjacency)
    if cfg.name == "custom":
        return Topology("custom", load_adjacency(cfg.path, n))
    raise ValueError(f"unknown topology {cfg.name!r}")
