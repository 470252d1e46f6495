"""Atomic file writing: a reader never sees a half-written file.

Every writer here puts the data into a temp file in the destination's folder and then moves it
over the destination with :func:`os.replace`, which is one step on POSIX and Windows when both
names are on the same file system (hence the temp file beside the destination, not in ``/tmp``).
A writer that fails or is killed leaves the old file as it was; the temp file is removed on an
exception, and one a kill left behind by :func:`remove_temp_files` (the next start of the run).
The temp file is flushed to the disk (``fsync``) before the rename and the folder after it, so
that after a power cut the destination is the old file or the whole new one. Missing parent
folders are made. The file is created with the mode the user's umask gives (``mkstemp`` alone
gives 0600, unreadable to the group of a shared run directory). The temp file keeps the
destination's extension (``.report.x1y2.tmp.png``), so writers that pick a format from the name
(matplotlib, OpenCV) work on it.

Examples:
    >>> import os, tempfile
    >>> folder = tempfile.mkdtemp()
    >>> path = write_json(os.path.join(folder, "out", "eval.json"), {"success": 0.5})
    >>> path.read_text()
    '{\\n  "success": 0.5\\n}\\n'
    >>> with atomic_open(os.path.join(folder, "log.csv"), newline="") as f:
    ...     _ = f.write("step,loss\\n")
    >>> sorted(os.listdir(folder))  # no temp file is left behind
    ['log.csv', 'out']
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import torch

__all__ = [
    "atomic_open", "atomic_path", "fsync_path", "fsync_tree", "remove_temp_files", "torch_save",
    "write_bytes", "write_json", "write_text",
]  # fmt: skip

TEMP_MARK = ".tmp"  # in every temp file's name: .<stem>.<random>.tmp<suffix>
# Read once, at import: os.umask both reads and sets it, and a thread creating a file between the
# two calls would get mode 0666.
_UMASK = os.umask(0o022)
os.umask(_UMASK)
FILE_MODE = 0o666 & ~_UMASK  # what open() would give a new file


def fsync_path(path: str | os.PathLike) -> None:
    """Flushes a file's bytes, or a folder's entries (a rename or a new file in it), to the disk."""
    if os.name == "nt" and os.path.isdir(path):
        return  # Windows opens no folder for fsync (and its renames need none)
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root: str | os.PathLike) -> None:
    """Flushes every file and folder under ``root`` (and ``root``) to the disk: a directory of
    data (a replay buffer's dump) that a rename is about to publish."""
    for folder, _, files in os.walk(root):
        for name in files:
            fsync_path(os.path.join(folder, name))
        fsync_path(folder)


def remove_temp_files(folder: str | os.PathLike) -> list[Path]:
    """Removes the temp files that writers of this module killed mid-write left in ``folder``
    (not below it); returns them. Call it only where no writer is at work (a run's start)."""
    left = [p for p in Path(folder).glob(f".*{TEMP_MARK}*") if p.is_file()]
    for path in left:
        path.unlink(missing_ok=True)
    return left


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp file name beside ``path``; when the block ends without an error, the temp
    file replaces ``path``. For writers that take a file name (``savefig``, ``cv2.VideoWriter``).

    The temp file exists (empty) when the block starts. On an exception it is removed and
    ``path`` is left as it was. The new file is on the disk when the block returns (file and
    folder flushed).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.",
                                suffix=f"{TEMP_MARK}{path.suffix}")
    os.fchmod(fd, FILE_MODE)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        fsync_path(tmp)  # by name: the writer may have closed it, or written it by name
        os.replace(tmp, path)
        fsync_path(path.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """``open(path, mode, **kwargs)`` on a temp file that replaces ``path`` when the block ends.

    ``mode`` is ``"w"`` or ``"wb"`` (appending to a file that is replaced makes no sense).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes a whole file: mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as handle:
        yield handle


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path`` as a :class:`Path`."""
    with atomic_open(path, "w", encoding="utf-8") as handle:
        handle.write(text)
    return Path(path)


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path`` as a :class:`Path`."""
    with atomic_open(path, "wb") as handle:
        handle.write(data)
    return Path(path)


def write_json(
    path: str | os.PathLike,
    obj: Any,
    indent: int = 2,
    default: Callable[[Any], Any] | None = None,
) -> Path:
    """Write ``json.dumps(obj, indent=indent, default=default)`` and a newline atomically."""
    return write_text(path, json.dumps(obj, indent=indent, default=default) + "\n")


def torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """:func:`torch.save` ``obj`` to ``path`` atomically (checkpoints).

    Keep ``obj`` to tensors and plain Python values so that ``torch.load(weights_only=True)``
    reads it back.
    """
    with atomic_open(path, "wb") as handle:
        torch.save(obj, handle)
    return Path(path)


def file_digest(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes, in hex: whether two runs used the same file, not its name."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
