"""Files on disk: the one atomic write, and the one integrity scheme of cache files.

Every file of the package (images, run.json, meshes, caches, checkpoints) is written through
:func:`atomic_path`; every cache file (fragments, contour sets, style dictionaries) and every
checkpoint is a *checked* file: ``MAGIC + sha256(payload) + payload``, read back by
:func:`read_checked`, which raises :class:`CorruptCacheError` on any damage (truncation, bit
rot, another format). Owns reading and writing of these files; it must not know what is in
them (fragments.py, dictionary.py, precompute.py, checkpoint.py do).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .errors import InputError

PathLike = str | os.PathLike
#: First bytes of every checked file (the trailing digit is the container's version).
MAGIC = b"SBMCACHE1"
_DIGEST = 32  # sha256 bytes


class CorruptCacheError(ValueError):
    """A cache file (or checkpoint) is truncated, corrupt or of another format: rebuild it."""


# --------------------------------------------------------------------------------------------
# Atomic writing
# --------------------------------------------------------------------------------------------




def _umask() -> int:
    """The process umask (read from /proc where possible, to avoid changing it)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def _prepare_destination(path: Path) -> None:
    """Create the parent folders of ``path``; refuse a destination that is a directory."""
    if path.is_dir():
        raise InputError(f"output '{path}' is a directory; give a file name instead")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as e:
        raise InputError(
            f"cannot create the folder for output '{path}': a part of the path is a file; "
            "choose another output path"
        ) from e


@contextlib.contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically.

    The temporary file is in the same folder (so ``os.replace`` is atomic), is hidden
    (``.{name}.XXXX.tmp{suffix}``) and keeps ``path``'s suffix, so writers that pick the format
    from the extension work. It exists (empty) when yielded; the writer may overwrite it. On
    success it is fsync-ed, given the usual permissions (0o666 minus the umask, not mkstemp's
    0o600) and renamed over ``path``; if the body raises (including KeyboardInterrupt), it is
    deleted and ``path`` is left untouched. Parent folders are created.
    """
    dest = Path(path)
    _prepare_destination(dest)
    fd, tmp_name = tempfile.mkstemp(
        dir=dest.parent, prefix=f".{dest.stem}.", suffix=f".tmp{dest.suffix}"
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`). Returns ``Path(path)``."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path: PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (``\\n`` newlines kept as is). Returns the path."""
    return atomic_write_bytes(path, text.encode(encoding))


# --------------------------------------------------------------------------------------------
# Checked (checksummed) files
# --------------------------------------------------------------------------------------------


def write_checked(path: PathLike, payload: bytes) -> Path:
    """Write ``MAGIC + sha256(payload) + payload`` to ``path`` atomically."""
    return atomic_write_bytes(path, MAGIC + hashlib.sha256(payload).digest() + payload)


def read_checked(path: PathLike) -> bytes:
    """The payload of a file written by :func:`write_checked`.

    Raises:
        FileNotFoundError: no file at ``path``.
        CorruptCacheError: the file is unreadable, too short, of another format, or its
            payload does not match its checksum.
    """
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise
    except OSError as e:
        raise CorruptCacheError(f"{path}: unreadable ({e})") from e
    head = len(MAGIC) + _DIGEST
    if len(data) < head or not data.startswith(MAGIC):
        raise CorruptCacheError(f"{path}: not a cache file of this format (or truncated)")
    payload = data[head:]
    if hashlib.sha256(payload).digest() != data[len(MAGIC):head]:
        raise CorruptCacheError(f"{path}: checksum mismatch (truncated or corrupt)")
    return payload


def save_arrays(path: PathLike, *, compressed: bool = False, **arrays: np.ndarray) -> Path:
    """numpy arrays → a checked ``.npz`` file (no pickles)."""
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return write_checked(path, buf.getvalue())


def load_arrays(path: PathLike) -> dict[str, np.ndarray]:
    """The arrays of a :func:`save_arrays` file; raises :class:`CorruptCacheError`."""
    payload = read_checked(path)
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise CorruptCacheError(f"{path}: unreadable arrays ({e})") from e


def save_state(path: PathLike, state: Any) -> Path:
    """A torch object (tensors, dicts, lists) → a checked file (``torch.save`` payload)."""
    buf = io.BytesIO()
    torch.save(state, buf)
    return write_checked(path, buf.getvalue())


def load_state(path: PathLike, *, weights_only: bool = True) -> Any:
    """The object of a :func:`save_state` file, on the CPU; raises :class:`CorruptCacheError`.

    ``weights_only=False`` only for files this package wrote itself (checkpoints hold numpy
    RNG state), since unpickling can run code.
    """
    payload = read_checked(path)
    try:
        return torch.load(io.BytesIO(payload), map_location="cpu", weights_only=weights_only)
    except Exception as e:  # a checksum-valid payload that torch cannot read: another format
        raise CorruptCacheError(f"{path}: unreadable state ({e})") from e
