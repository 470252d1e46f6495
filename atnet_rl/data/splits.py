"""Opening one split of a multi-view dataset, with the errors a recipe user can act on."""

from __future__ import annotations

import os
from typing import Any

from atnet_rl.data.videos import MultiViewVideos


def open_split(
    root: str | os.PathLike,
    split: str,
    image_size: int,
    setting: str | None = None,
    **kwargs: Any,
) -> MultiViewVideos:
    """``MultiViewVideos(root, split, image_size, **kwargs)``, refusing a missing or empty split.

    Args:
        root: the dataset root.
        split: the split folder's name.
        image_size: frames are resized to this many px.
        setting: the config key that names the split (``"data.val_split"``), for the message.
        **kwargs: more :class:`MultiViewVideos` arguments (``max_length_diff``, ``cache_bytes``).

    Raises:
        ValueError: the split does not exist or holds no sequences.
    """
    named = f"split '{split}'" + (f" ({setting})" if setting else "")
    try:
        dataset = MultiViewVideos(root, split=split, image_size=image_size, **kwargs)
    except FileNotFoundError as err:
        raise ValueError(
            f"data root {root} has no {named}: {err}; record demos first (envs.make_dataset) or "
            "point it at a folder of multi-view videos"
        ) from err
    if len(dataset) == 0:
        raise ValueError(f"the {named} of {root} holds no sequences")
    return dataset
