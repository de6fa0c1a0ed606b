"""Custom topologies from a file: a .npy or .csv N x N 0/1 matrix, or an edge list (.edges/.txt)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from zenfleet.config.errors import ConfigError

KEY = "topology.path"


def load_adjacency(path: str | Path, n: int) -> np.ndarray:
    """(n, n) bool adjacency, A[i, j]: i receives j. Matrices may be directed; an edge list is undirected
    (one `i j` pair per line, `#` comments). Any problem is a ConfigError naming topology.path."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(KEY, f"adjacency file not found: {path}")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            matrix = np.load(path, allow_pickle=False)
        elif suffix == ".csv":
            matrix = np.loadtxt(path, delimiter=",", ndmin=2)
        elif suffix in (".edges", ".txt"):
            matrix = _edge_list(path.read_text(), n)
        else:
            raise ConfigError(KEY, f"unknown adjacency format {suffix!r} (use .npy, .csv, .edges or .txt)")
    except ConfigError:
        raise
    except (ValueError, OSError) as exc:
        raise ConfigError(KEY, f"cannot read {path}: {exc}") from None
    return check_adjacency(np.asarray(matrix), n)


def check_adjacency(matrix: np.ndarray, n: int) -> np.ndarray:
    if matrix.shape != (n, n):
        raise ConfigError(KEY, f"adjacency must be {n} x {n} for world.n_robots={n}, got {matrix.shape}")
    if not np.isin(matrix, (0, 1)).all():
        raise ConfigError(KEY, "adjacency entries must be 0 or 1")
    a = matrix.astype(bool)
    if a.diagonal().any():
        raise ConfigError(KEY, "adjacency diagonal must be 0 (a robot does not message itself)")
    return a


def _edge_list(text: str, n: int) -> np.ndarray:
    a = np.zeros((n, n), dtype=int)
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].replace(",", " ").replace("-", " ").strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2 or not all(p.isdigit() for p in parts):
            raise ConfigError(KEY, f"edge list line {lineno}: expected two robot ids, got {line!r}")
        i, j = int(parts[0]), int(parts[1])
        if i >= n or j >= n:
            raise ConfigError(KEY, f"edge list line {lineno}: robot id out of range 0..{n - 1}")
        if i == j:
            raise ConfigError(KEY, f"edge list line {lineno}: self-loop {i}-{i}")
        a[i, j] = a[j, i] = 1
    return a
