"""Rebuild whichever embedding net a checkpoint holds."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

from atnet_rl.nets.atnet import ATNet
from atnet_rl.nets.base import EmbeddingNet
from atnet_rl.nets.checkpoint import read_checkpoint
from atnet_rl.nets.tcn import TCN

ARCHITECTURES: dict[str, type[EmbeddingNet]] = {"ATNet": ATNet, "TCN": TCN}


def load_embedding_net(source: str | os.PathLike | Mapping[str, Any]) -> EmbeddingNet:
    """The :class:`ATNet` or :class:`TCN` saved in ``source`` (a file or a loaded checkpoint dict).

    Dispatches on ``checkpoint["architecture"]``; other keys besides ``config`` and
    ``state_dict`` (optimizer, step, ...) are ignored.

    Raises:
        ValueError: unknown architecture, or a config/state dict that does not fit it.

    Examples:
        >>> import os, tempfile
        >>> path = os.path.join(tempfile.mkdtemp(), "tcn.pt")
        >>> TCN(backbone="small", image_size=64).save(path)
        >>> type(load_embedding_net(path)).__name__
        'TCN'
    """
    checkpoint = read_checkpoint(source)
    architecture = checkpoint["architecture"]
    if architecture not in ARCHITECTURES:
        where = source if not isinstance(source, Mapping) else "checkpoint dict"
        raise ValueError(
            f"{where}: unknown architecture {architecture!r}; expected one of {list(ARCHITECTURES)}"
        )
    return ARCHITECTURES[architecture].from_checkpoint(checkpoint)
