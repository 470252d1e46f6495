"""Evaluation metrics for multi-view embeddings: alignment, classification error, Kendall's tau.

The metrics take embeddings, not models (embed in eval mode first). A *sequence* is a list of
per-view embedding tensors ``[T_v, D]`` of one demonstration; its views are trimmed to the shortest
one. The definitions follow the TCN reference (``research/tcn/alignment.py`` and
``labeled_eval.py``) and XIRL's Kendall's tau evaluator; see each function.

Nearest neighbours are exact: squared distances come from one matrix product per chunk (fast), and
any row whose best two candidates lie within the product's rounding bound is settled again with
exact elementwise differences, ties going to the lowest index, as the reference's stable sort and
``torch.argmin`` do. Results therefore do not depend on the chunk size or the BLAS, nor on the
float32 matmul precision in force (``torch.set_float32_matmul_precision``, TF32 on CUDA, the
per-backend ``fp32_precision``): a setting that may round the product's inputs to TF32 or
bfloat16 would make the bound useless (bfloat16 alone moves a distance by about 1% of
``(|q| + |c|)²``), so under such a setting the product is taken in float64, which none of them
touches (see :func:`matmul_input_rounding`).

Examples:
    >>> view = torch.randn(50, 32)
    >>> alignment_error([[view, view.clone()]])
    0.0
    >>> kendall_tau([[view, view.flip(0)]])
    -1.0
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence

import torch
from torch import Tensor

# Elements of one distance block; keeps peak memory near 16 MiB in float32 whatever the sizes.
_BLOCK = 1 << 22
# Candidates per group for the two-stage minimum (see _nearest_index).
_GROUP = 32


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


# Relative error a float32 matmul may put on each input under a precision setting (legacy names
# and the per-backend ``fp32_precision`` ones): TF32 keeps 10 explicit mantissa bits, bfloat16 7;
# both allow for truncation, not only rounding to nearest.
_INPUT_ROUNDING = {"highest": 0.0, "ieee": 0.0, "high": 2.0**-10, "tf32": 2.0**-10,
                   "medium": 2.0**-7, "bf16": 2.0**-7}


def matmul_input_rounding(dtype: torch.dtype, precision: str) -> float:
    """Relative error a ``dtype`` matmul may put on its inputs under the precision ``precision``.

    0 means the product rounds only its sums (float64 always; float32 at ``"highest"`` /
    ``"ieee"``), which the nearest-neighbour bound covers. Anything else ("high"/"tf32": about
    1e-3, "medium"/"bf16": about 8e-3) is why :func:`_nearest_index` then multiplies in float64.

    Examples:
        >>> [matmul_input_rounding(torch.float32, p) for p in ("highest", "high", "medium")]
        [0.0, 0.0009765625, 0.0078125]
        >>> matmul_input_rounding(torch.float64, "medium")
        0.0
    """
    if precision not in _INPUT_ROUNDING:
        raise ValueError(f"unknown float32 matmul precision {precision!r}; expected one of "
                         f"{sorted(_INPUT_ROUNDING)}")
    return _INPUT_ROUNDING[precision] if dtype == torch.float32 else 0.0


def _matmul_precision(device: torch.device) -> str:
    """The float32 matmul precision in force on ``device``'s backend, coarsest when unsure.

    torch keeps a legacy global setting and per-backend ones (``torch.backends.cuda.matmul``,
    ``torch.backends.mkldnn.matmul``: ``fp32_precision``, ``"none"`` meaning the global one);
    mixing the two APIs makes the global getter raise, and then nothing is assumed exact.
    """
    backend = (torch.backends.cuda.matmul if device.type == "cuda"
               else getattr(torch.backends.mkldnn, "matmul", None))
    specific = getattr(backend, "fp32_precision", "none")
    if specific in _INPUT_ROUNDING and specific not in ("highest", "ieee"):
        return specific
    try:
        if device.type == "cuda" and torch.backends.cuda.matmul.allow_tf32:
            return "tf32"
        legacy = torch.get_float32_matmul_precision()
    except RuntimeError:
        return "medium"
    return specific if specific in _INPUT_ROUNDING else legacy


def _rounding_unit(x: Tensor) -> float:
    """Unit roundoff of the elementwise distances and of a product that rounds only its sums."""
    return torch.finfo(x.dtype).eps / 2


def _nearest_index(queries: Tensor, candidates: Tensor,
                   segments: list[tuple[int, int]] | None = None,
                   tie_rank: Tensor | None = None) -> Tensor:
    """Index into ``candidates`` of each query's nearest row by squared Euclidean distance.

    With ``segments`` (row ranges covering both), queries and candidates are the same rows and a
    query never picks a row of its own segment. Exact ties go to the smallest ``tie_rank``
    (default: the candidate index).
    """
    num_candidates, dim = candidates.shape
    candidate_sq = candidates.pow(2).sum(dim=1)
    # One product gives |c|² - 2c·q, the distance less the query's constant |q|². Candidates on
    # the rows: that layout multiplies and reduces several times faster on CPU than its transpose.
    # Zero rows pad the candidates to whole groups of _GROUP; they are masked out below.
    groups = -(-num_candidates // _GROUP)
    weights = torch.cat([candidates * -2, candidate_sq[:, None]], dim=1)
    weights = torch.cat([weights, weights.new_zeros(groups * _GROUP - num_candidates, dim + 1)])
    # Worst-case gap between that product and the elementwise sum, both in this dtype (γ_D
    # bounds on both, with room to spare): the exact nearest row is within it of the minimum.
    # A precision setting that rounds the inputs (TF32, bfloat16) voids it, so the product is
    # then taken in float64, whose error is far inside the same bound.
    unit = _rounding_unit(queries)
    product_dtype = queries.dtype
    if matmul_input_rounding(queries.dtype, _matmul_precision(queries.device)) > 0:
        product_dtype = torch.float64
        weights = weights.to(product_dtype)
    reach = candidate_sq.max().sqrt()
    queries_per_block = max(1, _BLOCK // weights.shape[0])
    result = torch.empty(queries.shape[0], dtype=torch.long, device=queries.device)
    blocks = [(start, min(start + queries_per_block, end), own)
              for own, (begin, end) in zip(segments or [None], segments or [(0, len(queries))],
                                           strict=True)
              for start in range(begin, end, queries_per_block)]
    for start, stop, own in blocks:
        block = queries[start:stop]
        augmented = torch.cat([block, block.new_ones(block.shape[0], 1)], dim=1)
        approx = weights @ augmented.to(product_dtype).T
        approx[num_candidates:] = float("inf")
        if own is not None:
            approx[own[0]:own[1]] = float("inf")
        threshold = 8 * (dim + 3) * unit * (block.pow(2).sum(dim=1).sqrt() + reach).pow(2)
        threshold = threshold.to(product_dtype)
        # Two passes over the block (product, group minima); only the groups whose minimum comes
        # within the threshold of the best are looked into row by row.
        group_min = approx.view(groups, _GROUP, -1).amin(dim=1)
        threshold += group_min.amin(dim=0)
        group, query = (group_min <= threshold).nonzero(as_tuple=True)
        members = group[:, None] * _GROUP + torch.arange(_GROUP, device=queries.device)
        pair, offset = (approx[members, query[:, None]] <= threshold[query, None]).nonzero(
            as_tuple=True)
        near, query = members[pair, offset], query[pair]
        alone = torch.bincount(query, minlength=block.shape[0])[query] == 1
        chosen = torch.empty(block.shape[0], dtype=torch.long, device=queries.device)
        chosen[query[alone]] = near[alone]
        if not bool(alone.all()):
            rows, cols = query[~alone], near[~alone]
            chosen[rows] = _settle_exactly(block, candidates, rows, cols, tie_rank)[rows]
        result[start:stop] = chosen
    return result


def _settle_exactly(queries: Tensor, candidates: Tensor, rows: Tensor, cols: Tensor,
                    tie_rank: Tensor | None) -> Tensor:
    """Per query row, the exact nearest of its candidate pairs ``(rows, cols)``; lowest rank wins.

    Only the entries of rows that appear in ``rows`` are meaningful.
    """
    step = max(1, _BLOCK // candidates.shape[1])
    exact = torch.cat([
        (queries[rows[s:s + step]] - candidates[cols[s:s + step]]).pow(2).sum(dim=1)
        for s in range(0, rows.numel(), step)
    ])
    num_rows = queries.shape[0]
    row_min = exact.new_full((num_rows,), float("inf")).scatter_reduce(0, rows, exact, "amin")
    at_min = exact == row_min[rows]
    rank = cols if tie_rank is None else tie_rank[cols]
    best_rank = rank.new_full((num_rows,), torch.iinfo(rank.dtype).max)
    best_rank = best_rank.scatter_reduce(0, rows[at_min], rank[at_min], "amin")
    winner = at_min & (rank == best_rank[rows])
    chosen = torch.zeros(num_rows, dtype=torch.long, device=queries.device)
    chosen[rows[winner]] = cols[winner]
    return chosen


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
    rows_per_block = max(1, _BLOCK // n)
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
