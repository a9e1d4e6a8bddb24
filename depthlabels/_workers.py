"""Worker processes: how many to start, and making them die with their parent.

A worker started by precompute must not outlive the run: on Linux it asks the kernel for
SIGKILL when its parent dies (``prctl(PR_SET_PDEATHSIG)``), and everywhere a watchdog thread
exits the process once its parent pid changes (the parent died and it was re-parented).
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time

__all__ = ["available_cores", "resolve_workers", "die_with_parent"]

log = logging.getLogger(__name__)
_PR_SET_PDEATHSIG = 1
_WATCH_SECONDS = 0.25


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS tells it, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def resolve_workers(requested: int | str, units: int) -> tuple[int, str | None]:
    """Worker processes for ``units`` work units: ``"auto"`` = min(cores, units); an explicit count above
    either is capped. Returns (count, a one-line note when capped, else None)."""
    cores = available_cores()
    limit = max(1, min(cores, units))
    if requested == "auto":
        return limit, None
    if requested > limit:
        return limit, (f"workers: {requested} requested, using {limit} (no more than the {cores} core(s) and "
                       f"the {units} work unit(s) of this run)")
    return requested, None


def die_with_parent(parent_pid: int) -> None:
    """Make this (worker) process exit when ``parent_pid`` dies: PDEATHSIG on Linux, plus a watchdog thread."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - exotic libc
            log.debug("prctl(PR_SET_PDEATHSIG) unavailable; the watchdog thread remains")
    if os.getppid() != parent_pid:  # the parent died before we got here
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(_WATCH_SECONDS)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="depthlabels-parent-watchdog", daemon=True).start()
