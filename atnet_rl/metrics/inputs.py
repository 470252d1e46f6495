"""Checks on the metrics' inputs: embeddings ``[T, D]`` and lists of multi-view sequences."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor


def _checked_embedding(x: object, where: str, dim: int | None, min_frames: int) -> Tensor:
    if not isinstance(x, Tensor):
        raise ValueError(f"{where}: expected a torch.Tensor [T, D], got {type(x).__name__}")
    if x.ndim != 2:
        raise ValueError(f"{where}: expected a 2-D tensor [T, D], got shape {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{where}: expected a floating-point tensor, got {x.dtype}")
    if x.shape[0] < min_frames:
        raise ValueError(f"{where}: expected at least {min_frames} frames, got {x.shape[0]} "
                         f"(shape {tuple(x.shape)})")
    if dim is not None and x.shape[1] != dim:
        raise ValueError(f"{where}: expected embedding width D={dim} like the first tensor, got "
                         f"shape {tuple(x.shape)}")
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{where}: holds NaN or inf values")
    x = x.detach()
    return x if x.dtype == torch.float64 else x.float()


def _checked_sequences(sequences: object) -> list[Tensor]:
    """Validate ``list[list[Tensor [T_v, D]]]``; return one [V, T, D] stack per sequence."""
    if not isinstance(sequences, Sequence) or isinstance(sequences, str) or not sequences:
        raise ValueError(f"expected a non-empty list of sequences (each a list of per-view "
                         f"[T_v, D] tensors), got {_describe(sequences)}")
    dim = None
    stacks = []
    for s, views in enumerate(sequences):
        if not isinstance(views, Sequence) or isinstance(views, str):
            raise ValueError(f"sequence {s}: expected a list of per-view [T_v, D] tensors, got "
                             f"{_describe(views)}")
        if len(views) < 2:
            raise ValueError(f"sequence {s}: expected at least 2 views, got {len(views)}")
        checked = []
        for v, view in enumerate(views):
            checked.append(_checked_embedding(view, f"sequence {s} view {v}", dim, 2))
            dim = checked[-1].shape[1]
        length = min(view.shape[0] for view in checked)
        stacks.append(torch.stack([view[:length] for view in checked]))
    return stacks


def _describe(x: object) -> str:
    if isinstance(x, Tensor):
        return f"a tensor of shape {tuple(x.shape)}"
    if isinstance(x, Sequence) and not isinstance(x, str):
        return f"an empty {type(x).__name__}" if not x else f"a {type(x).__name__} of {len(x)}"
    return type(x).__name__
