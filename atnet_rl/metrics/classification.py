"""Labelled classification error of the TCN paper: 1-NN recall among other sequences' frames."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from atnet_rl.metrics.inputs import _checked_embedding, _describe
from atnet_rl.metrics.neighbours import _nearest_index


def _sequence_index(sequence_ids: object, n: int) -> Tensor:
    if isinstance(sequence_ids, Tensor):
        if sequence_ids.ndim != 1 or sequence_ids.shape[0] != n:
            raise ValueError(f"sequence_ids: expected shape [{n}] (one id per embedding), got "
                             f"{tuple(sequence_ids.shape)}")
        if sequence_ids.is_floating_point() or sequence_ids.is_complex():
            raise ValueError(f"sequence_ids: expected an integer tensor, got {sequence_ids.dtype}")
        return sequence_ids.long()
    if isinstance(sequence_ids, Sequence) and not isinstance(sequence_ids, str):
        if len(sequence_ids) != n:
            raise ValueError(f"sequence_ids: expected {n} ids (one per embedding), got "
                             f"{len(sequence_ids)}")
        codes: dict[object, int] = {}
        return torch.tensor([codes.setdefault(name, len(codes)) for name in sequence_ids],
                            dtype=torch.long)
    raise ValueError(f"sequence_ids: expected an integer tensor [{n}] or a list of {n} sequence "
                     f"names, got {type(sequence_ids).__name__}")


def _nearest_other_sequence(embeddings: Tensor, groups: Tensor) -> Tensor:
    """For each row, the index of its nearest row with a different group (ties: lowest index)."""
    # Sorting by group makes each query's excluded rows one contiguous column block.
    order = torch.argsort(groups, stable=True)
    ordered = embeddings[order]
    _, counts = torch.unique_consecutive(groups[order], return_counts=True)
    if counts.numel() < 2:
        raise ValueError("labelled frames come from a single sequence; the nearest neighbour is "
                         "taken among other sequences, so at least two are needed")
    ends = counts.cumsum(dim=0).tolist()
    segments = list(zip([0, *ends[:-1]], ends, strict=True))
    nearest = torch.empty_like(order)
    nearest[order] = order[_nearest_index(ordered, ordered, segments, tie_rank=order)]
    return nearest


def classification_error(embeddings: Tensor, labels: Mapping[str, Tensor],
                         sequence_ids: Tensor | Sequence[object],
                         drop_empty_classes: bool = False) -> dict[str, float]:
    """Labelled classification error of the TCN paper (1 - class-balanced 1-NN recall).

    Only labelled frames are pooled: for an attribute, frames with a negative label (``-1``:
    unlabelled; the real dataset labels every second frame) are neither queries nor candidates.
    Each pooled frame's single nearest neighbour by squared Euclidean distance is taken among the
    pooled frames of *other* sequences, so all views of one sequence, which share its id, are
    excluded together; exact ties go to the lowest index. Per attribute, recall is the mean over
    the classes present of the fraction of that class's frames whose neighbour has the same label;
    the error is ``1 - recall`` and ``"mean"`` is the mean error over the attributes.

    Args:
        embeddings: float [N, D], the frames of all views of one split.
        labels: attribute name -> integer [N] labels (negative = unlabelled). ``"mean"`` is
            reserved for the result.
        sequence_ids: integer [N] tensor, or a list of N hashable names, naming each frame's
            sequence.
        drop_empty_classes: reproduce the reference code, which leaves classes with no correct
            match out of the mean (compatibility only; it flatters collapsed embeddings). Where it
            would average nothing (the reference's NaN), the recall is taken as 0.

    Returns:
        ``{attribute: error, ..., "mean": mean error}`` as Python floats.

    Examples:
        >>> x = torch.tensor([[0.0], [1.0], [0.1], [1.1]])
        >>> classification_error(x, {"a": torch.tensor([0, 1, 0, 1])}, torch.tensor([0, 0, 1, 1]))
        {'a': 0.0, 'mean': 0.0}
    """
    embeddings = _checked_embedding(embeddings, "embeddings", None, 1)
    n = embeddings.shape[0]
    groups = _sequence_index(sequence_ids, n).to(embeddings.device)
    if not isinstance(labels, Mapping) or not labels:
        raise ValueError(f"labels: expected a non-empty dict of attribute -> integer [{n}] tensor, "
                         f"got {_describe(labels)}")
    if "mean" in labels:
        raise ValueError("labels: the attribute name 'mean' is reserved for the mean error")
    computed: list[tuple[Tensor, Tensor]] = []  # (pooled mask, neighbour), reused across attributes
    errors = {}
    for name, values in labels.items():
        where = f"labels['{name}']"
        if not isinstance(values, Tensor) or values.ndim != 1 or values.shape[0] != n:
            shape = tuple(values.shape) if isinstance(values, Tensor) else type(values).__name__
            raise ValueError(f"{where}: expected an integer tensor of shape [{n}] (one label per "
                             f"embedding), got {shape}")
        if values.is_floating_point() or values.is_complex() or values.dtype == torch.bool:
            raise ValueError(f"{where}: expected an integer dtype, got {values.dtype}")
        values = values.to(embeddings.device)
        pooled = values >= 0
        if not bool(pooled.any()):
            raise ValueError(f"{where}: no labelled frame (all labels negative)")
        neighbour = next((nn for mask, nn in computed if torch.equal(mask, pooled)), None)
        if neighbour is None:
            index = pooled.nonzero().squeeze(1)
            try:
                neighbour = _nearest_other_sequence(embeddings[index], groups[index])
            except ValueError as error:
                raise ValueError(f"{where}: {error}") from None
            computed.append((pooled, neighbour))
        query = values[pooled]
        classes, inverse = torch.unique(query, return_inverse=True)
        hits = (query[neighbour] == query).double()
        matches = torch.bincount(inverse, weights=hits, minlength=classes.numel())
        counts = torch.bincount(inverse, minlength=classes.numel())
        per_class = matches / counts
        if drop_empty_classes:
            per_class = per_class[matches > 0]
        recall = per_class.mean().item() if per_class.numel() else 0.0
        errors[name] = 1.0 - recall
    errors["mean"] = sum(errors.values()) / len(errors)
    return errors
