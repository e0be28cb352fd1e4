"""The ``ocean-bench`` command line. Thin: parse, call, print.

One module per command group, each registering its commands on ``common.app``; ``common`` holds what
they share (the consoles, the one-line error handler, loading a suite's runs). A new command is a new
module, imported below."""

# the order of these imports is the order `ocean-bench --help` lists the commands in
from ocean_bench.cli import status, regress, report, plugins, bench, run, data  # noqa: F401, I001
from ocean_bench.cli.common import app


def main() -> None:
    app()
