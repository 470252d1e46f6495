"""A replay buffer on disk as data only: JSON files and raw tensor files (``.memmap``).

:func:`save_buffer` and :func:`load_buffer` wrap TorchRL's ``dumps`` and ``loads``. TorchRL's own
``dumps`` also writes ``prefetch.pkl``, a pickle that its ``loads`` unpickles, and tensordict's
memmap loader unpickles an ``other.pickle`` where one lies: a buffer directory from someone else
could run code. :func:`check_data_dir` refuses any directory that holds other files, links, or
metadata naming a class to import.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer

from atnet_rl.config import InputError, MissingFileError
from atnet_rl.files import fsync_tree

DATA_SUFFIXES = (".json", ".memmap")  # all a buffer dump or a tensordict memmap needs
_PREFETCH_FILE = "prefetch.pkl"  # TorchRL's dumps writes it whatever the prefetching
# the one class a tensordict memmap's meta.json may name (another would be imported by name)
_TENSORDICT_TYPE = str(TensorDict)


class UnsafeDataError(InputError):
    """A directory read as data holds what is not data (a pickle, a link, a class to import) or
    lies outside the directory it must be in; the message names the file."""


def check_data_dir(directory: str | os.PathLike, inside: str | os.PathLike) -> Path:
    """Checks that ``directory`` can be read as data: it lies inside ``inside`` (a run
    directory), and below it are only folders and :data:`DATA_SUFFIXES` files, no link, and
    every ``meta.json`` of a tensordict memmap names the plain TensorDict. Nothing is unpickled
    or imported. Returns the resolved directory.

    Raises:
        UnsafeDataError: otherwise, naming the file.
        MissingFileError: ``directory`` does not exist.
    """
    directory, root = Path(directory), Path(inside).resolve()
    resolved = directory.resolve()
    if not resolved.is_relative_to(root) or resolved == root or directory.is_symlink():
        raise UnsafeDataError(f"{directory} is not a directory inside {root}: a run directory "
                              "names only data of its own")
    if not resolved.is_dir():
        raise MissingFileError(f"{directory} does not exist (or is not a directory)")
    for folder, folders, files in os.walk(resolved):
        for name in (*folders, *files):
            path = Path(folder, name)
            if path.is_symlink():
                raise UnsafeDataError(f"{path} is a link: a data directory holds its own files")
        for name in files:
            path = Path(folder, name)
            if path.suffix not in DATA_SUFFIXES:
                # TorchRL's dumps writes prefetch.pkl (an empty queue for our buffers): runs
                # saved before save_buffer have one, and their owner may delete it
                earlier = (" (a buffer saved by an earlier version writes one: delete it if "
                           "you made this run yourself)" if name == _PREFETCH_FILE else "")
                raise UnsafeDataError(
                    f"{path}: not a data file (only {' and '.join(DATA_SUFFIXES)} files are "
                    "read here; a pickle is never loaded, since unpickling can run any code)"
                    + earlier)
            if name == "meta.json":
                _check_memmap_meta(path)
    return resolved


def _check_memmap_meta(path: Path) -> None:
    try:
        meta = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UnsafeDataError(f"{path}: not JSON ({err})") from None
    kind = meta.get("_type", _TENSORDICT_TYPE) if isinstance(meta, dict) else None
    if kind != _TENSORDICT_TYPE or "_tensorclass_type" in meta:
        raise UnsafeDataError(f"{path} names the class {kind!r}: only plain TensorDict memmaps "
                              "are read (another class would be imported by name)")


def save_buffer(buffer: TensorDictReplayBuffer, directory: str | os.PathLike) -> None:
    """``buffer.dumps(directory)``, as data only (see :func:`check_data_dir`), flushed to disk.

    ``buffer`` must not prefetch (:func:`make_replay_buffer` builds none that does): the pickle
    TorchRL writes then holds an empty queue, and is not kept.
    """
    Path(directory).parent.mkdir(parents=True, exist_ok=True)  # dumps makes only the last one
    buffer.dumps(directory)
    (Path(directory) / _PREFETCH_FILE).unlink()
    fsync_tree(directory)


def load_buffer(buffer: TensorDictReplayBuffer, directory: str | os.PathLike,
                inside: str | os.PathLike) -> None:
    """``buffer.loads(directory)`` once :func:`check_data_dir` (``inside`` a run directory)
    found only data there."""
    buffer.loads(check_data_dir(directory, inside))
