"""nox sessions: tests, slow, lint, bench, bench_compare. ``nox -s tests`` runs what CI runs (the default
``pytest`` run); ``nox -s slow`` the slow group.

Throughput baselines (pytest-benchmark JSON) live in benchmarks/baselines/<machine>/, one folder per
machine kind (pytest-benchmark names it, e.g. Linux-CPython-3.11-64bit). ``nox -s bench -- --save``
records this machine's; ``nox -s bench_compare`` fails when a benchmark's median got slower than the
newest saved one by more than BENCH_FAIL (on an idle 2-core machine the medians move by up to ~10%)."""

import nox

nox.options.sessions = ["tests", "lint"]
TORCH = "torch==2.13.0"  # CPU wheel; real users may have any torch>=2.3
BENCH = ["pytest", "benchmarks", "--benchmark-only", "--benchmark-storage=file://benchmarks/baselines"]
BENCH_FAIL = "median:20%"


def _install(session: nox.Session) -> None:
    session.install(TORCH)
    session.install("-e", ".[dev]")


@nox.session
def tests(session: nox.Session) -> None:
    _install(session)
    session.run("pytest", *session.posargs)


@nox.session
def slow(session: nox.Session) -> None:
    """The slow group (tests marked ``slow``, left out of ``pytest``'s default run): run it before a change
    to the agents, rollouts, schedule or store lands."""
    _install(session)
    session.run("pytest", "-m", "slow", *session.posargs)


@nox.session
def lint(session: nox.Session) -> None:
    session.install("ruff")
    session.run("ruff", "check", "ocean_bench", "tests", "benchmarks", "noxfile.py")


@nox.session
def bench(session: nox.Session) -> None:
    """The throughput benchmarks; ``-- --save`` stores them as this machine's new baseline."""
    _install(session)
    args = ["--benchmark-save=baseline" if a == "--save" else a for a in session.posargs]
    session.run(*BENCH, *args)


@nox.session
def bench_compare(session: nox.Session) -> None:
    """The benchmarks against the newest saved baseline of this machine; fails on a slowdown."""
    _install(session)
    session.run(*BENCH, "--benchmark-compare", f"--benchmark-compare-fail={BENCH_FAIL}", *session.posargs)
