"""One executor for all per-specimen work: serial, local processes, or a Dask cluster.

Every job morphvq runs many times (prepare a mesh, landmark a target, map a target to a
reference) is a pure function ``task(shared, item)`` of one specimen and what all of them
share (settings, the fitted templates). The executor sends ``shared`` to each worker once,
not once per task, and yields results as they finish so the caller can write them at once
and keep memory flat in the number of specimens.

Choices (``make_executor``):

- ``jobs=1``: this process (tests, debugging, tiny runs);
- ``jobs=N`` (default -1: every core this process may use, counting CPU affinity and cgroup
  limits, as Slurm and containers set them): a local pool of spawned single-threaded
  processes, which die with their parent;
- ``cluster=ADDRESS``: Dask distributed (``pip install morphvq[dask]``); ADDRESS is a
  scheduler address (``tcp://host:8786``), a scheduler JSON file, or ``local`` for a
  ``LocalCluster`` of ``jobs`` workers on this machine.

``n_jobs`` follows scikit-learn: -1 all available cores, -2 all but one, N exactly N.
"""

from __future__ import annotations

import ctypes
import logging
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from .errors import ConfigError

__all__ = [
    "DaskExecutor",
    "Executor",
    "ProcessExecutor",
    "SerialExecutor",
    "available_cpus",
    "make_executor",
    "resolve_jobs",
    "worker_initializer",
]

logger = logging.getLogger(__name__)

Task = Callable[[Any, Any], Any]

_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


# ----------------------------------------------------------------------------- CPU count
def _cgroup_cpus() -> float | None:
    """CPUs allowed by the cgroup CPU quota (v2 ``cpu.max`` or v1 CFS), None when unlimited."""
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            return int(quota) / int(period)
        return None
    except (OSError, ValueError):
        pass
    try:
        quota = int(Path("/sys/fs/cgroup/cpu/cpu.cfs_quota_us").read_text())
        period = int(Path("/sys/fs/cgroup/cpu/cpu.cfs_period_us").read_text())
        return quota / period if quota > 0 and period > 0 else None
    except (OSError, ValueError):
        return None


def available_cpus() -> int:
    """Cores this process may use: CPU affinity, the cgroup quota and Slurm's allocation."""
    try:
        count = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        count = os.cpu_count() or 1
    quota = _cgroup_cpus()
    if quota is not None:
        count = min(count, max(1, math.floor(quota)))
    slurm = os.environ.get("SLURM_CPUS_PER_TASK")
    if slurm and slurm.isdigit():
        count = min(count, int(slurm))
    return max(1, count)


def resolve_jobs(n_jobs: int | None) -> int:
    """Worker count from scikit-learn's convention (-1: all available, -2: all but one...)."""
    if n_jobs is None:
        return 1
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int):
        raise ConfigError(f"--jobs must be an integer, not {n_jobs!r}")
    if n_jobs == 0:
        raise ConfigError("--jobs 0 is not a worker count: use -1 for all cores, or N >= 1")
    if n_jobs < 0:
        return max(1, available_cpus() + 1 + n_jobs)
    return n_jobs


# ------------------------------------------------------------------------- worker set-up
_PR_SET_PDEATHSIG = 1
_SHARED: Any = None


def _watch_parent(parent: int, interval: float) -> None:
    while True:
        time.sleep(interval)
        if os.getppid() != parent:
            os._exit(1)


def worker_initializer(single_thread: bool = True) -> None:
    """Tie a pool worker's life to its parent's (kill -9, closed terminal, Slurm time limit).

    On Linux the kernel signals the worker when its parent dies (``PR_SET_PDEATHSIG``);
    everywhere, a daemon thread notices the re-parenting and exits. BLAS is limited to one
    thread: one process per core is faster than threads on the small matrices used here.
    """
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        except OSError:
            pass
    threading.Thread(target=_watch_parent, args=(parent, 1.0), daemon=True).start()
    if single_thread:
        _single_thread()


def _single_thread() -> None:
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:
        pass
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _pool_initializer(shared: Any) -> None:
    global _SHARED
    worker_initializer()
    _SHARED = shared


def _pool_call(task: Task, item: Any) -> Any:
    return task(_SHARED, item)


