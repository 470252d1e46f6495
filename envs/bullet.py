"""pybullet without its native chatter.

pybullet's C code prints ``pybullet build time: ...`` to stderr when imported and ``argv[0]=`` to
stdout on every connect: one line per env, per collector worker, per recorded demo. Both are
written below Python's ``sys`` streams, so they are silenced at the file-descriptor level around
exactly those two calls (the GUI's connect is left alone: its messages can explain a failure).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator

try:
    _LIBC: ctypes.CDLL | None = ctypes.CDLL(None)
except OSError:  # no process-wide C library handle (Windows): the chatter stays
    _LIBC = None


@contextlib.contextmanager
def _silenced(fd: int) -> Iterator[None]:
    if _LIBC is None:
        yield
        return
    (sys.stdout if fd == 1 else sys.stderr).flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        _LIBC.fflush(None)  # C stdio buffers what it printed; it must reach /dev/null, not fd
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


with _silenced(2):
    import pybullet

from pybullet_utils.bullet_client import BulletClient  # noqa: E402


def connect(gui: bool = False) -> BulletClient:
    """A new pybullet physics server: the GUI window if ``gui``, else headless (DIRECT)."""
    if gui:
        return BulletClient(connection_mode=pybullet.GUI)
    with _silenced(1):
        return BulletClient(connection_mode=pybullet.DIRECT)
