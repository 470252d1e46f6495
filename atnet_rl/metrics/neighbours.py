"""Exact nearest neighbours by squared Euclidean distance, the search all the metrics share.

Squared distances come from one matrix product per chunk (fast), and any row whose best two
candidates lie within the product's rounding bound is settled again with exact elementwise
differences, ties going to the lowest index, as the reference's stable sort and ``torch.argmin``
do. Results therefore do not depend on the chunk size or the BLAS, nor on the float32 matmul
precision in force (``torch.set_float32_matmul_precision``, TF32 on CUDA, the per-backend
``fp32_precision``): a setting that may round the product's inputs to TF32 or bfloat16 would make
the bound useless (bfloat16 alone moves a distance by about 1% of ``(|q| + |c|)²``), so under such
a setting the product is taken in float64, which none of them touches (see
:func:`matmul_input_rounding`).

The chunk size is ``atnet_rl.metrics._BLOCK``, read from the package when a search runs.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from atnet_rl import metrics

# Candidates per group for the two-stage minimum (see _nearest_index).
_GROUP = 32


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
    groups = math.ceil(num_candidates / _GROUP)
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
    queries_per_block = max(1, metrics._BLOCK // weights.shape[0])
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
    step = max(1, metrics._BLOCK // candidates.shape[1])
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
