"""Graph statistics of a topology: degrees, clustering, path lengths, components, algebraic connectivity."""

from __future__ import annotations

import networkx as nx
import numpy as np


def graph_stats(adjacency: np.ndarray, nodes: np.ndarray | None = None) -> dict:
    """Statistics of the undirected graph (either direction counts as a link) over `nodes` (default: all).

    Mean path length and diameter are over the largest component when the graph is disconnected
    (`connected` says which); algebraic connectivity is the second-smallest Laplacian eigenvalue (0 when
    disconnected)."""
    a = np.asarray(adjacency, dtype=bool)
    nodes = np.arange(len(a)) if nodes is None else np.asarray(nodes)
    sub = (a | a.T)[np.ix_(nodes, nodes)]
    n = len(nodes)
    g = nx.from_numpy_array(sub.astype(int))
    degrees = sub.sum(axis=1)
    components = sorted(nx.connected_components(g), key=len, reverse=True) if n else []
    largest = g.subgraph(components[0]) if components else g
    laplacian = np.diag(degrees) - sub.astype(float)
    eig = np.linalg.eigvalsh(laplacian) if n >= 2 else np.zeros(1)
    return {
        "n": n,
        "edges": int(sub.sum() // 2),
        "directed": bool((a != a.T).any()),
        "degrees": degrees.astype(int).tolist(),
        "mean_degree": float(degrees.mean()) if n else 0.0,
        "clustering": float(nx.average_clustering(g)) if n else 0.0,
        "mean_path_length": float(nx.average_shortest_path_length(largest)) if largest.number_of_nodes() > 1 else 0.0,
        "diameter": int(nx.diameter(largest)) if largest.number_of_nodes() > 1 else 0,
        "components": len(components),
        "largest_component": len(components[0]) if components else 0,
        "connected": len(components) == 1,
        "algebraic_connectivity": float(max(eig[1], 0.0)) if n >= 2 else 0.0,
    }
