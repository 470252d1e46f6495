"""Kendall's tau of nearest-neighbour matches, XIRL's metric."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from atnet_rl import metrics
from atnet_rl.metrics.inputs import _checked_embedding, _checked_sequences
from atnet_rl.metrics.neighbours import _nearest_index


def _kendall_tau_b(matched: Tensor) -> float:
    """Kendall's tau-b between ``arange(n)`` and ``matched`` (NaN if ``matched`` is constant)."""
    n = matched.numel()
    pairs = n * (n - 1) // 2
    counts = torch.bincount(matched)
    tied = int((counts * (counts - 1)).sum()) // 2
    if pairs == tied:
        return math.nan
    # Concordant pairs: i < j with matched[j] > matched[i]; every untied pair is one or the other.
    concordant = 0
    rows_per_block = max(1, metrics._BLOCK // n)
    for start in range(0, n, rows_per_block):
        rises = matched[None, :] > matched[start:start + rows_per_block, None]
        concordant += int(torch.triu(rises, diagonal=start + 1).sum())
    discordant = pairs - tied - concordant
    # arange has no ties, so tau-b = (C - D) / sqrt(n0 (n0 - ties in matched)).
    return (concordant - discordant) / math.sqrt(pairs * (pairs - tied))


def kendall_tau(sequences: Sequence[Tensor] | Sequence[Sequence[Tensor]], stride: int = 1) -> float:
    """Kendall's tau of nearest-neighbour matches, XIRL's metric (1 = perfectly in order).

    For a pair (query, candidate) each query frame is matched to its nearest candidate frame
    (squared Euclidean distance, exact ties to the lowest index) and Kendall's tau-b (scipy's
    default, which XIRL calls) is taken between the query frame indices and the matched indices.
    Two input forms:

    - a list of single-view sequences ``[T_i, D]`` (XIRL): every ordered pair ``(i, j)``,
      ``i != j``; lengths may differ;
    - a list of multi-view sequences (as :func:`alignment_error`): within each sequence, views
      trimmed to equal length, every view pair ``i < j`` with view ``i`` as the query.

    Frames are subsampled by ``stride`` first. As in XIRL, pairs whose matches are all one frame
    (tau undefined) are left out of the mean, and the result is 0.0 if no pair is left.

    Args:
        sequences: ``list[Tensor [T, D]]`` or ``list[list[Tensor [T_v, D]]]``.
        stride: keep every ``stride``-th frame (XIRL's ``stride``); >= 1.

    Returns:
        The mean tau over pairs, a Python float in [-1, 1].

    Examples:
        >>> a = torch.randn(30, 8)
        >>> kendall_tau([a, a.clone()])
        1.0
    """
    if not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride: expected an integer >= 1, got {stride!r}")
    if isinstance(sequences, Sequence) and sequences and isinstance(sequences[0], Tensor):
        if len(sequences) < 2:
            raise ValueError("expected at least 2 single-view sequences to pair, got 1")
        dim = None
        videos = []
        for s, video in enumerate(sequences):
            videos.append(_checked_embedding(video, f"sequence {s}", dim, 2)[::stride])
            dim = videos[-1].shape[1]
            if videos[-1].shape[0] < 2:
                raise ValueError(f"sequence {s}: expected at least 2 frames after stride={stride}, "
                                 f"got {videos[-1].shape[0]}")
        pairs = [(q, c) for i, q in enumerate(videos) for j, c in enumerate(videos) if i != j]
    else:
        pairs = []
        for s, views in enumerate(_checked_sequences(sequences)):
            views = views[:, ::stride]
            if views.shape[1] < 2:
                raise ValueError(f"sequence {s}: expected at least 2 frames after stride={stride}, "
                                 f"got {views.shape[1]}")
            pairs += [(views[i], views[j]) for i in range(len(views))
                      for j in range(i + 1, len(views))]
    taus = [_kendall_tau_b(_nearest_index(query, candidate)) for query, candidate in pairs]
    defined = [tau for tau in taus if not math.isnan(tau)]
    return sum(defined) / len(defined) if defined else 0.0
