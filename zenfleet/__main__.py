"""`python -m zenfleet` runs the console script."""

from zenfleet.cli import main

raise SystemExit(main())
