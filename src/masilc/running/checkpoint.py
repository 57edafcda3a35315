"""Checkpoint folders of a :class:`~masilc.running.campaign.Campaign`.

A checkpoint is a folder::

    setup.masilc           the problem and the settings, written once
    trial_000000.masilc    the measured outputs of each recorded trial
    ...
    .lock                  held by the process that uses the folder (masilc._locks: flock, or
                           filelock where there is no flock)

Every file is *sealed*: ``MAGIC + run id + payload + sha256``, where the
payload is an ``.npy``/``.npz`` image and the digest covers all that comes
before it and the file's context, so a reader can tell that the file is
whole and where it belongs:

- ``setup.masilc``: digest of (file name, payload); the payload holds the
  campaign's random run id.  Its digest is the problem's *fingerprint*.
- ``trial_NNNNNN.masilc``: digest of (run id, fingerprint, file name,
  payload).  A flipped byte, a truncated file, a trial file of another
  campaign (even one of the same size) or of another index, or a trial file
  beside an edited setup (δ, reference, ...) all fail the check.

Every file is written atomically (temporary file, then rename); temporary
files left by a killed process are removed when the folder is next opened.
A folder is used by one :class:`CheckpointFolder` at a time: a second
``Campaign.resume`` of a folder in use is refused.  Every failure to read
is a :class:`~masilc.errors.MasilcError` naming the file.
"""

from __future__ import annotations

import hashlib
import io
import json
import uuid
from pathlib import Path

import numpy as np

from masilc._io import atomic_write
from masilc._locks import FileLockHeld, try_lock
from masilc.errors import MasilcError

__all__ = ["noise_free_name", "CheckpointFolder", "CheckpointError", "FORMAT"]

FORMAT = "masilc-campaign"
VERSION = 2
MAGIC = b"masilc-sealed-1\n"
_DIGEST = 32
_RUN_ID = 32  # uuid4 hex
SETUP = "setup.masilc"
LOCK = ".lock"
#: Upper bound on a sealed file's size read back (a trial of M x N floats is far smaller).
MAX_FILE_BYTES = 1 << 34


class CheckpointError(MasilcError):
    """A checkpoint folder or file is unusable; the message names it."""


def noise_free_name(index: int) -> str:
    """File of the noise-free outputs of learning iteration ``index`` (a simulator's, :meth:`Campaign.record_noise_free`)."""
    return f"true_{index:06d}.masilc"


def trial_name(index: int) -> str:
    return f"trial_{index:06d}.masilc"


def _digest(context: str, payload: bytes) -> bytes:
    h = hashlib.sha256()
    h.update(context.encode("utf-8"))
    h.update(b"\0")
    h.update(payload)
    return h.digest()


def _seal(run_id: str, context: str, payload: bytes) -> bytes:
    head = MAGIC + run_id.encode("ascii")
    return head + payload + _digest(context, head + payload)


def _unseal(path: Path, context: str, run_id: str | None = None) -> tuple[str, bytes]:
    """The run id and payload of a sealed file, after checking its magic, owner and digest."""
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise CheckpointError(f"{path}: {size} bytes, too large for a checkpoint file")
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing from the checkpoint") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read ({exc.strerror})") from None
    head = len(MAGIC) + _RUN_ID
    if len(data) < head + _DIGEST or not data.startswith(MAGIC):
        what = "empty" if not data else "truncated or not a masilc checkpoint file"
        raise CheckpointError(f"{path}: {what}")
    owner = data[len(MAGIC):head].decode("ascii", "replace")
    if run_id is not None and owner != run_id:
        raise CheckpointError(f"{path}: belongs to campaign {owner!r}, but {SETUP} is of campaign {run_id!r}")
    if _digest(context, data[:-_DIGEST]) != data[-_DIGEST:]:
        raise CheckpointError(f"{path}: checksum mismatch: the file is damaged or truncated, "
                              f"or {SETUP} was changed after it was written")
    return owner, data[head:-_DIGEST]


def _npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


