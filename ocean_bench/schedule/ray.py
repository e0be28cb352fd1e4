"""Ray backend: the same populations as Ray tasks (one task per population) on an existing cluster
(or a local Ray instance).

Results go to ``root``, which every node must see at the same path (a shared filesystem) when the
cluster has more than one node; a task on a node that does not see it, or cannot write it, fails its
runs in one line naming the node and the path. The cache (``$OCEAN_BENCH_CACHE``) may be shared or
each node's own: a shared one builds each dataset and dynamics model once (under its file lock),
separate ones build the same bits on each node. A local instance binds to 127.0.0.1 and starts no
dashboard; a driver joining a cluster by a loopback address dials loopback (Ray would otherwise dial
the machine's own interface address, where a loopback-bound cluster does not listen).
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import os
import signal
import socket
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from ocean_bench import OceanBenchError, inside
from ocean_bench.config import RunSpec
from ocean_bench.numerics import PORTABLE_ENV
from ocean_bench.schedule import (
    execute_population,
    mark_failed,
    mark_interrupted,
    run_state,
    sigterm_as_interrupt,
    threads_of_runs,
)

#: seconds ``ray.init`` may take to join a cluster before the driver gives up in one line
CONNECT_TIMEOUT_S = 60.0


def parse_address(address: str) -> tuple[str, int]:
    """``host:port`` (``[v6]:port`` too) -> (host, port); one-line error otherwise."""
    host, sep, port = address.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise OceanBenchError(f"--address must be 'auto' or host:port (the head's GCS address, e.g. "
                              f"127.0.0.1:6379), got {address!r}")
    return host, int(port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _listens(host: str, port: int, timeout: float = 3.0) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _cluster_address(ray, address: str | None) -> str | None:
    """The address to join: ``address``, else ``$RAY_ADDRESS`` (a driver that ``ray job submit`` started);
    "auto" is the cluster ``ray start`` last started on this machine. None: start a local instance."""
    if address is None:
        address = os.environ.get("RAY_ADDRESS") or None
    if address == "auto":
        try:
            found = ray._private.services.get_ray_address_from_environment("auto", None)
        except Exception:  # an older Ray: let ray.init find it
            return "auto"
        if not found or found == "auto":
            raise OceanBenchError("--address auto: no Ray cluster was started on this machine (`ray start --head` "
                                  "starts one; or give the head's host:port)")
        return found
    return address


@contextlib.contextmanager
def _loopback_dialing(ray):
    """While joining a cluster at a loopback address: Ray resolves loopback to this machine's interface
    address before it dials (``ray._private.services.resolve_ip_for_localhost``), which hangs against a
    cluster bound to 127.0.0.1; with Ray's cluster switch off for the moment of ``ray.init`` it dials
    loopback, as given."""
    constants = getattr(getattr(ray, "_private", None), "ray_constants", None)
    if constants is None or not hasattr(constants, "ENABLE_RAY_CLUSTER"):
        yield
        return
    before = constants.ENABLE_RAY_CLUSTER
    constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        constants.ENABLE_RAY_CLUSTER = before


class _NotMainThread(logging.Filter):
    """Drops Ray's warning that ``ray.init`` off the main thread sets no SIGTERM handler (:func:`run_ray`
    sets its own)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "SIGTERM handler is not set" not in record.getMessage()


