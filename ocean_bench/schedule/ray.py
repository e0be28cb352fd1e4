"""Ray backend: the same populations as Ray tasks (one task per population) on an existing cluster
(or a local Ray instance).

Results go to ``root``, which must be a path every node sees (a shared filesystem) when the
cluster has more than one node. A local instance binds to 127.0.0.1 and starts no dashboard.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ocean_bench import OceanBenchError
from ocean_bench.config import RunSpec
from ocean_bench.numerics import PORTABLE_ENV
from ocean_bench.schedule import execute_population, run_state, threads_of_runs


def run_ray(populations: list[list[RunSpec]], root: Path, address: str | None = None,
            cpus_per_run: int | list[int] = 1,
            on_event: Callable[[str, RunSpec, str | None], None] | None = None,
            poll: Callable[[], None] | None = None) -> dict[str, str]:
    """:func:`~ocean_bench.schedule.local.run_local`'s contract, one Ray task of ``cpus_per_run`` CPUs (and torch
    threads) per population, or a list of one per population; a task whose worker dies fails the members of
    its population that are not done. ``address``: None starts a local instance; "auto" or
    "host:port" joins an existing cluster."""
    try:
        import ray
    except ImportError:
        raise OceanBenchError("the ray backend needs Ray: pip install 'ocean-bench[ray]'") from None
    event = on_event or (lambda kind, spec, err: None)
    started_here = not ray.is_initialized()
    if started_here:
        kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address is None:
            kwargs.update(_node_ip_address="127.0.0.1", num_cpus=None)
        else:
            kwargs["address"] = address
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise OceanBenchError(f"cannot connect to Ray at {address or 'a new local instance'}: {exc}") from None
    try:
        of_run = threads_of_runs(populations, cpus_per_run)
        refs = {}
        for pop in populations:
            cpus = of_run[pop[0].run_id]
            env = PORTABLE_ENV if pop[0].numerics == "portable" else {}  # set before the worker loads torch
            task = ray.remote(num_cpus=cpus, max_retries=0, runtime_env={"env_vars": env})(execute_population)
            refs[task.remote(pop, str(Path(root).resolve()), cpus)] = pop
            for spec in pop:
                event("start", spec, None)
        results: dict[str, str] = {}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in done:
                pop = refs[ref]
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayError as exc:  # the worker died: its finished members stay done
                    outcome = [(spec.run_id, "done", None) if run_state(root, spec).state == "done"
                               else (spec.run_id, "failed", f"ray worker failed: {type(exc).__name__}") for spec in pop]
                for spec, (run_id, status, err) in zip(pop, outcome, strict=True):
                    results[run_id] = status
                    event(status, spec, err)
            if poll is not None:
                poll()
        return results
    finally:
        if started_here:
            ray.shutdown()
