"""Checkpoint files: the validating reader (writing: :func:`atnet_rl.files.torch_save`).

A checkpoint is a plain dict written with :func:`torch.save`: ``{"architecture": str, "config":
dict, "state_dict": dict[str, Tensor]}`` plus whatever the trainer adds (optimizer state, step).
It holds only tensors and JSON-able values, so :func:`load_weights` reads it with
``torch.load(weights_only=True)``: a file that holds other objects is refused, never unpickled
(unpickling can run any code the file names), and so is one that is not a ``torch.save`` file.

Examples:
    >>> import tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "net.pt")
    >>> _ = torch_save({"architecture": "TCN", "config": {}, "state_dict": {}}, path)
    >>> read_checkpoint(path)["architecture"]
    'TCN'
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from atnet_rl.config import InputError, MissingFileError
from atnet_rl.files import torch_save

REQUIRED_KEYS = ("architecture", "config", "state_dict")


class CheckpointError(InputError):
    """A file that is not a checkpoint this package reads (random bytes, a truncated save, other
    objects than tensors and plain values, other keys); the message names the file."""


def load_weights(path: str | os.PathLike, what: str = "checkpoint") -> Any:
    """``torch.load(path, weights_only=True)`` onto the CPU: tensors and plain values only.

    Raises:
        MissingFileError: ``path`` does not exist.
        CheckpointError: the file is not such a ``torch.save`` file (``what`` names it in the
            message; torch's own advice, to load with ``weights_only=False``, would run any code
            the file holds).
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"no {what} file at {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    # Not a narrower list: on arbitrary bytes torch's restricted unpickler fails with whatever
    # its opcode handlers meet (IndexError on an empty stack, KeyError on a missing memo entry,
    # UnicodeDecodeError, ...), and none of it ran the file's code.
    except Exception as err:
        if isinstance(err, MemoryError):
            raise
        raise CheckpointError(
            f"{path} is not a readable {what}: not a torch.save file of tensors and plain values "
            f"({type(err).__name__}); it was not unpickled, since that could run code it holds"
        ) from None


# The one atomic writer is atnet_rl.files.torch_save; this name stays while callers move over.
write_atomic = torch_save


def read_checkpoint(source: str | os.PathLike | Mapping[str, Any]) -> dict[str, Any]:
    """Load a checkpoint dict (``weights_only=True``, onto the CPU) and check its keys.

    Args:
        source: a checkpoint file, or a checkpoint dict already loaded (returned as a dict).

    Raises:
        MissingFileError: the file does not exist (a :class:`FileNotFoundError`).
        CheckpointError: the file is not a readable checkpoint, or not a dict holding
            ``architecture``, ``config`` and ``state_dict`` (a :class:`ValueError`).
    """
    if isinstance(source, Mapping):
        checkpoint, name = dict(source), "checkpoint dict"
    else:
        checkpoint, name = load_weights(source), str(source)
    if not isinstance(checkpoint, Mapping):
        raise CheckpointError(f"{name}: expected a checkpoint dict, got "
                              f"{type(checkpoint).__name__}")
    missing = [key for key in REQUIRED_KEYS if key not in checkpoint]
    if missing:
        raise CheckpointError(
            f"{name}: expected keys {list(REQUIRED_KEYS)}, missing {missing} "
            f"(found {sorted(checkpoint)})"
        )
    return dict(checkpoint)
