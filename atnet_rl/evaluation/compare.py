"""Comparing trained embedding runs side by side (AT-Net against TCN, or ablations).

:func:`compare_runs` takes runs that are already trained (the ``TrainResult`` of each, from
:func:`atnet_rl.embedding_trainer.train_embedding`), evaluates each best checkpoint, and writes
the tables and the validation-curve figure;
:func:`atnet_rl.embedding_trainer.compare_embeddings` trains the runs and calls it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch

from atnet_rl import viz
from atnet_rl.evaluation.checkpoints import evaluate_checkpoint, evaluation_options
from atnet_rl.evaluation.tables import comparison_markdown, write_tables


class TrainedRun(Protocol):
    """What :func:`compare_runs` reads of a run
    (:class:`atnet_rl.embedding_trainer.TrainResult` has it)."""

    best_checkpoint: Path
    best_step: int
    best_val_error: float
    history: list[dict[str, Any]]
    step: int
    stopped_early: bool
    train_time_s: float


def iterations_to_reach(history: Sequence[Mapping[str, float]], target: float) -> int | None:
    """The first validated step whose alignment error is <= ``target`` (None: never).

    Examples:
        >>> iterations_to_reach([{"step": 100, "val_alignment_error": 0.3},
        ...                      {"step": 200, "val_alignment_error": 0.1}], 0.2)
        200
    """
    for entry in history:
        if float(entry["val_alignment_error"]) <= target:
            return int(entry["step"])
    return None


@dataclass
class ComparisonResult:
    """What :func:`compare_runs` returns.

    Attributes:
        out_dir: the folder of the tables and figures (one run dir per variant inside).
        rows: one dict per variant: the :func:`~atnet_rl.evaluation.evaluate_checkpoint` row of
            its best checkpoint plus ``iterations_to_reference``, ``best_step``,
            ``best_val_error``, ``train_time_s``, ``iterations_per_second``, ``stopped_early``.
        reference: the variant whose best validation error is the target.
        target: that error.
        markdown: the side-by-side table. ``comparison.md`` holds it followed by the
            paper-layout table, ``comparison.json`` the rows; ``table.md``/``table.json`` are the
            paper-layout table alone.
        figure: ``validation_curves.png``.
    """

    out_dir: Path
    rows: list[dict[str, Any]]
    reference: str
    target: float
    markdown: str
    figure: Path


def compare_runs(
    results: Mapping[str, TrainedRun],
    configs: Mapping[str, Any],
    reference: str,
    out_dir: str | Path,
    device: str | torch.device = "cpu",
) -> ComparisonResult:
    """Evaluate each run's best checkpoint; write the comparison tables and curves.

    Args:
        results: variant name -> its trained run, in table order.
        configs: variant name -> its config (the ``data`` and ``eval`` blocks are read).
        reference: the variant whose best validation error the others must reach.
        out_dir: gets the tables, ``validation_curves.png`` and each variant's figures.
        device: where the nets run.
    """
    out_dir = Path(out_dir)
    target = results[reference].best_val_error
    rows = []
    for variant, result in results.items():
        row = evaluate_checkpoint(
            result.best_checkpoint, configs[variant].data.root, name=variant,
            figures_dir=out_dir, **evaluation_options(configs[variant], device),
        )
        row.update(
            iterations_to_reference=iterations_to_reach(result.history, target),
            best_step=result.best_step, best_val_error=result.best_val_error,
            train_time_s=result.train_time_s, stopped_early=result.stopped_early,
            iterations_per_second=result.step / result.train_time_s if result.train_time_s else 0.0,
        )
        rows.append(row)
    write_tables(rows, out_dir)
    markdown = comparison_markdown(rows, reference, target)
    write_tables(rows, out_dir, stem="comparison", preamble=markdown)
    figure = viz.validation_curve_figure(
        {v: ([h["step"] for h in r.history], [h["val_alignment_error"] for h in r.history])
         for v, r in results.items()},
        out_dir / "validation_curves.png", target=target,
        title=f"validation alignment error ({out_dir.name})",
    )
    return ComparisonResult(out_dir, rows, reference, target, markdown, figure)
