"""Batch form of `zenfleet stress percolation`: the same options, e.g.
python scripts/percolation_stress.py --families ring mh --sizes 10 20 50 --out runs/percolation"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from zenfleet.stress.percolation import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
