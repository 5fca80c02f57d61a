"""The Ray backend: rows of tasks from Ray tasks, on a cluster or on a local Ray instance started
for the sweep, each node's compiled planners built before its first run."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Iterator, TextIO
from urllib.parse import urlsplit

from ciddp.controller.scenario import REPO_ROOT
from ciddp.controller.sweep.errors import SweepError, one_line
from ciddp.controller.sweep.execute import Task, execute, failure_row
from ciddp.controller.sweep.plan import Plan, Run
from ciddp.controller.sweep.preflight import warm_compiled_cache

LOCAL_RAY = "local"             # --ray without an address: a Ray instance started for the command


def _ray_module():
    try:
        import ray
    except ImportError:
        raise SweepError("--ray needs Ray: pip install -e '.[cluster]'") from None
    if not hasattr(ray, "init"):  # a folder named ray on sys.path (Ray's own /tmp/ray, say), not Ray
        where = ", ".join(getattr(ray, "__path__", [])) or getattr(ray, "__file__", "?")
        raise SweepError(f"--ray needs Ray: pip install -e '.[cluster]' (the 'ray' found is {where}, not Ray)")
    return ray


def ray_source_checkout() -> Path:
    """The checkout whose code Ray ships to its workers. An installed package has none: its
    directory is site-packages, which Ray would try to upload whole."""
    if not (REPO_ROOT / "pyproject.toml").is_file():
        raise SweepError(f"--ray needs a source checkout installed with pip install -e '.[cluster]'; "
                         f"this ciddp is installed in {REPO_ROOT}, which is not one")
    return REPO_ROOT


PACKAGE_PARTS = ("__init__.py", "__main__.py", "planner", "controller", "mjcf", "runs")
NOT_SHIPPED = ("out", "__pycache__", "*.pyc", "*.rrd")


def _ray_runtime_env(local: bool, staging: Path) -> dict:
    # The workers import this checkout's ciddp (and its mjcf/), shipped by Ray as a module, so
    # the driver and the cluster never run two versions. A local instance also shares this
    # machine's cache.
    env = {"py_modules": [str(_staged_package(staging))]}
    if local:
        env["env_vars"] = {k: v for k, v in os.environ.items() if k.startswith("CIDDP_")}
    return env


def _staged_package(staging: Path) -> Path:
    """A copy of the checkout's package as a folder named ciddp (the name Ray imports it by):
    the repository root is the package, but its folder may have any name."""
    source, package = ray_source_checkout(), staging / "ciddp"
    package.mkdir()
    for part in PACKAGE_PARTS:
        if (source / part).is_dir():
            shutil.copytree(source / part, package / part, ignore=shutil.ignore_patterns(*NOT_SHIPPED))
        elif (source / part).is_file():
            shutil.copy2(source / part, package / part)
    return package


RAY_REACH_TIMEOUT_S = 5.0  # a cluster address must accept a connection within this (Ray's own retries take minutes)


def check_ray_reachable(address: str) -> None:
    """SweepError (one line, before any directory is made) when a HOST:PORT cluster address accepts no
    connection; LOCAL_RAY and "auto" are not checked."""
    if address in (LOCAL_RAY, "auto"):
        return
    parts = urlsplit(address if "://" in address else f"ray://{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if not host or not port:
        raise SweepError(f"--ray {address}: expected HOST:PORT (or ray://HOST:PORT, or auto)")
    try:
        socket.create_connection((host, port), timeout=RAY_REACH_TIMEOUT_S).close()
    except OSError as e:
        raise SweepError(f"--ray {address}: cannot reach the cluster ({e.strerror or e}); is its head "
                         f"running (`ray start --head`)?") from None


def ray_rows(tasks: list[Task], address: str, workers: int, plan: Plan, runs: list[Run],
             hard_limit_s: float | None = None, stream: TextIO = sys.stderr) -> Iterator[dict]:
    """Rows in the order runs finish, from Ray tasks: on the cluster at `address`, or on a Ray
    instance started for this call (address LOCAL_RAY, `workers` CPUs)."""
    import logging
    ray = _ray_module()
    local = address == LOCAL_RAY
    options = {"num_cpus": workers, "include_dashboard": False} if local else {}
    try:
        with tempfile.TemporaryDirectory() as staging:   # Ray uploads the package at init
            ray.init(address=address, log_to_driver=False, runtime_env=_ray_runtime_env(local, Path(staging)),
                     logging_level=logging.WARNING, **options)
    except Exception as e:  # Ray raises ConnectionError, ValueError, RuntimeError, TimeoutError...
        raise SweepError(f"--ray {address}: cannot start or reach the cluster: {one_line(e)}") from None
    queue, pending = list(reversed(tasks)), {}
    try:
        if not local:
            _warm_ray_nodes(ray, plan, runs, stream)
        remote = ray.remote(num_cpus=1, max_retries=0)(execute)
        capacity = max(1, int(ray.cluster_resources().get("CPU", 1)))
        while queue or pending:
            # No more in flight than CPUs: a task starts when it is submitted, so the time since
            # then is its run time (for the hard limit) and rows stream in finishing order.
            while queue and len(pending) < capacity:
                task = queue.pop()
                pending[remote.remote(task)] = (task, time.monotonic())
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                task, since = pending.pop(ref)
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayError as e:
                    yield failure_row(task, f"ray: {type(e).__name__}: {one_line(e)[:300]}",
                                      time.monotonic() - since)
            for ref, (task, since) in list(pending.items()):
                if hard_limit_s is not None and time.monotonic() - since > hard_limit_s:
                    ray.cancel(ref, force=True)
                    del pending[ref]
                    yield failure_row(task, f"time limit: killed after {hard_limit_s:g} s", hard_limit_s)
    finally:
        for ref in pending:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        ray.shutdown()


def _warm_ray_nodes(ray, plan: Plan, runs: list[Run], stream: TextIO) -> None:
    """Build the compiled planners once on every node before any run is sent to it."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
    nodes = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) > 0]
    warm = ray.remote(num_cpus=1, max_retries=0)(warm_compiled_cache)
    refs = [warm.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
            .remote(runs) for n in nodes]
    for node, info in zip(nodes, ray.get(refs)):
        print(f"{plan.sweep.name}: node {node.get('NodeManagerAddress')}: {info['libraries']} compiled "
              f"planner(s) ready in {info['seconds']:.1f} s", file=stream)
