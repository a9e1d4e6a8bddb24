"""One writer at a time: an exclusive lock file beside the store, held for a whole run.

The lock is ``STORE.lock`` (a sibling of ``STORE``, so it also covers creating, replacing and
deleting the store): JSON ``{"pid", "host", "started", "run_id"}``, created with
``O_CREAT | O_EXCL`` (atomic on local and NFSv3+ filesystems). A lock whose pid is dead on this
host is broken with a note; a live one, or one from another host, is refused naming its
holder; ``force_unlock=True`` breaks any.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
import uuid
from pathlib import Path

from ..errors import StoreError

__all__ = ["WriterLock", "lock_path", "read_lock"]

log = logging.getLogger(__name__)


def lock_path(store: Path) -> Path:
    """``STORE.lock`` beside ``STORE``."""
    store = Path(store)
    return store.with_name(store.name + ".lock")


def read_lock(path: Path) -> dict | None:
    """The holder recorded in a lock file; None when there is none (``{}`` when unreadable)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    try:
        holder = json.loads(text)
        return holder if isinstance(holder, dict) else {}
    except ValueError:
        return {}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _describe(holder: dict) -> str:
    if not holder:
        return "an unreadable lock file"
    started = holder.get("started")
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(started)) if isinstance(started, (int, float)) else "?"
    return f"pid {holder.get('pid')} on host {holder.get('host')!r}, started {when}"


class WriterLock:
    """The exclusive writer lock of a store (a context manager).

    Parameters
    ----------
    store : Path
        The store directory (it need not exist yet).
    force_unlock : bool
        Break an existing lock whoever holds it (``--force-unlock``).

    Raises
    ------
    StoreError
        Another live process, or a process on another host, holds the lock.
    """

    def __init__(self, store: Path, force_unlock: bool = False):
        self.store = Path(store)
        self.path = lock_path(self.store)
        self.force_unlock = force_unlock
        self.run_id = uuid.uuid4().hex
        self.held = False

    def acquire(self) -> "WriterLock":
        me = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time(), "run_id": self.run_id}
        data = json.dumps(me).encode()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = read_lock(self.path)
                if holder is None:
                    continue  # released meanwhile: try again
                self._break_or_refuse(holder)
                continue
            try:
                os.write(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
            self.held = True
            return self
        raise StoreError(f"{self.store}: could not take the writer lock {self.path} (it keeps changing hands)")

    def _break_or_refuse(self, holder: dict) -> None:
        here = socket.gethostname()
        pid = holder.get("pid")
        if self.force_unlock:
            log.warning("%s: --force-unlock: breaking the lock held by %s", self.store, _describe(holder))
        elif holder.get("host") == here and isinstance(pid, int) and not _alive(pid):
            log.warning("%s: breaking a stale lock left by %s (that process is gone)", self.store, _describe(holder))
        elif not holder and time.time() - self.path.stat().st_mtime < 10:
            time.sleep(0.05)  # being written right now by its creator
            return
        else:
            where = "another host" if holder.get("host") != here else "a running process"
            raise StoreError(f"{self.store}: another precompute holds the writer lock ({_describe(holder)}, "
                             f"{where}); wait for it to finish, or pass --force-unlock if it is dead "
                             f"(lock file {self.path})")
        # break it by renaming it aside: of several breakers exactly one rename succeeds
        aside = self.path.with_name(f"{self.path.name}.broken-{uuid.uuid4().hex[:8]}")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return
        if read_lock(aside) != holder:  # someone else took the lock since we read it: give it back
            try:
                os.link(aside, self.path)
            except FileExistsError:
                pass
        aside.unlink(missing_ok=True)

    def release(self) -> None:
        """Remove the lock file if it is still ours."""
        if not self.held:
            return
        self.held = False
        holder = read_lock(self.path)
        if holder is not None and holder.get("run_id") == self.run_id:
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> "WriterLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
