"""Evaluating embedding nets the way the paper's tables do, and comparing trained runs.

- :mod:`~atnet_rl.evaluation.embed`: every frame of every view through a net in eval mode.
- :mod:`~atnet_rl.evaluation.checkpoints`: one table row per checkpoint (alignment error on seen
  and unseen cameras, classification error per attribute, Kendall's tau, parameters, iterations)
  and :func:`evaluate_checkpoints` for several, with tables and figures.
- :mod:`~atnet_rl.evaluation.figures`: attention maps (Fig. 4) and nearest-neighbour strips.
- :mod:`~atnet_rl.evaluation.tables`: the rows as markdown (the paper's Tables I-III) and JSON.
- :mod:`~atnet_rl.evaluation.compare`: trained runs side by side (iterations to reach the
  reference's best validation error).

Examples:
    >>> rows = evaluate_checkpoints(["runs/train_embedding/atnet/best.pt"], "runs/datasets/pour",
    ...                             "runs/evaluate_embedding/default")  # doctest: +SKIP
    >>> rows[0]["alignment_error_seen"]  # doctest: +SKIP
    0.043
"""

from atnet_rl.evaluation.checkpoints import (
    DEFAULT_EXCLUDED_ATTRIBUTES,
    PHASE_FIGURE,
    evaluate_checkpoint,
    evaluate_checkpoints,
    evaluation_options,
    pooled_labels,
    scored_attributes,
)
from atnet_rl.evaluation.compare import (
    ComparisonResult,
    compare_runs,
    iterations_to_reach,
)
from atnet_rl.evaluation.embed import embed_dataset, embed_frames
from atnet_rl.evaluation.figures import alignment_strip, attention_figure, nearest_frames
from atnet_rl.evaluation.tables import (
    TABLE_FILE,
    comparison_markdown,
    markdown_table,
    percent,
    write_tables,
)

__all__ = [
    "DEFAULT_EXCLUDED_ATTRIBUTES", "PHASE_FIGURE", "TABLE_FILE", "ComparisonResult",
    "alignment_strip", "attention_figure", "compare_runs", "comparison_markdown", "embed_dataset",
    "embed_frames", "evaluate_checkpoint", "evaluate_checkpoints", "evaluation_options",
    "iterations_to_reach", "markdown_table", "nearest_frames", "percent", "pooled_labels",
    "scored_attributes", "write_tables",
]  # fmt: skip
