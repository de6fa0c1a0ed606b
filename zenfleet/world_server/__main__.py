"""`python -m zenfleet.world_server`: compile the world's kernels (ray casting) into numba's cache (once)."""

from zenfleet.config import load_config
from zenfleet.world_server.world_batch import WorldBatch

if __name__ == "__main__":
    WorldBatch(load_config(None).world).reset([0])  # one cast: kernel types depend on no config value
