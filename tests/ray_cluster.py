"""A Ray cluster of several nodes on one machine, for the tests: a head and worker nodes made with
``ray.cluster_utils.Cluster``, every node bound to 127.0.0.1 (the driver, ``run suite --address
127.0.0.1:PORT``, dials loopback too), stopped when the block ends, whatever happens."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

#: the head notices a lost node within a few seconds (Ray's defaults take about half a minute); the workers
#: run at the tests' own priority (Ray's default, nice 15, starves them beside CI's own training jobs)
SYSTEM_CONFIG = {"health_check_initial_delay_ms": 1000, "health_check_period_ms": 1000,
                 "health_check_failure_threshold": 3, "worker_niceness": 0}


#: set in the environment the cluster's own processes start with: Ray's dashboard agent (the job server)
#: otherwise resolves the loopback GCS address to the machine's interface address, as a driver would,
#: and never joins (the driver, ``run suite``, does not get it: it dials loopback by itself)
LOOPBACK_RAY = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}


@contextlib.contextmanager
def loopback_cluster(nodes: list[dict], head_cpus: int = 0, dashboard: bool = False, token: str | None = None):
    """Yield (cluster, worker nodes): a head with ``head_cpus`` CPUs (0: no task runs there) and a worker
    node per entry of ``nodes`` (``ray.cluster_utils.Cluster.add_node``'s arguments: ``num_cpus``,
    ``num_gpus`` (logical GPUs), ``env_vars``); ``dashboard``: the head runs Ray's dashboard and job
    server, on 127.0.0.1 at ``cluster.webui_url``. Token authentication is off (the drivers need
    ``RAY_AUTH_MODE=disabled``), or with ``token`` on, with that token."""
    from ray.cluster_utils import Cluster

    env = {**LOOPBACK_RAY, **({"RAY_AUTH_TOKEN": token} if token else {})}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    pids = set()
    try:
        cluster = Cluster(initialize_head=True, enable_token_auth=bool(token), head_node_args={
            "node_ip_address": "127.0.0.1", "num_cpus": head_cpus, "include_dashboard": dashboard,
            "dashboard_host": "127.0.0.1", "dashboard_port": 0, "_system_config": SYSTEM_CONFIG})
    except BaseException:
        _restore(saved)
        raise
    try:
        workers = [cluster.add_node(node_ip_address="127.0.0.1", **node) for node in nodes]
        cluster.wait_for_nodes()
        for node in [cluster.head_node, *workers]:
            pids |= {p.process.pid for procs in node.all_processes.values() for p in procs}
        yield cluster, workers
    finally:
        with contextlib.suppress(Exception):
            cluster.shutdown()
        for pid in pids | _children(pids):  # nothing of the cluster outlives the test
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        _restore(saved)


def _restore(saved: dict) -> None:
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def raylet_pid(node) -> int:
    return node.all_processes["raylet"][0].process.pid


def _ppid(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def _children(pids: set[int]) -> set[int]:
    """Every descendant of ``pids``."""
    parent = {int(e.name): _ppid(int(e.name)) for e in Path("/proc").iterdir() if e.name.isdigit()}
    out, frontier = set(), set(pids)
    while frontier:
        frontier = {pid for pid, pp in parent.items() if pp in frontier} - out - pids
        out |= frontier
    return out


def node_of(pid: int, nodes: list) -> int | None:
    """The index in ``nodes`` of the node whose raylet started process ``pid`` (a Ray worker), or None."""
    raylets = {raylet_pid(n): i for i, n in enumerate(nodes)}
    while pid and pid > 1:
        if pid in raylets:
            return raylets[pid]
        pid = _ppid(pid)
    return None


def wait_for(predicate, timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.time() + timeout
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the command ended (rc {proc.returncode}) before {what}: "
                                 f"{proc.stdout.read() if proc.stdout else ''}")
        if time.time() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.2)


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "ocean_bench.cli", *args]


def foreign_node(address: str, read_only: Path, cpus: int = 1) -> subprocess.Popen:
    """A worker node of the cluster at ``address`` that sees ``read_only`` read-only (its own mount
    namespace: root and ``unshare`` needed), as a node whose mount of the results path is read-only.
    Its first line of output is its raylet's pid."""
    script = (f"mount --bind {read_only} {read_only} && mount -o remount,bind,ro {read_only} && "
              f"exec {sys.executable} {Path(__file__).resolve()} {address} {cpus}")
    return subprocess.Popen(["unshare", "-m", "sh", "-c", script], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)


def can_unshare() -> bool:
    return os.geteuid() == 0 and subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode == 0


def _node_main(address: str, cpus: int) -> None:
    """Start a worker node (loopback-bound, as ``Cluster.add_node`` starts one), print its raylet's pid,
    and live until killed."""
    import ray._private.node
    import ray._private.parameter

    params = ray._private.parameter.RayParams(
        node_ip_address="127.0.0.1", num_cpus=cpus, num_gpus=0, object_store_memory=150 * 1024 * 1024,
        min_worker_port=0, max_worker_port=0, gcs_address=address, include_log_monitor=False, node_manager_port=0)
    params.dashboard_agent_listen_port = None
    node = ray._private.node.Node(params, head=False, shutdown_at_exit=True, spawn_reaper=True)
    print(raylet_pid(node), flush=True)
    signal.sigwait({signal.SIGTERM, signal.SIGINT})


if __name__ == "__main__":
    _node_main(sys.argv[1], int(sys.argv[2]))


def listening_addresses(pids: set[int]) -> set[str]:
    """The local IPv4/IPv6 addresses that processes ``pids`` (and their descendants) listen on (TCP)."""
    inodes = set()
    for pid in pids | _children(pids):
        with contextlib.suppress(OSError):
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                with contextlib.suppress(OSError):
                    link = os.readlink(fd)
                    if link.startswith("socket:["):
                        inodes.add(link[8:-1])
    out = set()
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                f = line.split()
                if f[3] == "0A" and f[9] in inodes:  # LISTEN
                    out.add(_address(f[1].split(":")[0], width))
    return out


def _address(hexaddr: str, width: int) -> str:
    import ipaddress

    raw = bytes.fromhex(hexaddr)
    if width == 8:
        return str(ipaddress.IPv4Address(raw[::-1]))
    v6 = ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
    return str(v6.ipv4_mapped or v6)  # ::ffff:127.0.0.1 is 127.0.0.1 on a dual-stack socket


def cluster_pids(cluster, nodes) -> set[int]:
    return {p.process.pid for node in [cluster.head_node, *nodes] for procs in node.all_processes.values()
            for p in procs}
