"""Files on disk: the one atomic write, and the one integrity scheme of cache files.

Every file of the package (images, run.json, meshes, caches, checkpoints) is written through
:func:`atomic_path`; every cache file (fragments, contour sets, style dictionaries) and every
checkpoint is a *checked* file: ``MAGIC + sha256(payload) + payload``, read back by
:func:`read_checked`, which raises :class:`CorruptCacheError` on any damage (truncation, bit
rot, another format). Owns reading and writing of these files; it must not know what is in
them (fragments.py, dictionary.py, precompute.py, checkpoint.py do).

Where the cache lives (:func:`default_cache_dir`: ``$SB_MITSUBA_CACHE`` or the user's cache
folder) and how an entry is built once when several processes want it at the same time
(:func:`load_or_build`: a file lock per entry, then the atomic write) are decided here too.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import os
import tempfile
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

from .errors import InputError, OutputError

PathLike = str | os.PathLike
T = TypeVar("T")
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
    try:
        _prepare_destination(dest)
        fd, tmp_name = tempfile.mkstemp(
            dir=dest.parent, prefix=f".{dest.stem}.", suffix=f".tmp{dest.suffix}"
        )
    except OSError as e:
        raise _output_error(dest, e) from e
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, dest)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(e, OSError) and e.errno in WRITE_ERRNOS:
            raise _output_error(dest, e) from e
        raise


#: errno values that mean "this output cannot be written here" (not a bug of the program).
WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES,
                errno.EPERM, errno.ENOTDIR, errno.EEXIST}


def _output_error(dest: Path, e: OSError) -> Exception:
    """The :class:`OutputError` for failing to write ``dest``; other errors as they are."""
    if e.errno not in WRITE_ERRNOS:
        return e
    return OutputError(f"cannot write {dest}: {e.strerror or e}")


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


def write_checked(path: PathLike, payload: bytes | memoryview) -> Path:
    """Write ``MAGIC + sha256(payload) + payload`` to ``path`` atomically, in three writes (no
    concatenated copy: a paper-preset dictionary is 0.8 GiB)."""
    digest = hashlib.sha256(payload).digest()
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        for part in (MAGIC, digest, payload):
            f.write(part)
    return Path(path)


def read_checked(path: PathLike) -> memoryview:
    """The payload of a file written by :func:`write_checked` (a view of the bytes read).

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
    payload = memoryview(data)[head:]  # a view, not a copy
    if hashlib.sha256(payload).digest() != data[len(MAGIC):head]:
        raise CorruptCacheError(f"{path}: checksum mismatch (truncated or corrupt)")
    return payload


def save_arrays(path: PathLike, *, compressed: bool = False, **arrays: np.ndarray) -> Path:
    """numpy arrays → a checked ``.npz`` file (no pickles)."""
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return write_checked(path, buf.getbuffer())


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
    return write_checked(path, buf.getbuffer())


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


# --------------------------------------------------------------------------------------------
# Where the cache lives, and building an entry once across processes
# --------------------------------------------------------------------------------------------

#: Environment variable naming the cache folder (overridden by ``--cache``).
CACHE_ENV = "SB_MITSUBA_CACHE"


def default_cache_dir() -> Path:
    """The cache folder when none is given: ``$SB_MITSUBA_CACHE``, else the user's cache folder
    by the platform's convention (platformdirs: ``$XDG_CACHE_HOME/sb_mitsuba``, by default
    ``~/.cache/sb_mitsuba`` on Linux, ``~/Library/Caches/sb_mitsuba`` on macOS)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("sb_mitsuba", appauthor=False))


@contextlib.contextmanager
def entry_lock(path: PathLike) -> Iterator[None]:
    """Hold an exclusive lock on the cache entry ``path`` across processes (``fcntl.flock`` on
    ``.NAME.lock`` beside it; the kernel releases it if the holder dies). Where the filesystem
    offers no locks, nothing is locked: the atomic rename alone still leaves one valid entry."""
    import fcntl

    lock = Path(path).with_name(f".{Path(path).name}.lock")  # hidden: globs skip it
    try:
        _prepare_destination(lock)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
    except OSError:  # a read-only cache: nothing to lock (a write would fail clearly later)
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:  # e.g. a filesystem without locks
            pass
        yield
    finally:
        os.close(fd)  # releases the lock


def load_or_build(path: PathLike | None, load: Callable[[Path], T], build: Callable[[], T],
                  save: Callable[[Path, T], Any]) -> T:
    """The cache entry at ``path``, built at most once however many processes ask at once.

    ``load(path)`` returns the entry or raises ``FileNotFoundError`` / :class:`CorruptCacheError`
    (a half-written, truncated or stale entry: rebuilt). On a miss the entry is locked
    (:func:`entry_lock`), looked up again (another process may have built it meanwhile: it is
    loaded, not rebuilt), else built and saved (atomically, by ``save``). ``path=None``: no
    cache, just ``build()``.
    """
    if path is None:
        return build()
    path = Path(path)
    try:
        return load(path)
    except (FileNotFoundError, CorruptCacheError):
        pass
    with entry_lock(path):
        try:
            return load(path)
        except (FileNotFoundError, CorruptCacheError):
            pass
        obj = build()
        save(path, obj)
        return obj
