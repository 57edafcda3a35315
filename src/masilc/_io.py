"""Atomic file writes: readers never see a half-written file."""

from __future__ import annotations

import contextlib
import ctypes
import errno
import hashlib
import json
import os
import shutil
import signal
import sys
import tempfile
import threading
from pathlib import Path
from typing import Callable

from masilc import _locks
from masilc.errors import MasilcError


def atomic_write(path, write: Callable, *, binary: bool = True, sync: bool = True) -> Path:
    """Write ``path`` by calling ``write(fileobj)`` on a temporary file, then renaming it.

    The temporary file lives in the same folder, so the final ``os.replace``
    is atomic; on any error it is removed and ``path`` is left untouched.
    With ``sync`` (default) the data reach the disk before the rename (they
    survive a power cut); without, a killed process still leaves the old
    file or the whole new one.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as fh:
            write(fh)
            fh.flush()
            if sync:
                os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # as an ordinary open() would create it
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def _umask() -> int:
    """The process's umask (read by setting it and putting it back)."""
    umask = os.umask(0)
    os.umask(umask)
    return umask


# -- result sets ---------------------------------------------------------------------------------

def _unlink_lock(folder: Path) -> None:
    """Remove the staging folder's lock file from the folder it became."""
    try:
        os.unlink(folder / ".lock")
    except FileNotFoundError:
        pass


@contextlib.contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM back during the block; one that came is raised again after it.

    Python runs signal handlers in the main thread between two bytecodes, so
    a handler that raises (``masilc``'s own, or Python's KeyboardInterrupt)
    could break a publication between its renames and its clean-up.  Inside
    the block a handler that only records takes their place; after it the
    previous handlers are back and a recorded signal is sent again, to them.
    Outside the main thread, where handlers cannot be set, the block runs as
    it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) is None:   # a handler set outside Python: it could not be put back
            continue
        try:
            previous[sig] = signal.signal(sig, lambda signum, frame: got.append(signum))
        except (ValueError, OSError):       # none can be set here
            pass
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if got:
            signal.raise_signal(got[0])