class CheckpointFolder:
    """One campaign's checkpoint folder, locked while this object is open.

    Use :meth:`create` for a new campaign and :meth:`open` to resume one.

    Attributes
    ----------
    folder : Path
    meta : dict
        The campaign's JSON settings (format, law, Q, K, ...).
    arrays : dict of ndarray
        The problem's arrays (reference, Laplacian, pinning, u0, δ).
    run_id : str
        Random id of the campaign, the same across resumes.
    fingerprint : str
        sha256 (hex) of the setup file: the problem and the settings.
    """

    def __init__(self, folder: Path, lock_fd: FileLockHeld, meta: dict, arrays: dict, fingerprint: str):
        self.folder = folder
        self._lock_fd: FileLockHeld | None = lock_fd
        self.meta = meta
        self.arrays = arrays
        self.run_id = meta["run_id"]
        self.fingerprint = fingerprint

    # -- opening ---------------------------------------------------------
    @staticmethod
    def _lock(folder: Path) -> FileLockHeld:
        try:
            lock = try_lock(folder / LOCK)
        except OSError as exc:
            raise CheckpointError(f"{folder / LOCK}: cannot create the lock file ({exc.strerror})") from None
        if lock is None:
            raise CheckpointError(f"{folder}: checkpoint folder is in use by another campaign "
                                  "(close it, or wait until it is done)")
        return lock

    @staticmethod
    def _clean_temporaries(folder: Path) -> None:
        for p in folder.iterdir():
            if p.name.startswith(".") and p.name.endswith(".tmp") and p.is_file():
                try:
                    p.unlink()
                except FileNotFoundError:
                    pass

    @staticmethod
    def _check_folder(folder) -> Path:
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise CheckpointError(f"checkpoint: {folder} exists and is not a folder")
        return folder

    @classmethod
    def create(cls, folder, meta: dict, arrays: dict) -> "CheckpointFolder":
        """Start a checkpoint in a new or empty folder and write its setup file."""
        folder = cls._check_folder(folder)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CheckpointError(f"checkpoint: cannot create {folder} ({exc.strerror})") from None
        if any(p.name != LOCK for p in folder.iterdir()):
            raise CheckpointError(f"checkpoint: {folder} is not empty; resume it with Campaign.resume "
                                  "or pick a new folder")
        fd = cls._lock(folder)
        try:
            meta = {"format": FORMAT, "version": VERSION, "run_id": uuid.uuid4().hex, **meta}
            payload = _npz_bytes({**arrays, "metadata_json": np.array(json.dumps(meta, allow_nan=False))})
            data = _seal(meta["run_id"], SETUP, payload)
            _write(folder / SETUP, data)
        except BaseException:
            fd.release()
            raise
        return cls(folder, fd, meta, dict(arrays), hashlib.sha256(data).hexdigest())

    @classmethod
    def open(cls, folder) -> "CheckpointFolder":
        """Lock an existing checkpoint folder, remove stale temporary files and read its setup."""
        folder = cls._check_folder(folder)
        if not folder.is_dir():
            raise CheckpointError(f"{folder}: no such checkpoint folder")
        if not (folder / SETUP).exists():
            raise CheckpointError(f"{folder}: not a masilc campaign checkpoint (no {SETUP})")
        fd = cls._lock(folder)
        try:
            cls._clean_temporaries(folder)
            path = folder / SETUP
            owner, payload = _unseal(path, SETUP)
            try:
                with np.load(io.BytesIO(payload), allow_pickle=False) as data:
                    arrays = {k: data[k] for k in data.files}
                meta = json.loads(str(arrays.pop("metadata_json")))
            except Exception as exc:  # a sealed file with a foreign payload
                raise CheckpointError(f"{path}: not a masilc campaign setup ({type(exc).__name__})") from None
            if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") != VERSION \
                    or meta.get("run_id") != owner:
                raise CheckpointError(f"{path}: not a masilc campaign setup of version {VERSION}")
            fingerprint = hashlib.sha256(path.read_bytes()).hexdigest()
        except BaseException:
            fd.release()
            raise
        return cls(folder, fd, meta, arrays, fingerprint)

    # -- trials ----------------------------------------------------------
    def _trial_context(self, index: int) -> str:
        return f"{self.run_id}/{self.fingerprint}/{trial_name(index)}"

    def count(self) -> int:
        """Number of trial files; they must be numbered 0..count-1 without gaps."""
        names = sorted(p.name for p in self.folder.glob("trial_*.masilc"))
        for i, name in enumerate(names):
            if name != trial_name(i):
                raise CheckpointError(f"{self.folder}: trial {i} is missing from the checkpoint (found {name})")
        return len(names)

    def read_trial(self, index: int, shape: tuple[int, int], *, infinite: bool = False) -> np.ndarray:
        """The outputs ``shape`` (M, N) of trial ``index``, checked (finite; ±inf allowed with ``infinite``, never
        NaN: a deployed agent's record of shared numbers, :mod:`masilc.deploy.shared`)."""
        path = self.folder / trial_name(index)
        _, payload = _unseal(path, self._trial_context(index), self.run_id)
        try:
            y = np.load(io.BytesIO(payload), allow_pickle=False)
        except Exception as exc:
            raise CheckpointError(f"{path}: not a trial record ({type(exc).__name__})") from None
        if not isinstance(y, np.ndarray) or y.dtype != np.float64 or y.shape != tuple(shape) \
                or not np.all(~np.isnan(y) if infinite else np.isfinite(y)):
            raise CheckpointError(f"{path}: expected {'' if infinite else 'finite '}float64 outputs of shape "
                                  f"{tuple(shape)}")
        return y

    def write_trial(self, index: int, outputs: np.ndarray, *, sync: bool = True) -> None:
        """Seal and write the outputs of trial ``index`` atomically (``sync``: to the disk
        before the rename, see :func:`masilc._io.atomic_write`)."""
        self._require_open()
        _write(self.folder / trial_name(index), _seal(self.run_id, self._trial_context(index), _npy_bytes(outputs)),
               sync=sync)

    # -- noise-free outputs of learning iterations -------------------------
    def _true_context(self, index: int) -> str:
        return f"{self.run_id}/{self.fingerprint}/{noise_free_name(index)}"

    def count_noise_free(self) -> int:
        """Number of noise-free records, numbered 0..count-1 without gaps."""
        names = sorted(p.name for p in self.folder.glob("true_*.masilc"))
        for i, name in enumerate(names):
            if name != noise_free_name(i):
                raise CheckpointError(f"{self.folder}: the noise-free outputs of iteration {i} are missing "
                                      f"from the checkpoint (found {name})")
        return len(names)

    def read_noise_free(self, index: int, shape: tuple[int, int]) -> np.ndarray:
        """The noise-free outputs ``(M, N)`` of learning iteration ``index``, checked."""
        path = self.folder / noise_free_name(index)
        _, payload = _unseal(path, self._true_context(index), self.run_id)
        try:
            y = np.load(io.BytesIO(payload), allow_pickle=False)
        except Exception as exc:
            raise CheckpointError(f"{path}: not a noise-free record ({type(exc).__name__})") from None
        if not isinstance(y, np.ndarray) or y.dtype != np.float64 or y.shape != tuple(shape):
            raise CheckpointError(f"{path}: expected float64 outputs of shape {tuple(shape)}")
        return y

    def write_noise_free(self, index: int, outputs: np.ndarray) -> None:
        """Seal and write the noise-free outputs of learning iteration ``index`` atomically.

        They may come after the last trial closed the folder (a simulator gives them after the trial):
        the lock is then taken again for this write."""
        data = _seal(self.run_id, self._true_context(index), _npy_bytes(np.asarray(outputs, dtype=np.float64)))
        if self._lock_fd is not None:
            _write(self.folder / noise_free_name(index), data)
            return
        held = self._lock(self.folder)
        try:
            _write(self.folder / noise_free_name(index), data)
        finally:
            held.release()

    # -- closing ---------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self._lock_fd is not None

    def _require_open(self) -> None:
        if self._lock_fd is None:
            raise CheckpointError(f"{self.folder}: checkpoint is closed")

    def close(self) -> None:
        """Release the folder's lock (the files stay)."""
        if self._lock_fd is not None:
            self._lock_fd.release()
            self._lock_fd = None

    def __del__(self):
        self.close()


def _write(path: Path, data: bytes, sync: bool = True) -> None:
    try:
        atomic_write(path, lambda fh: fh.write(data), sync=sync)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot write ({exc.strerror})") from None