# ----------------------------------------------------------------------------- executors
class Executor:
    """Runs ``task(shared, item)`` for every item; yields ``(index, result)`` as they finish.

    A task's exception propagates to the caller: tasks catch what is one specimen's fault
    (a bad mesh) themselves and return it as a result, so anything raised is a real bug or
    an interruption and stops the run.
    """

    name = "executor"
    n_workers = 1

    def map_unordered(
        self, task: Task, items: Iterable[Any], shared: Any = None
    ) -> Iterator[tuple[int, Any]]:
        raise NotImplementedError

    def map(self, task: Task, items: Iterable[Any], shared: Any = None) -> list[Any]:
        """Results in input order (for small result objects only)."""
        items = list(items)
        results: list[Any] = [None] * len(items)
        for index, result in self.map_unordered(task, items, shared):
            results[index] = result
        return results

    def close(self) -> None:
        """Release the workers (a no-op for executors that own none)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def describe(self) -> str:
        return f"{self.name} ({self.n_workers} worker{'s' if self.n_workers != 1 else ''})"


class SerialExecutor(Executor):
    """Everything in this process, in order, with one BLAS thread like the workers.

    The same thread count makes the same floating-point sums, so a serial run gives results
    identical to a pool or a cluster (nearest-vertex ties would otherwise fall differently).
    """

    name = "serial"

    def map_unordered(self, task, items, shared=None):
        from threadpoolctl import threadpool_limits

        for index, item in enumerate(items):
            with threadpool_limits(1):
                result = task(shared, item)
            yield index, result


class ProcessExecutor(Executor):
    """A local pool of spawned, single-threaded worker processes (no extra dependency).

    Spawned rather than forked: a fork of a process holding BLAS or torch thread pools can
    deadlock. At most ``2 * n_workers`` tasks are in flight, so a million items never sit
    in the pool's queue (flat memory).
    """

    name = "processes"

    def __init__(self, n_workers: int):
        self.n_workers = max(1, int(n_workers))

    def map_unordered(self, task, items, shared=None):
        items = list(items)
        if self.n_workers == 1 or len(items) <= 1:
            yield from SerialExecutor().map_unordered(task, items, shared)
            return
        # The pool spawns its workers lazily, at the first submissions: the variables must
        # stay set until the map is over, so that every BLAS a worker loads (numpy's, scipy's
        # own) starts single-threaded. Two workers with two BLAS threads each on two cores
        # run almost three times slower.
        saved = {key: os.environ.get(key) for key in _THREAD_VARIABLES}
        os.environ.update({key: "1" for key in _THREAD_VARIABLES})
        pool = ProcessPoolExecutor(
            min(self.n_workers, len(items)),
            mp_context=mp.get_context("spawn"),
            initializer=_pool_initializer,
            initargs=(shared,),
        )
        try:
            pending: dict = {}
            queue = iter(enumerate(items))
            limit = 2 * self.n_workers
            for index, item in queue:
                pending[pool.submit(_pool_call, task, item)] = index
                if len(pending) >= limit:
                    break
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    index = pending.pop(future)
                    yield index, future.result()
                    for next_index, item in queue:
                        pending[pool.submit(_pool_call, task, item)] = next_index
                        break
        except BrokenProcessPool as exc:
            raise RuntimeError(
                "worker processes died or could not start (out of memory? a script calling "
                "morphvq needs an `if __name__ == '__main__':` guard)"
            ) from exc
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
            _restore(saved)


def _restore(saved: dict) -> None:
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def _dask_call(task: Task, shared: Any, item: Any) -> Any:
    _single_thread()
    return task(shared, item)


class DaskExecutor(Executor):
    """Tasks on a Dask distributed cluster; ``shared`` is scattered to every worker once.

    Parameters
    ----------
    address : str
        ``local`` (a ``LocalCluster`` of ``n_workers`` single-threaded processes here), a
        scheduler address such as ``tcp://host:8786``, or a scheduler JSON file (what
        ``dask scheduler --scheduler-file`` and dask-jobqueue write).
    n_workers : int
        Workers of a ``local`` cluster.

    Work and output folders must be on a file system that every worker sees.
    """

    name = "dask"

    def __init__(self, address: str, n_workers: int = 1):
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise ConfigError(
                "--cluster needs Dask distributed: pip install 'morphvq[dask]'"
            ) from exc
        self.address = address
        self._cluster = None
        if address == "local":
            saved = {key: os.environ.get(key) for key in _THREAD_VARIABLES}
            os.environ.update({key: "1" for key in _THREAD_VARIABLES})
            try:
                self._cluster = LocalCluster(
                    n_workers=max(1, int(n_workers)),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                )
            finally:
                _restore(saved)
            self.client = Client(self._cluster)
        elif Path(address).is_file():
            self.client = Client(scheduler_file=address)
        else:
            try:
                self.client = Client(address, timeout="30s")
            except (OSError, TimeoutError) as exc:
                raise ConfigError(
                    f"--cluster {address}: no Dask scheduler answers there ({exc}); start one "
                    "with `dask scheduler` or pass `local`"
                ) from exc
        self.n_workers = max(1, len(self.client.scheduler_info().get("workers", {})))

    def map_unordered(self, task, items, shared=None):
        from distributed import as_completed

        items = list(items)
        if not items:
            return
        remote = self.client.scatter(shared, broadcast=True) if shared is not None else None
        futures = {}
        for index, item in enumerate(items):
            future = self.client.submit(_dask_call, task, remote, item, pure=False)
            futures[future] = index
        try:
            for future in as_completed(futures):
                yield futures[future], future.result()
        finally:
            self.client.cancel(list(futures))

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()

    def describe(self) -> str:
        return f"dask at {self.address} ({self.n_workers} workers)"


def make_executor(jobs: int | None = -1, cluster: str | None = None) -> Executor:
    """The executor for a command's ``--jobs`` and ``--cluster``."""
    n_workers = resolve_jobs(jobs)
    if cluster:
        return DaskExecutor(cluster, n_workers)
    if n_workers == 1:
        return SerialExecutor()
    return ProcessExecutor(n_workers)
