"""Where a sweep's points run: a local process pool, or an existing Dask distributed cluster.

- Local (default): :class:`concurrent.futures.ProcessPoolExecutor` with ``--workers``
  processes (forkserver). The standard library's pool, not a Dask ``LocalCluster``: it opens no
  socket at all (a LocalCluster runs a scheduler, nannies and workers talking TCP), costs less
  per run and at start, and Dask is only needed where it earns its keep, across machines.
  A worker process that dies (``kill -9``, out of memory) breaks the pool: its points and
  every point not yet finished are run again in a new pool, each at most :data:`ATTEMPTS`
  times; a point still without a result is reported in its row (``safe_stop = lost``).
- Dask (``--scheduler tcp://HOST:PORT``): one task per point on the cluster; Dask itself
  reruns the tasks of a worker that dies (its ``allowed-failures``), and a point it gives up
  on (``KilledWorker``) or that raised is reported in its row the same way.

Either way every point ends with a row: a result, or the reason it has none.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from psmc_hil.errors import ConfigError
from psmc_hil.sweep_plan import Point
from psmc_hil.sweep_worker import make_row, run_point

#: Runs of one point in the local pool before it is reported lost.
ATTEMPTS = 2
#: Seconds to wait for a Dask scheduler before giving up (exit 2).
CONNECT_TIMEOUT_S = 5

#: Called with each finished row.
Done = Callable[[dict[str, Any]], None]


def lost_row(point: Point, why: str) -> dict[str, Any]:
    """The row of a point that has no result (its worker died, or the run raised)."""
    row = make_row(point, -1, "", " ".join(why.split()), {})
    row["safe_stop"] = "lost"
    row["stop_consistent"] = False
    return row


def run_local(
    points: Sequence[Point], runs_dir: str, workers: int, done: Done
) -> list[dict[str, Any]]:
    """Every point in a local process pool of ``workers`` processes (module docstring)."""
    rows: dict[str, dict[str, Any]] = {}
    attempts = {p.run: 0 for p in points}
    pending = list(points)
    context = multiprocessing.get_context("forkserver")
    while pending:
        for p in pending:
            attempts[p.run] += 1
        broken = False
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
            futures = {pool.submit(run_point, p, runs_dir): p for p in pending}
            for future in concurrent.futures.as_completed(futures):
                point = futures[future]
                try:
                    row = future.result()
                except BrokenProcessPool:
                    broken = True
                    continue
                except Exception as exc:
                    row = lost_row(point, f"{type(exc).__name__}: {exc}")
                rows[point.run] = row
                done(row)
        pending = [p for p in points if p.run not in rows]
        if not broken:
            break
        for p in [p for p in pending if attempts[p.run] >= ATTEMPTS]:
            rows[p.run] = lost_row(p, f"its worker process died in {ATTEMPTS} attempts")
            done(rows[p.run])
        pending = [p for p in pending if p.run not in rows]
    return [rows[p.run] for p in points]


@contextlib.contextmanager
def dask_client(address: str) -> Iterator[Any]:
    """A ``distributed.Client`` of the cluster at ``address``.

    :raises ConfigError: Dask is not installed, or the scheduler cannot be reached.
    """
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError(
            "--scheduler needs Dask distributed: pip install 'psmc-hil[sweep]'"
        ) from None
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(
            f"--scheduler {address}: cannot reach the Dask scheduler: "
            f"{type(exc).__name__}: {exc}"
        ) from None
    try:
        yield client
    finally:
        client.close()


def run_dask(
    points: Sequence[Point], runs_dir: str, client: Any, done: Done
) -> list[dict[str, Any]]:
    """Every point as one task on the Dask cluster of ``client`` (module docstring)."""
    from distributed import as_completed

    token = uuid.uuid4().hex[:12]  # task keys unique on a cluster other clients share
    futures = {
        client.submit(run_point, p, runs_dir, key=f"psmc-hil-sweep-{token}-{p.run}",
                      pure=False): p
        for p in points
    }
    rows: dict[str, dict[str, Any]] = {}
    for future in as_completed(list(futures), loop=client.loop):
        point = futures[future]
        try:
            row = future.result()
        except Exception as exc:
            row = lost_row(point, f"{type(exc).__name__}: {exc}")
        rows[point.run] = row
        done(row)
    return [rows[p.run] for p in points]


def local_cluster(workers: int) -> Any:
    """A Dask ``LocalCluster`` of ``workers`` single-threaded worker processes, every socket
    bound to 127.0.0.1 (for tests and ``tools/bench_sweep.py``). Its scheduler always serves
    HTTP (health, metrics; the dashboard too when bokeh is installed): on 127.0.0.1, on a free
    port rather than the fixed 8787."""
    from distributed import LocalCluster

    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        scheduler_port=0,
        dashboard_address="127.0.0.1:0",
        worker_dashboard_address=None,
    )
