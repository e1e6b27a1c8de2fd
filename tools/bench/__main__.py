"""``python -m tools.bench``: the benchmarks (``make bench``)."""

from tools.bench.cli import main

raise SystemExit(main())
