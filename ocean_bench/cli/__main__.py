"""``python -m ocean_bench.cli``."""

from ocean_bench.cli import main

main()
