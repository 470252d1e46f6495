"""Evaluation metrics for multi-view embeddings: alignment, classification error, Kendall's tau.

The metrics take embeddings, not models (embed in eval mode first). A *sequence* is a list of
per-view embedding tensors ``[T_v, D]`` of one demonstration; its views are trimmed to the shortest
one. The definitions follow the TCN reference (``research/tcn/alignment.py`` and
``labeled_eval.py``) and XIRL's Kendall's tau evaluator; see each function. All of them match
frames by exact nearest neighbours (:mod:`atnet_rl.metrics.neighbours`), so results do not depend
on the chunk size, the BLAS or the float32 matmul precision in force.

Modules: :mod:`~atnet_rl.metrics.alignment` (alignment error, per pair and by phase),
:mod:`~atnet_rl.metrics.classification`, :mod:`~atnet_rl.metrics.kendall`,
:mod:`~atnet_rl.metrics.neighbours` (the search and its rounding bound),
:mod:`~atnet_rl.metrics.inputs` (input checks).

Examples:
    >>> import torch
    >>> view = torch.randn(50, 32)
    >>> alignment_error([[view, view.clone()]])
    0.0
    >>> kendall_tau([[view, view.flip(0)]])
    -1.0
"""

from atnet_rl.metrics.alignment import alignment_error, alignment_error_by_phase, alignment_errors
from atnet_rl.metrics.classification import classification_error
from atnet_rl.metrics.kendall import kendall_tau
from atnet_rl.metrics.neighbours import _matmul_precision as _matmul_precision  # for the tests
from atnet_rl.metrics.neighbours import _nearest_index as _nearest_index  # for the tests
from atnet_rl.metrics.neighbours import matmul_input_rounding

# Elements of one distance block; keeps peak memory near 16 MiB in float32 whatever the sizes.
# The searches read it from here when they run, so setting it here changes their chunking.
_BLOCK = 1 << 22

__all__ = [
    "alignment_error", "alignment_error_by_phase", "alignment_errors", "classification_error",
    "kendall_tau", "matmul_input_rounding",
]  # fmt: skip
