"""Checkpoint files: one atomic writer and one validating reader.

A checkpoint is a plain dict written with :func:`torch.save`: ``{"architecture": str, "config":
dict, "state_dict": dict[str, Tensor]}`` plus whatever the trainer adds (optimizer state, step).
It holds only tensors and JSON-able values, so :func:`torch.load` reads it with
``weights_only=True``.

Examples:
    >>> import tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "net.pt")
    >>> write_atomic({"architecture": "TCN", "config": {}, "state_dict": {}}, path)
    >>> read_checkpoint(path)["architecture"]
    'TCN'
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

REQUIRED_KEYS = ("architecture", "config", "state_dict")


def write_atomic(obj: Any, path: str | os.PathLike) -> None:
    """Write ``obj`` with :func:`torch.save` to ``path`` through a temp file and a rename.

    A reader never sees a half-written file: the data goes to a temp file in the same folder,
    which :func:`os.replace` then moves over ``path`` in one step. Missing parent folders are made.

    Args:
        obj: anything :func:`torch.save` accepts (keep it to tensors and plain Python values so that
            ``weights_only=True`` can read it back).
        path: destination file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save(obj, handle)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def read_checkpoint(source: str | os.PathLike | Mapping[str, Any]) -> dict[str, Any]:
    """Load a checkpoint dict (``weights_only=True``, onto the CPU) and check its keys.

    Args:
        source: a checkpoint file, or a checkpoint dict already loaded (returned as a dict).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not a dict holding ``architecture``, ``config`` and ``state_dict``.
    """
    if isinstance(source, Mapping):
        checkpoint, name = dict(source), "checkpoint dict"
    else:
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"no checkpoint file at {path}")
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
        name = str(path)
    if not isinstance(checkpoint, Mapping):
        raise ValueError(f"{name}: expected a checkpoint dict, got {type(checkpoint).__name__}")
    missing = [key for key in REQUIRED_KEYS if key not in checkpoint]
    if missing:
        raise ValueError(
            f"{name}: expected keys {list(REQUIRED_KEYS)}, missing {missing} "
            f"(found {sorted(checkpoint)})"
        )
    return dict(checkpoint)
