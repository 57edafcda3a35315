"""Exclusive file locks held by one process, on every platform.

On POSIX systems (Linux, macOS, the BSDs) a lock is ``flock`` on an open
file: the kernel drops it when the process dies, however it dies, so a
lock left by a killed run is free at once.  Where ``fcntl`` does not exist
(Windows) the lock is :class:`filelock.FileLock` (``msvcrt.locking``,
also released by the OS when the process dies).

:data:`FLOCK` tells which is in use; the tests set it to False to run the
fallback path on Linux.
"""

from __future__ import annotations

import os
from pathlib import Path

try:
    import fcntl as _fcntl
except ImportError:  # Windows
    _fcntl = None

__all__ = ["FLOCK", "FileLockHeld", "try_lock"]

#: True where locks are ``flock`` (POSIX); False: :mod:`filelock`.
FLOCK: bool = _fcntl is not None


class FileLockHeld:
    """An exclusive lock on a file, held until :meth:`release`.

    Parameters
    ----------
    path : Path
        The lock file (created if missing).
    handle : int or filelock.FileLock
        The locked descriptor (flock) or the acquired FileLock.
    """

    def __init__(self, path: Path, handle) -> None:
        self.path = path
        self._handle = handle

    @property
    def held(self) -> bool:
        return self._handle is not None

    def release(self, *, remove: bool = False) -> None:
        """Drop the lock (idempotent); ``remove`` also deletes the lock file while still holding it."""
        handle, self._handle = self._handle, None
        if handle is None:
            return
        if isinstance(handle, int):
            if remove:
                _unlink(self.path)
            os.close(handle)
        else:
            handle.release(force=True)
            if remove:
                _unlink(self.path)


def _unlink(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:   # gone already, or still open elsewhere (Windows)
        pass


def try_lock(path, *, blocking: bool = False) -> FileLockHeld | None:
    """Take the exclusive lock of ``path`` (creating the file); None if another holder has it.

    Parameters
    ----------
    path : path-like
        The lock file.
    blocking : bool
        Wait for the lock instead of returning None.

    Raises
    ------
    OSError
        The lock file cannot be created or opened.
    """
    path = Path(path)
    if FLOCK and _fcntl is not None:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:
            _fcntl.flock(fd, _fcntl.LOCK_EX | (0 if blocking else _fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(fd)
            return None
        except BaseException:
            os.close(fd)
            raise
        return FileLockHeld(path, fd)
    import filelock   # optional: filelock is a dependency on Windows only

    lock = filelock.FileLock(str(path), timeout=-1 if blocking else 0, thread_local=False)
    try:
        lock.acquire()
    except filelock.Timeout:
        return None
    return FileLockHeld(path, lock)