MANIFEST = ".masilc-results.json"
_RENAME_EXCHANGE = 2     # Linux renameat2 flag
_RENAME_SWAP = 2         # macOS renamex_np flag
#: Whether :meth:`ResultSet.publish` may swap the old and the new set in one call
#: (Linux ``renameat2``, macOS ``renamex_np``); the tests set it to False to run the fallback.
EXCHANGE = True


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically; False where the OS or the file system cannot.

    Linux: ``renameat2(RENAME_EXCHANGE)`` (3.15+; not on every file system).
    macOS: ``renamex_np(RENAME_SWAP)`` (10.12+; APFS and HFS+).  Elsewhere
    (Windows) False, and :meth:`ResultSet.publish` renames in two steps.
    """
    if not EXCHANGE or not (sys.platform.startswith("linux") or sys.platform == "darwin"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if sys.platform == "darwin":
            fn = libc.renamex_np
            fn.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint]
            call = lambda: fn(os.fsencode(a), os.fsencode(b), _RENAME_SWAP)   # noqa: E731
        else:
            fn = libc.renameat2
            fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
            at_fdcwd = -100
            call = lambda: fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE)  # noqa: E731
    except (OSError, AttributeError, TypeError):
        return False
    if call() == 0:
        return True
    err = ctypes.get_errno()

    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, errno.ENOTSUP):  # this file system cannot swap
        return False
    raise OSError(err, os.strerror(err), str(b))


def _remove_tree(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)


class ResultSet:
    """A set of result files published all at once: a reader sees the old set or the whole new one.

    The files are written into a fresh staging folder ``.NAME.masilc-partial``
    beside the target folder ``NAME``, which only this run can hold (a lock
    inside it; a second run into the same target is refused while the first
    is writing; a staging folder left by a killed run is removed).  On
    :meth:`publish` the staging folder becomes the target with one rename, or,
    if the target exists, with one atomic exchange (``renameat2``) followed
    by removing the old set (where no exchange exists, as on Windows or some
    file systems, the old set is renamed aside first: for a moment the
    target is missing, never half-written).  On any error, Ctrl-C or SIGTERM before that,
    the staging folder is removed and the target is as it was.

    The target must be new, an empty folder, or a folder of masilc results
    (it holds the manifest :data:`MANIFEST` listing the files with their
    sha256) holding nothing else: a file the manifest does not list, or
    whose sha256 has changed since, is refused by name, so no file masilc
    did not write, or that was edited since, is ever replaced.

    Parameters
    ----------
    target : path
    option : str
        How the target was given (``"--out"``), for messages.
    """

    def __init__(self, target, *, option: str = "out"):
        self.target = Path(target)
        self.option = option
        self.staging = self.target.parent / f".{self.target.name}.masilc-partial"
        self._lock: _locks.FileLockHeld | None = None
        self.files: list[str] = []

    # -- claiming ------------------------------------------------------------
    def _error(self, message: str):
        return MasilcError(f"{self.option}: {self.target}: {message}")

    def _check_target(self) -> None:
        t = self.target
        if t.exists() or t.is_symlink():
            if not t.is_dir() or t.is_symlink():
                raise self._error("exists and is not a directory")
            entries = [p.name for p in t.iterdir()]
            if entries and MANIFEST not in entries:
                raise self._error("is not empty and holds no masilc results; pick a new or empty folder")
            if entries:
                self._verify(t)
            if not os.access(t, os.W_OK | os.X_OK):
                raise self._error("is not writable")
        parent = t.parent
        if not parent.exists():
            try:
                parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise self._error(f"cannot create its parent folder ({exc.strerror})") from None
        if not parent.is_dir():
            raise self._error(f"its parent {parent} is not a directory")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise self._error(f"cannot write in its parent folder {parent} (permission denied)")

    def _verify(self, t: Path) -> None:
        """Refuse to replace a folder holding anything its manifest does not account for.

        Every file under ``t`` must be listed in the manifest with the sha256
        it had when masilc wrote it; a file added since (a user's notes, a
        sweep's table) or edited since is named, and the folder is left alone.
        Files listed but gone since are no reason to refuse.
        """
        try:
            data = json.loads((t / MANIFEST).read_text(encoding="utf-8"))
            listed = data["files"]
            if not isinstance(listed, dict):
                raise TypeError
        except (OSError, ValueError, KeyError, TypeError):
            raise self._error(f"its {MANIFEST} is unreadable, so what it holds cannot be checked; "
                              "pick a new or empty folder") from None
        for p in sorted(t.rglob("*")):
            if p.is_dir() and not p.is_symlink():
                continue
            name = str(p.relative_to(t))
            if name in (MANIFEST, ".lock"):
                continue
            if name not in listed or p.is_symlink() or not p.is_file():
                raise self._error(f"holds {name}, which is not one of the masilc results it holds; "
                                  "move it away or pick another folder")
            digest = hashlib.sha256()
            with open(p, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    digest.update(block)
            if digest.hexdigest() != listed[name]:
                raise self._error(f"{name} was changed after masilc wrote it; move it away or pick "
                                  "another folder")

    def claim(self) -> "ResultSet":
        """Check the target and take the staging folder (before any computation)."""
        self._check_target()
        if not _locks.FLOCK:
            return self._claim_beside()
        for _ in range(3):
            try:
                fresh = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.", suffix=".claim", dir=self.target.parent))
                os.chmod(fresh, 0o777 & ~_umask())     # the folder published: as mkdir would make it
                lock = _locks.try_lock(fresh / ".lock", blocking=True)
            except OSError as exc:
                raise self._error(f"cannot write beside it in {self.target.parent} ({exc.strerror})") from None
            assert lock is not None
            try:
                os.rename(fresh, self.staging)        # fails if another staging folder is there
            except OSError:
                lock.release()
                _remove_tree(fresh)
                if self._stale():
                    continue
                raise self._error("another masilc run is writing this folder; wait for it or pick another "
                                  "--out") from None
            self._lock = lock
            return self
        raise self._error("cannot take the staging folder beside it")

    def _claim_beside(self) -> "ResultSet":
        """Without ``flock`` (Windows): the lock is a file beside the staging folder, ``.NAME.masilc-lock``.

        A folder holding an open file cannot be renamed there, so the lock
        cannot live inside the staging folder; a staging folder found while
        the lock is free was left by a run that is gone, and is removed.
        """
        try:
            lock = _locks.try_lock(self.target.parent / f".{self.target.name}.masilc-lock")
        except OSError as exc:
            raise self._error(f"cannot write beside it in {self.target.parent} ({exc.strerror})") from None
        if lock is None:
            raise self._error("another masilc run is writing this folder; wait for it or pick another --out")
        try:
            if self.staging.exists() or self.staging.is_symlink():
                _remove_tree(self.staging)
            self.staging.mkdir()
        except OSError as exc:
            lock.release(remove=True)
            raise self._error(f"cannot write beside it in {self.target.parent} ({exc.strerror})") from None
        self._lock = lock
        return self

    def _stale(self) -> bool:
        """Remove a staging folder whose run is gone (its lock is free); True if removed."""
        if not (self.staging / ".lock").exists():
            _remove_tree(self.staging) if self.staging.exists() else None
            return True
        try:
            lock = _locks.try_lock(self.staging / ".lock")
        except OSError:
            return False
        if lock is None:
            return False
        _remove_tree(self.staging)
        lock.release()
        return True

    # -- writing ---------------------------------------------------------------
    def path(self, name: str) -> Path:
        """Where to write the file ``name`` of the set (inside the staging folder)."""
        if self._lock is None:
            raise self._error("the result set is not claimed")
        return self.staging / name

    def translate(self, exc: OSError):
        """A MasilcError for a failed write, naming the target file rather than the staging one."""
        name = str(exc.filename or "")
        shown = name.replace(str(self.staging), str(self.target)) if name else str(self.target)
        if "/." in shown and shown.endswith(".tmp"):       # an atomic_write temporary: name its file
            head, _, tail = shown.rpartition("/.")
            shown = head + "/" + tail.split(".tmp")[0].rsplit(".", 1)[0]

        return MasilcError(f"{self.option}: {shown}: cannot write ({exc.strerror or exc})")

    # -- publishing --------------------------------------------------------------
    def _manifest(self) -> None:
        files = {}
        for p in sorted(self.staging.rglob("*")):
            if p.is_file() and p.name not in (".lock", MANIFEST):
                files[str(p.relative_to(self.staging))] = hashlib.sha256(p.read_bytes()).hexdigest()
        text = json.dumps({"format": "masilc-results", "version": 1, "files": files}, indent=1)
        atomic_write(self.staging / MANIFEST, lambda fh: fh.write(text + "\n"), binary=False)

    def publish(self) -> Path:
        """Make the staged files the target folder, all at once.

        Ctrl-C or SIGTERM during it is held back until it is done (see
        :func:`_signals_held`): the folder is then the old set or the new one,
        with no lock file in it and no staging folder beside it.
        """
        with _signals_held():
            try:
                self._manifest()
                if self.target.exists():
                    if _exchange(self.staging, self.target):
                        _unlink_lock(self.target)
                        _remove_tree(self.staging)       # now the old set
                    else:
                        old = self.target.parent / f".{self.target.name}.masilc-old"
                        _remove_tree(old)
                        os.rename(self.target, old)
                        os.rename(self.staging, self.target)
                        _unlink_lock(self.target)
                        _remove_tree(old)
                else:
                    os.rename(self.staging, self.target)
                    _unlink_lock(self.target)
            except OSError as exc:
                raise self.translate(exc) from None
            finally:
                self.release()
        return self.target

    def release(self) -> None:
        """Drop the staging folder (if still there) and the lock."""
        if self._lock is not None:
            if self.staging.exists():
                _remove_tree(self.staging)
            self._lock.release(remove=not _locks.FLOCK)   # the lock file beside the target goes too
            self._lock = None

    def __enter__(self) -> "ResultSet":
        if self._lock is None:
            self.claim()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
