"""Communication topologies: adjacency matrices, presets (FC, ring, SW, MH) and graph statistics."""
