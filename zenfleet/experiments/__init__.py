"""Experiment grids: topology x hidden size x sweeps x replicates, run in parallel into one results table."""
