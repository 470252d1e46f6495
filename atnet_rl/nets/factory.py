"""Building embedding nets: the one architecture table, from a config block or a checkpoint.

Examples:
    >>> net = build_net({"architecture": "TCN", "backbone": "small", "image_size": 32,
    ...                  "levels": [1, 2], "bn_momentum": 0.1})  # ``levels`` is ATNet's: dropped
    >>> type(net).__name__, net.image_size
    ('TCN', 32)
    >>> architecture_class("atnet").__name__  # names match without regard to case
    'ATNet'
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

from atnet_rl.config import InputError
from atnet_rl.nets.atnet import ATNet
from atnet_rl.nets.base import EmbeddingNet
from atnet_rl.nets.checkpoint import read_checkpoint
from atnet_rl.nets.tcn import TCN

# The checkpoint's "architecture" string -> the class (EmbeddingNet.architecture of each).
ARCHITECTURES: dict[str, type[EmbeddingNet]] = {cls.architecture: cls for cls in (ATNet, TCN)}
# Keys of an ``embedding`` config block that only one architecture takes; the other ignores them,
# so one block (base.yaml's) describes both nets and a variant file switches by one key.
ONLY_KEYS = {"ATNet": ("levels", "normalization", "extended", "width"), "TCN": ("bn_momentum",)}


class ImageSizeError(InputError):
    """Images of another size than the embedding net was built for."""


def architecture_class(name: str) -> type[EmbeddingNet]:
    """The class of architecture ``name`` (``"ATNet"``, ``"atnet"``, ``"TCN"``, ``"tcn"``).

    Raises:
        ValueError: an unknown name (the message lists the known ones).
    """
    by_lower = {key.lower(): cls for key, cls in ARCHITECTURES.items()}
    if str(name).lower() not in by_lower:
        raise ValueError(f"unknown architecture {name!r}; expected one of {list(ARCHITECTURES)}")
    return by_lower[str(name).lower()]


def build_net(embedding: Mapping[str, Any]) -> EmbeddingNet:
    """The net an ``embedding`` config block describes (``architecture`` ATNet or TCN).

    Keys meant for the other architecture are left out, and so is every key set to null (the
    constructor's default applies: all of them default to None except TCN's ``bn_momentum``).

    Raises:
        ValueError: an unknown ``architecture``, or arguments the constructor refuses.
    """
    options = {k: v for k, v in dict(embedding).items() if v is not None}
    try:
        cls = architecture_class(options.pop("architecture"))
    except ValueError as err:
        raise ValueError(f"embedding.architecture: {err}") from None
    for other, keys in ONLY_KEYS.items():
        if other != cls.architecture:
            for key in keys:
                options.pop(key, None)
    if "levels" in options:
        options["levels"] = tuple(options["levels"])
    return cls(**options)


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


def check_image_size(net_size: int, image_size: int, source: str, setting: str) -> None:
    """Raise :class:`ImageSizeError` unless ``source``'s images fit a net built for ``net_size``.

    Args:
        net_size: the embedding net's (or transform's) ``image_size``.
        image_size: the size of the images ``source`` gives.
        source: what gives the images, for the message (``"the env camera"``).
        setting: the setting that sizes them, for the message (``"env.image_size"``).

    Examples:
        >>> check_image_size(64, 64, "the env camera", "env.image_size")
        >>> check_image_size(64, 32, "the env camera", "env.image_size")
        Traceback (most recent call last):
        ...
        atnet_rl.nets.factory.ImageSizeError: the embedding net takes 64 px images but the env camera gives 32 px; set env.image_size=64 or use an embedding trained at 32 px
    """  # noqa: E501
    if int(net_size) != int(image_size):
        raise ImageSizeError(
            f"the embedding net takes {int(net_size)} px images but {source} gives "
            f"{int(image_size)} px; set {setting}={int(net_size)} or use an embedding trained at "
            f"{int(image_size)} px"
        )
