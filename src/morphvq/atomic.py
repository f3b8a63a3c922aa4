"""Atomic file writes: a temporary file in the destination folder, then ``os.replace``.

An interrupted run therefore never leaves a half-written output or cache entry behind.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = [
    "atomic_path",
    "ensure_writable_file",
    "folder_lock",
    "ensure_writable_folder",
    "write_bytes_atomic",
    "write_text_atomic",
]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically.

    The temporary name keeps the final suffix so libraries that pick a format from the
    extension (trimesh, numpy, torch) behave as they would on the real name.
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{final.name}.",
        suffix=suffix if suffix is not None else "".join(final.suffixes),
        dir=final.parent,
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp creates 0600; give the file the mode a plain open() would (umask applied),
        # so colleagues in a shared lab folder can read the results.
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, final)
    except OSError as error:
        if error.errno in _NO_SPACE:
            from .errors import OutputError

            raise OutputError(
                f"{final}: the disk is full ({error.strerror}); free some space and re-run the "
                "same command: finished work is kept and resumed"
            ) from None
        raise
    finally:
        if tmp.exists():
            tmp.unlink()


_NO_SPACE = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once: os.umask can only be read by setting it


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically and return the path."""
    return write_bytes_atomic(path, text.encode(encoding))


def ensure_writable_folder(path: str | os.PathLike, what: str = "output folder") -> Path:
    """Create ``path`` if needed and prove it writable, before any long work starts.

    Raises
    ------
    ConfigError
        One line naming the path: it is a file, lies below a file, or cannot be written.
    """
    from .errors import ConfigError

    folder = Path(path)
    for parent in (folder, *folder.parents):
        if parent.exists() and not parent.is_dir():
            raise ConfigError(
                f"{folder}: the {what} cannot be created, {parent} is a file; choose another path"
            )
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise ConfigError(
            f"{folder}: the {what} is not writable ({reason}); choose a folder you can write to"
        ) from None
    return folder


def ensure_writable_file(path: str | os.PathLike, what: str = "output file") -> Path:
    """Like :func:`ensure_writable_folder` for a file to be written: not a folder, folder ok."""
    from .errors import ConfigError

    target = Path(path)
    if target.is_dir():
        raise ConfigError(f"{target}: the {what} is a folder; give a file name such as model.pt")
    ensure_writable_folder(target.parent, f"folder of the {what}")
    return target


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike, what: str = "output folder"):
    """Hold an exclusive lock on ``folder`` while writing into it.

    Two runs writing into the same folder would silently mix their outputs (the last
    writer wins file by file). The lock is an ``flock`` on ``folder/.morphvq.lock``: the
    kernel releases it when the holder exits, even after ``kill -9``, so a stale lock never
    blocks a later run.

    Raises
    ------
    ConfigError
        Another process holds the lock (its pid is named).
    """
    import fcntl

    from .errors import ConfigError

    path = Path(folder) / ".morphvq.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    handle = open(path, "a+")
    try:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            raise ConfigError(
                f"{folder}: the {what} is in use by {holder}; wait for it to finish or "
                "choose another folder"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"morphvq pid {os.getpid()}\n")
        handle.flush()
        yield path
    finally:
        handle.close()
