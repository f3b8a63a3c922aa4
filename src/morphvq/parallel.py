"""What every worker process of a local pool runs first: die with the parent, one BLAS thread.

A killed ``prepare`` or ``landmark`` (kill -9, a closed terminal, a Slurm time limit) must not
leave workers running and writing. On Linux the kernel is asked to signal the worker when
its parent dies (``PR_SET_PDEATHSIG``); everywhere, a daemon thread also notices that the
parent has gone (the worker is re-parented) and exits.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

__all__ = ["worker_initializer"]

_PR_SET_PDEATHSIG = 1


def _watch_parent(parent: int, interval: float) -> None:
    while True:
        time.sleep(interval)
        if os.getppid() != parent:
            os._exit(1)


def worker_initializer(single_thread: bool = True) -> None:
    """Pool initializer: tie the worker's life to its parent's (and limit BLAS threads)."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        except OSError:
            pass
    threading.Thread(target=_watch_parent, args=(parent, 1.0), daemon=True).start()
    if single_thread:
        try:
            from threadpoolctl import threadpool_limits

            threadpool_limits(1)
        except ImportError:
            pass
