"""Reading and sealing the ``.npz`` files masilc writes (histories), robustly.

:func:`read_npz` turns every way a file can be unreadable (missing, not a
regular file, empty, truncated, not a zip, a damaged member, a pickled
object) into one :class:`~masilc.errors.MasilcError` naming the file.
:func:`array_digest` is the sha256 a writer stores beside the arrays and a
reader recomputes: a flipped byte, an edited array or a member taken from
another file changes it.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path

import numpy as np

from masilc._text import printable
from masilc.errors import MasilcError

__all__ = ["read_npz", "array_digest", "check_digest", "DIGEST_KEY"]

#: Name of the array holding the sha256 of all the others.
DIGEST_KEY = "sha256"


def array_digest(arrays: dict) -> str:
    """sha256 (hex) over every array's name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        if name == DIGEST_KEY:
            continue
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def read_npz(path, what: str = "masilc file") -> dict:
    """All arrays of an ``.npz`` file, read in full; any failure is a MasilcError naming ``path``."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise MasilcError(f"{path}: no such file") from None
    except OSError as exc:
        raise MasilcError(f"{path}: cannot read ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise MasilcError(f"{path}: not a regular file, expected a {what}")
    if st.st_size == 0:
        raise MasilcError(f"{path}: empty file, expected a {what}")
    try:
        with np.load(path, allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise ValueError("a single array, not an .npz archive")
            return {k: data[k] for k in data.files}
    except MemoryError:
        raise MasilcError(f"{path}: too large to read") from None
    except Exception as exc:  # BadZipFile, EOFError, zlib.error, ValueError, OSError, KeyError, ...
        raise MasilcError(f"{path}: not a readable {what}: damaged, truncated or another kind of file "
                          f"({type(exc).__name__}: {printable(exc, 60)})") from None


def check_digest(path, arrays: dict, *, required: bool) -> None:
    """Compare the stored sha256 with the arrays; a mismatch (or a missing one, if required) is refused."""
    stored = arrays.get(DIGEST_KEY)
    if stored is None:
        if required:
            raise MasilcError(f"{path}: has no checksum; it was not written by this version of masilc")
        return
    if array_digest(arrays) != str(stored):
        raise MasilcError(f"{path}: checksum mismatch: the file was damaged or edited after it was written")
