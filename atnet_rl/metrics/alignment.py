"""Temporal alignment error of the TCN paper, overall, per view pair and by phase of the task."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import torch
from torch import Tensor

from atnet_rl.metrics.inputs import _checked_sequences
from atnet_rl.metrics.neighbours import _nearest_index


def _pair_offsets(views: Tensor) -> Iterator[Tensor]:
    """``|t - nn(t)|`` for every frame, per view pair ``i < j`` of one ``[V, T, D]`` sequence."""
    num_views, length, _ = views.shape
    frames = torch.arange(length, device=views.device)
    for i in range(num_views):
        for j in range(i + 1, num_views):
            yield (frames - _nearest_index(views[i], views[j])).abs()


def alignment_errors(sequences: Sequence[Sequence[Tensor]]) -> list[Tensor]:
    """Per-sequence, per-view-pair temporal alignment errors (see :func:`alignment_error`).

    Args:
        sequences: a list of sequences, each a list of per-view float [T_v, D] tensors.

    Returns:
        One float64 tensor per sequence holding its view pairs' errors in the order
        (0, 1), (0, 2), ..., (1, 2), ...

    Examples:
        >>> view = torch.randn(10, 4)
        >>> alignment_errors([[view, view, view.flip(0)]])[0].tolist()
        [0.0, 0.5, 0.5]
    """
    result = []
    for views in _checked_sequences(sequences):
        length = views.shape[1]
        errors = [offset.sum().item() / (length * length) for offset in _pair_offsets(views)]
        result.append(torch.tensor(errors, dtype=torch.float64))
    return result


def alignment_error(sequences: Sequence[Sequence[Tensor]]) -> float:
    """Temporal alignment error of the TCN paper, the validation metric AT-Net early-stops on.

    For every sequence (views trimmed to the shortest, length ``T``) and every view pair
    ``i < j``: each frame ``t`` of view ``i`` is matched to its nearest frame ``nn(t)`` of view
    ``j`` by Euclidean distance over the whole of view ``j`` (exact ties to the lowest index); the
    pair's error is ``mean_t |t - nn(t)| / T``. The result is the unweighted mean over all
    (sequence, pair). Identical views give 0, a reversed view ``mean_t |2t - (T-1)| / T`` (about
    1/2), unrelated random embeddings about 1/3.

    Args:
        sequences: a list of sequences, each a list of at least two per-view float [T_v, D]
            tensors of one width D, each with at least two frames, all finite.

    Returns:
        The error as a Python float in [0, 1).

    Examples:
        >>> view = torch.randn(20, 8)
        >>> alignment_error([[view, view], [view, view.flip(0)]])
        0.25
    """
    return torch.cat(alignment_errors(sequences)).mean().item()


def alignment_error_by_phase(sequences: Sequence[Sequence[Tensor]], bins: int = 10) -> Tensor:
    """The temporal alignment error split over the phases of the task: where it loses time.

    Frame ``t`` of a sequence of length ``T`` (views trimmed to the shortest) belongs to phase
    ``floor(bins * t / T)``; phase ``b`` holds the mean of ``|t - nn(t)| / T`` over its frames,
    every sequence and every view pair ``i < j`` (``nn`` as in :func:`alignment_error`). With
    sequences of one length and ``bins`` dividing it, the mean of the phases is the alignment
    error. A phase no frame falls into (``T < bins``) is NaN.

    Args:
        sequences: as for :func:`alignment_error`.
        bins: number of equal phases.

    Returns:
        float64 [bins], fractions of the sequence length.

    Examples:
        >>> line = torch.arange(10.0)[:, None]
        >>> stuck = torch.tensor([0.0, 1, 2, 3, 4, 0, 0, 0, 0, 0])[:, None]
        >>> alignment_error_by_phase([[line, stuck]], bins=2).tolist()
        [0.0, 0.3]
    """
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    sums = torch.zeros(bins, dtype=torch.float64)
    counts = torch.zeros(bins, dtype=torch.float64)
    for views in _checked_sequences(sequences):
        length = views.shape[1]
        phase = torch.arange(length) * bins // length
        for offset in _pair_offsets(views):
            sums += torch.bincount(phase, weights=offset.double().cpu() / length, minlength=bins)
            counts += torch.bincount(phase, minlength=bins).double()
    return sums / counts