@contextlib.contextmanager
def _stderr_kept_if(keep: Callable[[], bool]):
    """Hold what is written to file descriptor 2 in the block (Ray's C++ log lines too) and pass it on
    only if ``keep()`` at its end: a join that fails is said in one line, not beside Ray's own."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            if keep():
                held.seek(0)
                os.write(2, held.read())


def connect(ray, address: str | None) -> bool:
    """Join the cluster at ``address`` (:func:`_cluster_address`), or start a local instance; True when
    this call did (and so shuts it down). One-line errors, within seconds where nothing listens, and
    after :data:`CONNECT_TIMEOUT_S` where something does but the driver cannot join (the join runs in a
    thread, so that a cluster that never answers cannot hang the driver; a local instance starts in the
    calling thread, since its processes die with the thread that started them)."""
    if ray.is_initialized():
        return False
    target = _cluster_address(ray, address)
    kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    dialing = contextlib.nullcontext()
    if target is None:  # here, not in a thread: Ray's processes die with the thread that started them
        try:
            ray.init(**kwargs, _node_ip_address="127.0.0.1")
        except Exception as exc:
            raise OceanBenchError(f"cannot start a new local Ray instance: {type(exc).__name__}: "
                                  f"{(str(exc).strip().splitlines() or [''])[0]}") from None
        return True
    kwargs["address"] = target
    where = f"the Ray cluster at {target}"
    if target != "auto":
        host, port = parse_address(target)
        if not _listens("127.0.0.1" if is_loopback(host) else host, port):
            raise OceanBenchError(f"cannot connect to Ray at {target}: nothing listens there (the head's "
                                  "GCS address is what `ray start --head` prints)")
        if is_loopback(host):  # the driver's node IP matches the address: a cluster on this machine
            kwargs["_node_ip_address"] = "127.0.0.1"
            dialing = _loopback_dialing(ray)
    outcome: list = []

    def init() -> None:
        try:
            with dialing:
                ray.init(**kwargs)
            outcome.append(None)
        except BaseException as exc:  # handed to the caller's thread
            outcome.append(exc)

    t = threading.Thread(target=init, name="ray-init", daemon=True)  # a join that never answers cannot hang us
    quiet = _NotMainThread()
    logging.getLogger("ray._private.worker").addFilter(quiet)
    try:
        with _stderr_kept_if(lambda: outcome[:1] == [None]):
            t.start()
            t.join(CONNECT_TIMEOUT_S)
    finally:
        logging.getLogger("ray._private.worker").removeFilter(quiet)
    if not outcome:
        raise OceanBenchError(f"cannot join {where}: no answer in {CONNECT_TIMEOUT_S:.0f} s (is it the head's GCS "
                              "address, reachable from here, and of this Ray version?)")
    exc = outcome[0]
    if exc is None:
        return True
    text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    if type(exc).__name__ == "AuthenticationError":
        raise OceanBenchError(f"cannot join {where}: {text.split('. ')[0]} (the driver needs the cluster's token: "
                              "RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH or ~/.ray/auth_token; or RAY_AUTH_MODE=disabled "
                              "on both sides)") from None
    if isinstance(exc, Exception):
        raise OceanBenchError(f"cannot join {where}: {type(exc).__name__}: {text}") from None
    raise exc


def check_resources(ray, cpus: list[int], gpus: float | None) -> None:
    """One-line refusal, before any task is submitted, when no alive node of the cluster has the CPUs
    (``--threads``) or GPUs (``--gpus-per-run``) a task asks for: Ray would queue it forever."""
    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    most_cpus = max((r.get("CPU", 0) for r in nodes), default=0)
    if cpus and max(cpus) > most_cpus:
        raise OceanBenchError(f"--threads {max(cpus)}: no node of the Ray cluster has {max(cpus)} CPUs (the "
                              f"largest has {most_cpus:g}); its tasks would wait forever: use --threads "
                              f"{max(1, int(most_cpus))} or fewer")
    most_gpus = max((r.get("GPU", 0) for r in nodes), default=0)
    if gpus and gpus > most_gpus:
        raise OceanBenchError(f"--gpus-per-run {gpus:g}: no node of the Ray cluster has {gpus:g} GPUs (the "
                              f"largest has {most_gpus:g}); its tasks would wait forever")


def store_mark(root: Path, suite: str, token: str) -> Path:
    """The file the driver writes for a ``run suite`` and every task looks for: a task that cannot see
    it runs on a node that does not share the results path."""
    return inside(Path(root), suite, "_ray", token)


def population_task(specs: list[RunSpec], root: str, threads: int, token: str,
                    gpus: float | None) -> list[tuple[str, str, str | None]]:
    """A Ray task: :func:`~ocean_bench.schedule.execute_population` of ``specs`` on this node, after checking
    that the node sees and can write the results store, and (``gpus``) that torch sees the GPU(s) Ray gave
    the task (``CUDA_VISIBLE_DEVICES``; the run's device ``cuda`` is then the first of them). Each manifest
    keeps the placement (node, GPU ids, ``CUDA_VISIBLE_DEVICES``). A run refused here fails in one line
    naming the node."""
    import ray

    started = time.time()
    node_id = ray.get_runtime_context().get_node_id()
    node = f"node {ray.util.get_node_ip_address()} ({socket.gethostname()}, Ray node {node_id[:8]})"
    placement = {"node_ip": ray.util.get_node_ip_address(), "node_id": node_id,
                 "gpu_ids": [str(i) for i in ray.get_gpu_ids()],
                 "cuda_visible_devices": os.environ.get("CUDA_VISIBLE_DEVICES")}
    rootp = Path(root)
    if not store_mark(rootp, specs[0].suite, token).exists():
        return [(sp.run_id, "failed", f"{node} does not see the results store at {root} (the driver's): the "
                 "results path must be a filesystem every node shares") for sp in specs]
    probe = rootp / specs[0].suite / "_manifests" / f".ray-write-check-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        return [(sp.run_id, "failed", f"{node} cannot write the results store at {root} ({exc.strerror})")
                for sp in specs]
    if gpus:
        import torch

        if not torch.cuda.is_available():
            err = (f"{node}: Ray gave this task GPU {','.join(placement['gpu_ids']) or '(none)'} "
                   f"(CUDA_VISIBLE_DEVICES={placement['cuda_visible_devices']}) but torch sees no CUDA device there")
            for sp in specs:
                with contextlib.suppress(OSError, OceanBenchError):
                    mark_failed(rootp, sp, err, placement=placement | {"task_started": started,
                                                                       "task_ended": time.time()})
            return [(sp.run_id, "failed", err) for sp in specs]
    return execute_population(specs, root, threads, placement)


def _lost(exc: Exception) -> str:
    """Why a task ended without a result, for the runs it had not finished."""
    name = type(exc).__name__
    if "NodeDied" in name:
        return "its Ray node was lost (NodeDiedError)"
    return f"its Ray worker died ({name})"


def run_ray(populations: list[list[RunSpec]], root: Path, address: str | None = None,
            cpus_per_run: int | list[int] = 1, gpus_per_run: float | None = None,
            on_event: Callable[[str, RunSpec, str | None], None] | None = None,
            poll: Callable[[], None] | None = None) -> dict[str, str]:
    """:func:`~ocean_bench.schedule.local.run_local`'s contract, one Ray task per population asking for
    ``cpus_per_run`` CPUs (and torch threads; or a list of one per population) and ``gpus_per_run`` GPUs
    (fractional: populations share a GPU). A task that ends without a result (its node lost, its worker
    killed) leaves the members it had not finished "interrupted" (they resume from their checkpoints on
    the next ``run suite``). ``address``: None starts a local instance (or joins ``$RAY_ADDRESS``); "auto"
    or "host:port" joins an existing cluster."""
    try:
        import ray
    except ImportError:
        raise OceanBenchError("the ray backend needs Ray: pip install 'ocean-bench[ray]'") from None
    event = on_event or (lambda kind, spec, err: None)
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, sigterm_as_interrupt) if main else None
    try:
        return _run(ray, populations, root, address, cpus_per_run, gpus_per_run, event, poll)
    finally:
        if main:
            signal.signal(signal.SIGTERM, previous)


def _run(ray, populations, root, address, cpus_per_run, gpus_per_run, event, poll) -> dict[str, str]:
    started_here = connect(ray, address)
    token = uuid.uuid4().hex
    marks = []
    try:
        of_run = threads_of_runs(populations, cpus_per_run)
        check_resources(ray, [of_run[pop[0].run_id] for pop in populations if pop], gpus_per_run)
        for suite in sorted({pop[0].suite for pop in populations if pop}):
            mark = store_mark(root, suite, token)
            mark.parent.mkdir(parents=True, exist_ok=True)
            mark.write_bytes(b"")
            marks.append(mark)
        refs = {}
        for pop in populations:
            cpus = of_run[pop[0].run_id]
            env = PORTABLE_ENV if pop[0].numerics == "portable" else {}  # set before the worker loads torch
            task = ray.remote(num_cpus=cpus, num_gpus=gpus_per_run or 0, max_retries=0,
                              runtime_env={"env_vars": env})(population_task)
            refs[task.remote(pop, str(Path(root).resolve()), cpus, token, gpus_per_run)] = pop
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
                except ray.exceptions.RayTaskError as exc:  # the task raised before it could train (an import)
                    line = (str(exc).strip().splitlines() or [type(exc).__name__])[-1]
                    outcome = [(sp.run_id, "failed", f"ray task failed: {line}") for sp in pop]
                except ray.exceptions.RayError as exc:  # no code failed: the node or worker is gone
                    why = _lost(exc)
                    outcome = []
                    for sp in pop:
                        if run_state(root, sp).state == "done":
                            outcome.append((sp.run_id, "done", None))
                        else:
                            mark_interrupted(root, sp, f"{why}; rerun to resume")
                            outcome.append((sp.run_id, "interrupted", why))
                for spec, (run_id, status, err) in zip(pop, outcome, strict=True):
                    if status == "failed" and run_state(root, spec).state != "failed":
                        with contextlib.suppress(OSError, OceanBenchError):  # the driver's side keeps it
                            mark_failed(root, spec, err or "failed")
                    results[run_id] = status
                    event(status, spec, err)
            if poll is not None:
                poll()
        return results
    finally:
        for mark in marks:
            mark.unlink(missing_ok=True)
        if started_here:
            ray.shutdown()
