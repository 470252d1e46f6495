"""Checkpoint files: the validating reader (writing: :func:`atnet_rl.files.torch_save`).

A checkpoint is a plain dict written with :func:`torch.save`: ``{"architecture": str, "config":
dict, "state_dict": dict[str, Tensor]}`` plus whatever the trainer adds (optimizer state, step).
It holds only tensors and JSON-able values, so :func:`torch.load` reads it with
``weights_only=True``.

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

from atnet_rl.files import torch_save

REQUIRED_KEYS = ("architecture", "config", "state_dict")


# The one atomic writer is atnet_rl.files.torch_save; this name stays while callers move over.
write_atomic = torch_save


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
