"""The in-process twin of a fleet run: same world, robot brains and comm semantics, no Zenoh."""
