"""Worker processes that end with the service: parent-death signal (Linux) and a parent watchdog.

A pool worker spawned by the service calls ``bind_to_parent`` first: on Linux the kernel sends it
SIGKILL when the service process dies (``prctl(PR_SET_PDEATHSIG)``), whatever the worker is doing,
so a crashed service leaves no solver behind holding memory and a core. Elsewhere, and as a second
line, a daemon thread polls the parent's pid and ends the worker when it changes.
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import ctypes.util
import multiprocessing as mp
import os
import signal
import sys
import threading
import time

from kafo_tuner.study.sweep import PoolRunner

PR_SET_PDEATHSIG = 1
WATCH_EVERY_S = 1.0


def _set_parent_death_signal(sig: int) -> bool:
    """prctl(PR_SET_PDEATHSIG, sig) through libc; False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int) -> None:
    while True:
        if os.getppid() != parent_pid:
            os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(WATCH_EVERY_S)


def bind_to_parent(parent_pid: int) -> None:
    """Make this process die with ``parent_pid`` (its parent); die now if that is already gone."""
    _set_parent_death_signal(signal.SIGKILL)
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os.kill(os.getpid(), signal.SIGKILL)
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="kafo-parent-watch", daemon=True).start()


class BoundPoolRunner(PoolRunner):
    """``PoolRunner`` whose worker processes die with this process (see ``bind_to_parent``)."""

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(max_workers=self.capacity, mp_context=mp.get_context("spawn"),
                                      initializer=bind_to_parent, initargs=(os.getpid(),))
