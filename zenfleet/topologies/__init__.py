"""Communication topologies: presets (FC, ring, SW, MH) at any N, custom files, statistics and dropout."""

from zenfleet.topologies.stats import graph_stats
from zenfleet.topologies.topology import SW10_EDGES, Topology, build_topology

__all__ = ["SW10_EDGES", "Topology", "build_topology", "graph_stats"]
