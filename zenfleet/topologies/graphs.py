"""Adjacency generators for the topology families, at any N (pure numpy/networkx).

Convention everywhere: A[i, j] = True means robot i receives robot j's messages (j -> i). The presets are
undirected (symmetric); a custom file may be directed."""

from __future__ import annotations

import numpy as np


def from_edges(n: int, edges) -> np.ndarray:
    """Symmetric (n, n) bool adjacency from undirected edges."""
    a = np.zeros((n, n), dtype=bool)
    for i, j in edges:
        if i != j:
            a[i, j] = a[j, i] = True
    return a


def edges_of(adjacency: np.ndarray) -> list[tuple[int, int]]:
    """Undirected edges (i < j) where either direction is present."""
    sym = adjacency | adjacency.T
    return [(int(i), int(j)) for i, j in zip(*np.nonzero(np.triu(sym, 1)), strict=True)]


def fully_connected(n: int) -> np.ndarray:
    return ~np.eye(n, dtype=bool)


def ring(n: int) -> np.ndarray:
    """C_n by id: i talks to i - 1 and i + 1 (mod n). Two robots share one link; one has none."""
    return from_edges(n, [(i, (i + 1) % n) for i in range(n)] if n > 2 else [(0, 1)] if n == 2 else [])


def module_blocks(n: int, n_modules: int) -> list[list[int]]:
    """Contiguous id blocks as equal as possible, larger ones first: 10 robots, 2 modules -> 0..4, 5..9."""
    sizes = [n // n_modules + (1 if k < n % n_modules else 0) for k in range(n_modules)]
    out, start = [], 0
    for size in sizes:
        out.append(list(range(start, start + size)))
        start += size
    return [block for block in out if block]


def bridge_node(module: list[int]) -> int:
    """The member that carries a module's bridges: the second-to-last (robot 3 of 0..4, robot 8 of 5..9)."""
    return module[max(0, len(module) - 2)]


def bridge_nodes(module: list[int], bridges: int = 1) -> list[int]:
    """The members carrying a module's `bridges` bridges: the second-to-last, then backwards (wrapping)."""
    count = min(bridges, len(module))
    return [module[(len(module) - 2 - k) % len(module)] for k in range(count)]


def modular_hierarchical(n: int, n_modules: int = 2, bridges: int = 1) -> np.ndarray:
    """Complete modules of contiguous ids, consecutive modules joined by `bridges` sparse links between their
    bridge nodes.

    N = 10 with 2 modules and 1 bridge is the paper's MH: {0..4} and {5..9} complete, bridge 3-8."""
    return modular_from_blocks(n, module_blocks(n, n_modules), bridges)


def modular_from_blocks(n: int, blocks: list[list[int]], bridges: int = 1) -> np.ndarray:
    """Complete blocks joined in a chain by bridges (empty blocks skipped)."""
    blocks = [b for b in blocks if b]
    a = np.zeros((n, n), dtype=bool)
    for block in blocks:
        idx = np.array(block)
        a[np.ix_(idx, idx)] = True
    for left, right in zip(blocks, blocks[1:], strict=False):
        for u, v in zip(bridge_nodes(left, bridges), bridge_nodes(right, bridges), strict=False):
            a[u, v] = a[v, u] = True
    np.fill_diagonal(a, False)
    return a


def watts_strogatz(n: int, k: int, p: float, seed: int) -> np.ndarray:
    """networkx's Watts-Strogatz graph (k nearest neighbours in a ring, each edge rewired with probability p).

    With networkx's k, k = 2 is a plain ring before rewiring. Fewer robots than k + 1 give the complete graph."""
    if n <= k + 1:
        return fully_connected(n)
    import networkx as nx  # here, not at the top: robot processes build topologies and need not load it

    g = nx.watts_strogatz_graph(n, k, p, seed=seed)
    return from_edges(n, g.edges())


def random_geometric_graph(n: int, mean_degree: float, seed: int,
                           size_m: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Range-limited links among n points drawn uniformly in a size_m square (seeded): the radius is the one
    that gives `mean_degree` expected neighbours away from the edges, r = sqrt(k A / (pi (n - 1)))."""
    positions = np.random.default_rng(seed).uniform(0.0, size_m, size=(n, 2))
    radius = float(np.sqrt(mean_degree * size_m**2 / (np.pi * max(n - 1, 1))))
    return random_geometric(positions, radius), positions


def random_geometric(positions_m: np.ndarray, radius_m: float) -> np.ndarray:
    """Range-limited links: robots within `radius_m` of each other talk."""
    d = np.linalg.norm(positions_m[:, None, :] - positions_m[None, :, :], axis=2)
    a = d <= radius_m
    np.fill_diagonal(a, False)
    return a
