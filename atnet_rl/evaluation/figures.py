"""The evaluation's figures of a net on a split: attention maps (Fig. 4) and alignment strips."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import torch

from atnet_rl import viz
from atnet_rl.data import MultiViewVideos, frames_to_tensor
from atnet_rl.nets import EmbeddingNet


def camera_names(dataset: MultiViewVideos, index: int) -> list[str]:
    """The camera of each view of sequence ``index`` (its meta.json), else ``view <v>``."""
    cameras = dataset.meta(index).get("cameras")
    views = dataset.num_views(index)
    if isinstance(cameras, list) and len(cameras) == views:
        return [str(c) for c in cameras]
    return [f"view {v}" for v in range(views)]


def nearest_frames(query: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
    """Index of each query row's nearest key row (Euclidean; ties to the lowest index)."""
    distances = torch.cdist(query.double(), keys.double())
    return distances.argmin(dim=1)


@torch.no_grad()
def attention_figure(
    net: EmbeddingNet,
    frames: Sequence[tuple[str, torch.Tensor]],
    path: str | os.PathLike,
    title: str | None = None,
) -> Path | None:
    """Fig. 4 for ``net``: ``frames`` is a list of (row label, uint8 [H, W, 3]); None for TCN."""
    images = torch.stack([f for _, f in frames])
    was_training = net.training
    net.eval()
    try:
        _, maps = net(frames_to_tensor(images), return_attention=True)
    finally:
        net.train(was_training)
    if not maps:
        return None
    scale = "per_map" if net.config.get("normalization") == "softmax" else "fixed"
    return viz.attention_overlay_figure(
        images, maps, path, row_labels=[label for label, _ in frames], scale=scale, title=title
    )


def alignment_strip(
    dataset: MultiViewVideos,
    embeddings: list[list[torch.Tensor]],
    path: str | os.PathLike,
    index: int = 0,
    num_frames: int = 8,
    title: str | None = None,
) -> Path:
    """Evenly spaced frames of view 0 of sequence ``index``, and the view-1 frames they match."""
    views = dataset.views(index)
    first, second = embeddings[index][0], embeddings[index][1]
    picks = torch.linspace(0, len(first) - 1, min(num_frames, len(first))).round().long()
    matches = nearest_frames(first[picks], second)
    cameras = camera_names(dataset, index)
    return viz.alignment_strip_figure(
        views[0][picks], views[1][matches], path,
        top_indices=picks.tolist(), bottom_indices=matches.tolist(),
        top_label=cameras[0], bottom_label=f"{cameras[1]} (nearest)", title=title,
    )



def figure_rows(
    seen: MultiViewVideos, unseen: MultiViewVideos | None
) -> list[tuple[str, torch.Tensor]]:
    # Like Fig. 4: one mid-task frame of each view of a seen sequence, then one of an unseen camera.
    rows = []
    cameras = camera_names(seen, 0)
    views = seen.views(0)
    for v, frames in enumerate(views):
        rows.append((f"{cameras[v]} (seen)", frames[len(frames) // 2]))
    if unseen is not None:
        unseen_views = unseen.views(0)
        camera = camera_names(unseen, 0)[-1]
        frames = unseen_views[-1]
        rows.append((f"{camera} (unseen)", frames[len(frames) // 2]))
    return rows


def file_stem(name: str) -> str:
    """``name`` with every character but letters, digits and ``-_.`` replaced by ``_``."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


