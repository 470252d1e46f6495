"""Metric-learning losses for time-contrastive embeddings: N-pairs and semi-hard triplets.

AT-Net and the multi-view TCN baseline train with the multi-class N-pair loss over (anchor,
positive) pairs: the same time step seen from two views, every other pair of the batch a negative.
The semi-hard triplet loss is the TCN option, and the single-view TCN loss mines triplets inside one
video by temporal distance. The definitions follow the TensorFlow code the TCN reference trains
with (``tf.contrib.losses.metric_learning.npairs_loss`` / ``triplet_semihard_loss`` and
``research/tcn/estimators/svtcn_loss.py``); where they differ from it a docstring says so.

The losses check shapes and labels, not finiteness: testing a CUDA tensor for NaN forces a device
sync every step, and a non-finite embedding already gives a non-finite loss the trainer sees.

Examples:
    >>> anchor, positive = torch.randn(8, 32), torch.randn(8, 32)
    >>> npairs_loss(anchor, positive).shape
    torch.Size([])
    >>> triplet_semihard_loss(torch.randn(8, 4), torch.tensor([0, 0, 1, 1, 2, 2, 3, 3])).ndim
    0
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def _check_embeddings(x: Tensor, name: str) -> None:
    if not isinstance(x, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor [N, D], got {type(x).__name__}")
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"{name}: expected a non-empty 2-D tensor [N, D], got shape "
                         f"{tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name}: expected a floating-point tensor, got {x.dtype}")


def _check_labels(labels: Tensor, n: int, name: str) -> Tensor:
    if not isinstance(labels, Tensor):
        raise ValueError(f"{name}: expected an integer torch.Tensor [{n}], got "
                         f"{type(labels).__name__}")
    if labels.ndim != 1 or labels.shape[0] != n:
        raise ValueError(f"{name}: expected shape [{n}] (one label per embedding), got "
                         f"{tuple(labels.shape)}")
    if labels.is_floating_point() or labels.is_complex() or labels.dtype == torch.bool:
        raise ValueError(f"{name}: expected an integer dtype, got {labels.dtype}")
    return labels


def npairs_loss(anchor: Tensor, positive: Tensor, labels: Tensor | None = None,
                reg_lambda: float = 0.002) -> Tensor:
    """Multi-class N-pair loss (Sohn 2016) in the form TCN trains with.

    With ``S = A Pᵀ``, row ``i`` is a classification of anchor ``i`` over the positives; its target
    is uniform over the ``j`` with ``labels[j] == labels[i]`` (the identity when the labels are
    unique or ``None``). The loss is the mean over rows of the cross-entropy of ``softmax(S_i)``
    against that target plus ``(reg_lambda / 4) * (mean_i ||a_i||² + mean_i ||p_i||²)``, exactly as
    ``tf.contrib.losses.metric_learning.npairs_loss``. Only anchor-to-positive rows count (no
    symmetric positive-to-anchor term), and the embeddings are not normalised.

    Args:
        anchor: float [N, D], the anchors (one view).
        positive: float [N, D], the positives; row ``i`` pairs with ``anchor[i]``.
        labels: integer [N] pair labels, or ``None`` for N distinct pairs.
        reg_lambda: weight of the squared-norm regulariser.

    Returns:
        The scalar loss (differentiable).

    Examples:
        >>> a = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
        >>> round(npairs_loss(a, a, reg_lambda=0.0).item(), 4)  # log(1 + e^-1)
        0.3133
    """
    _check_embeddings(anchor, "anchor")
    _check_embeddings(positive, "positive")
    if anchor.shape != positive.shape:
        raise ValueError(f"anchor and positive must have the same shape [N, D], got "
                         f"{tuple(anchor.shape)} and {tuple(positive.shape)}")
    log_prob = (anchor @ positive.T).log_softmax(dim=1)
    if labels is None:
        cross_entropy = -log_prob.diagonal().mean()
    else:
        labels = _check_labels(labels, anchor.shape[0], "labels").to(anchor.device)
        same = (labels[:, None] == labels[None, :]).to(log_prob.dtype)
        target = same / same.sum(dim=1, keepdim=True)
        cross_entropy = -(target * log_prob).sum(dim=1).mean()
    regulariser = anchor.pow(2).sum(dim=1).mean() + positive.pow(2).sum(dim=1).mean()
    return cross_entropy + 0.25 * reg_lambda * regulariser


def view_gap(anchor: Tensor, positive: Tensor, labels: Tensor | None = None) -> Tensor:
    """How far one moment seen from two views lies, relative to other moments:
    ``mean_i ||a_i - p_i||² / mean_{labels differ} ||a_i - p_j||²`` (0: the views coincide;
    about 1: the other view is as far as another moment).

    The N-pair loss ranks the same moment's other view above other moments by inner product,
    and stops pushing once it is ranked first; a reward that compares an agent's frame with an
    expert filmed from another camera pays the Euclidean distance between them, which this term
    (``loss.view_gap`` of the embedding trainer) keeps small.

    Examples:
        >>> a = torch.tensor([[0.0, 0.0], [2.0, 0.0]])
        >>> round(view_gap(a, a + torch.tensor([1.0, 0.0])).item(), 4)  # 1 / mean(9, 1)
        0.2
    """
    differ = torch.ones(len(anchor), len(anchor), dtype=torch.bool, device=anchor.device)
    if labels is None:
        differ.fill_diagonal_(False)
    else:
        labels = _check_labels(labels, anchor.shape[0], "labels").to(anchor.device)
        differ = labels[:, None] != labels[None, :]
    if not differ.any():
        raise ValueError("view_gap needs pairs of at least two labels")
    same = (anchor - positive).pow(2).sum(dim=1).mean()
    other = (anchor[:, None, :] - positive[None, :, :]).pow(2).sum(dim=-1)[differ].mean()
    return same / other


def time_contrastive_loss(model: torch.nn.Module, batch: dict[str, Tensor],
                          reg_lambda: float = 0.002,
                          device: torch.device | str | None = None,
                          view_gap_weight: float = 0.0) -> Tensor:
    """The N-pair loss of one :class:`~atnet_rl.data.TimeContrastiveSampler` batch (``anchor``,
    ``positive``, ``labels``) under ``model``, plus ``view_gap_weight`` times its
    :func:`view_gap`.

    Anchors and positives go through the net as one batch of 2N images: one set of batch-norm
    statistics, as the TCN reference's 32-image batches.
    """
    anchor = batch["anchor"].to(device, non_blocking=True) if device else batch["anchor"]
    positive = batch["positive"].to(device, non_blocking=True) if device else batch["positive"]
    embeddings = model(torch.cat([anchor, positive]))
    n = len(anchor)
    labels = batch["labels"].to(embeddings.device)
    loss = npairs_loss(embeddings[:n], embeddings[n:], labels, reg_lambda)
    if view_gap_weight:
        loss = loss + view_gap_weight * view_gap(embeddings[:n], embeddings[n:], labels)
    return loss


def _semihard_triplet(embeddings: Tensor, positive_mask: Tensor, negative_mask: Tensor,
                      margin: float) -> Tensor:
    """Mean hinge over the positive pairs, each with its semi-hard (else hardest-far) negative.

    For anchor ``i`` and positive ``j`` the negative distance is the smallest ``d[i, k]`` with
    ``negative_mask[i, k]`` and ``d[i, k] > d[i, j]``; if none is farther, the largest negative
    distance of row ``i``. Pairs whose anchor has no negative at all are left out; the callers
    make sure at least one pair remains.
    """
    # Exact differences rather than |a|²+|b|²-2ab: no cancellation, so the strict "farther than the
    # positive" test and the zero diagonal are exact, and the gradient is defined everywhere.
    # Memory is N²·D, small at training batch sizes.
    dist = (embeddings[:, None, :] - embeddings[None, :, :]).pow(2).sum(dim=-1)
    negatives_sorted = dist.masked_fill(~negative_mask, float("inf")).sort(dim=1).values
    num_negatives = negative_mask.sum(dim=1)
    # Index of the first negative strictly farther than each positive, per anchor row.
    first_farther = torch.searchsorted(negatives_sorted, dist.contiguous(), right=True)
    has_semihard = first_farther < num_negatives[:, None]
    farthest = (num_negatives - 1).clamp(min=0)[:, None].expand_as(first_farther)
    chosen = torch.where(has_semihard, first_farther, farthest)
    negative_dist = negatives_sorted.gather(1, chosen)
    valid = positive_mask & (num_negatives > 0)[:, None]
    return (dist - negative_dist + margin).clamp(min=0)[valid].mean()


def triplet_semihard_loss(embeddings: Tensor, labels: Tensor, margin: float = 0.2) -> Tensor:
    """Triplet loss with semi-hard negative mining, as TensorFlow's ``triplet_semihard_loss``.

    The embeddings are L2-normalised here (TCN normalises inside its embedder when it trains with
    triplets; N-pairs wants them raw, so the nets leave that to the loss). With ``d`` the squared
    Euclidean distance, every ordered pair ``(i, j)``, ``i != j``, of equal labels is a positive
    pair; its negative is the closest sample of another label that is strictly farther from ``i``
    than ``j`` is (semi-hard: ``d_an > d_ap``), falling back to the farthest sample of another label
    when none is. The loss is the mean over positive pairs of ``relu(d_ap - d_an + margin)``.
    TensorFlow's docstring speaks of negatives "greater than the positive distance plus the margin"
    but its code (followed here) tests ``d_an > d_ap`` without the margin.

    Args:
        embeddings: float [N, D].
        labels: integer [N]; at least one label must occur twice and at least two labels must occur.
        margin: the hinge margin.

    Returns:
        The scalar loss (differentiable).

    Examples:
        >>> x = torch.tensor([[0.0, 1.0], [0.0, 1.0], [1.0, 0.0], [1.0, 0.0]])
        >>> triplet_semihard_loss(x, torch.tensor([0, 0, 1, 1])).item()  # d_an = 2 > margin
        0.0
    """
    _check_embeddings(embeddings, "embeddings")
    n = embeddings.shape[0]
    labels = _check_labels(labels, n, "labels").to(embeddings.device)
    same = labels[:, None] == labels[None, :]
    eye = torch.eye(n, dtype=torch.bool, device=embeddings.device)
    if bool(same.all()):
        raise ValueError("labels: expected at least two distinct labels (negatives), got one")
    positive_mask = same & ~eye
    if not bool(positive_mask.any()):
        raise ValueError("labels: expected at least one label shared by two samples (a positive "
                         "pair), got all labels distinct")
    return _semihard_triplet(F.normalize(embeddings, dim=1), positive_mask, ~same, margin)


def single_view_tcn_loss(embeddings: Tensor, positive_window: int = 6, negative_window: int = 12,
                         margin: float = 0.2, timesteps: Tensor | None = None) -> Tensor:
    """Single-view TCN loss: triplets inside one video, mined by temporal distance.

    Defined as ``research/tcn/estimators/svtcn_loss.py``: every frame is an anchor; every other
    frame within ``positive_window`` steps (``|t_i - t_j| <= positive_window``) is a positive, so
    all in-window pairs count and no sampling is involved; frames more than ``negative_window``
    steps away (``|t_i - t_k| > negative_window``) are the negatives, mined semi-hard as in
    :func:`triplet_semihard_loss` on L2-normalised embeddings. One deviation: TensorFlow gives an
    anchor with no negative (a middle frame of a short clip) a negative distance of 0, a hinge of
    ``d_ap + margin`` that only pulls positives together; here such anchors are left out.

    Args:
        embeddings: float [T, D], frames of one video.
        positive_window: radius in steps of the positive window, >= 1.
        negative_window: negatives lie strictly beyond this many steps; > ``positive_window``.
        margin: the hinge margin.
        timesteps: integer [T] frame index of each row; ``None`` means rows are frames 0..T-1.

    Returns:
        The scalar loss (differentiable).

    Examples:
        >>> single_view_tcn_loss(torch.randn(40, 8)).ndim
        0
    """
    _check_embeddings(embeddings, "embeddings")
    if not 1 <= positive_window < negative_window:
        raise ValueError(f"expected 1 <= positive_window < negative_window, got positive_window="
                         f"{positive_window}, negative_window={negative_window}")
    n = embeddings.shape[0]
    if timesteps is None:
        timesteps = torch.arange(n, device=embeddings.device)
    else:
        timesteps = _check_labels(timesteps, n, "timesteps").to(embeddings.device)
    gap = (timesteps[:, None] - timesteps[None, :]).abs()
    eye = torch.eye(n, dtype=torch.bool, device=embeddings.device)
    positive_mask = (gap <= positive_window) & ~eye
    negative_mask = gap > negative_window
    if not bool((positive_mask & negative_mask.any(dim=1, keepdim=True)).any()):
        span = int(timesteps.max() - timesteps.min())
        raise ValueError(f"embeddings: no triplet fits {n} frames spanning {span} steps; expected "
                         f"frames more than negative_window={negative_window} steps apart")
    return _semihard_triplet(F.normalize(embeddings, dim=1), positive_mask, negative_mask, margin)
