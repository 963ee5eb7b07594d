"""``python -m baselines.benchmark``: the same as ``sync-env benchmark``."""

from baselines.benchmark.cli import main

raise SystemExit(main())
