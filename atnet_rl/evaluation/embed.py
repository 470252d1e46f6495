"""Embedding whole videos with a net in eval mode (no dropout, batch-norm running statistics),
without augmentation, in batches; nothing here trains."""

from __future__ import annotations

import torch

from atnet_rl.data import MultiViewVideos, frames_to_tensor
from atnet_rl.nets import EmbeddingNet, check_image_size


@torch.no_grad()
def embed_frames(
    net: EmbeddingNet,
    frames: torch.Tensor,
    batch_size: int = 128,
    device: str | torch.device = "cpu",
) -> torch.Tensor:
    """Embed uint8 frames [T, H, W, 3] in batches with ``net`` as it is -> float [T, D] on the CPU.

    The caller puts ``net`` in eval mode (:func:`embed_dataset` does).
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    out = [
        net(frames_to_tensor(frames[i : i + batch_size]).to(device)).float().cpu()
        for i in range(0, len(frames), batch_size)
    ]
    return torch.cat(out)


def embed_dataset(
    net: EmbeddingNet,
    dataset: MultiViewVideos,
    batch_size: int = 128,
    device: str | torch.device = "cpu",
    frame_stride: int = 1,
    max_sequences: int = 0,
) -> list[list[torch.Tensor]]:
    """Embeddings of every view of every sequence: ``out[i][v]`` is [T_i / frame_stride, D].

    Args:
        net: the embedding net; evaluated in eval mode, its previous mode restored after.
        dataset: the split to embed (its ``image_size`` must be the net's).
        batch_size: images per forward pass.
        device: where the net runs.
        frame_stride: embed every ``frame_stride``-th frame only (faster validation; 1 = all).
        max_sequences: embed only the first ``max_sequences`` sequences (0 = all).
    """
    check_image_size(net.image_size, dataset.image_size,
                     f"split {dataset.split!r} of {dataset.root}", "the dataset's image_size")
    if frame_stride < 1:
        raise ValueError(f"frame_stride must be >= 1, got {frame_stride}")
    count = len(dataset) if max_sequences <= 0 else min(max_sequences, len(dataset))
    was_training = net.training
    net.eval()
    try:
        return [
            [embed_frames(net, view[::frame_stride], batch_size, device) for view in
             dataset.views(i)]
            for i in range(count)
        ]
    finally:
        net.train(was_training)


