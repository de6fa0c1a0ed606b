"""Communication topologies: presets (FC, ring, SW, MH) at any N, custom files, statistics and dropout."""

from zenfleet.topologies.topology import SW10_EDGES, Topology, build_topology, without_inactive


def graph_stats(adjacency, nodes=None) -> dict:
    """Graph statistics (zenfleet.topologies.stats); networkx loads only when asked for."""
    from zenfleet.topologies.stats import graph_stats as stats

    return stats(adjacency, nodes)


__all__ = ["SW10_EDGES", "Topology", "build_topology", "graph_stats", "without_inactive"]
