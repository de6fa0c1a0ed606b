"""Stress scripts: percolation theory against the emulator, and fleets far past 10 robot processes."""
