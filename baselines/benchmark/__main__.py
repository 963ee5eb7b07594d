"""``python -m sync_env.baselines.benchmark``: the same as ``sync-env benchmark``."""

from sync_env.baselines.benchmark.cli import main

raise SystemExit(main())
