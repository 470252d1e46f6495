"""Result tables in markdown and JSON: the paper's layout (Tables I-III in one)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from atnet_rl.files import write_json, write_text

TABLE_FILE = "table"


def percent(value: float | None) -> str:
    """``0.0786`` -> ``"7.86%"``; None -> ``"n/a"``."""
    return "n/a" if value is None else f"{100 * value:.2f}%"


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The rows as a markdown table in the paper's layout (Tables I-III in one).

    Examples:
        >>> table = markdown_table([{"network": "TCN", "iterations": 100, "parameters": 1000,
        ...     "alignment_error_seen": 0.0786, "alignment_error_unseen": 0.0852,
        ...     "classification_error": None, "kendall_tau_seen": 0.5}])
        >>> table.splitlines()[2]
        '| TCN | 100 | 1k | 7.86% | 8.52% | n/a | 0.500 |'
    """
    header = (
        "| Network | Training iterations | Parameters (trainable) | Alignment error (seen) | "
        "Alignment error (unseen) | Classification error | Kendall's tau (seen) |"
    )
    lines = [header, "|---|---|---|---|---|---|---|"]
    for r in rows:
        iterations = "n/a" if r.get("iterations") is None else str(r["iterations"])
        params = f"{round(r['parameters'] / 1000)}k"
        tau = "n/a" if r.get("kendall_tau_seen") is None else f"{r['kendall_tau_seen']:.3f}"
        lines.append(
            f"| {r['network']} | {iterations} | {params} | "
            f"{percent(r.get('alignment_error_seen'))} | "
            f"{percent(r.get('alignment_error_unseen'))} | "
            f"{percent(r.get('classification_error'))} | {tau} |"
        )
    per_attribute = [r for r in rows if r.get("classification_error_per_attribute")]
    if per_attribute:
        attrs = list(per_attribute[0]["classification_error_per_attribute"])
        lines += ["", "Classification error per attribute:", "",
                  "| Network | " + " | ".join(attrs) + " | mean |",
                  "|---|" + "---|" * (len(attrs) + 1)]
        for r in per_attribute:
            errs = r["classification_error_per_attribute"]
            cells = " | ".join(percent(errs.get(a)) for a in attrs)
            lines.append(f"| {r['network']} | {cells} | {percent(r['classification_error'])} |")
    return "\n".join(lines)


def write_tables(
    rows: Sequence[Mapping[str, Any]], out_dir: str | os.PathLike, stem: str = TABLE_FILE,
    preamble: str = "",
) -> tuple[Path, Path]:
    """Write ``<stem>.md`` (:func:`markdown_table`, after ``preamble``) and ``<stem>.json``."""
    out = Path(out_dir)
    md, js = out / f"{stem}.md", out / f"{stem}.json"
    write_text(md, (preamble + "\n\n" if preamble else "") + markdown_table(rows) + "\n")
    write_json(js, list(rows))
    return md, js




def comparison_markdown(rows: Sequence[Mapping[str, Any]], reference: str, target: float) -> str:
    """The side-by-side table of :func:`~atnet_rl.evaluation.compare_runs`: per network the
    iterations it needed to reach ``reference``'s best validation error ``target``, its best
    validation error, the evaluation errors and the training time.

    Examples:
        >>> row = {"network": "tcn", "iterations_to_reference": None, "best_val_error": 0.2,
        ...        "best_step": 8, "stopped_early": True, "alignment_error_seen": 0.1,
        ...        "alignment_error_unseen": None, "classification_error": 0.25,
        ...        "train_time_s": 12.4, "iterations_per_second": 2.0}
        >>> comparison_markdown([row], "atnet", 0.15).splitlines()[2]
        '| tcn | not reached | 20.00% (8, early stop) | 10.00% | n/a | 25.00% | 12 s | 2.00 |'
    """
    lines = [
        f"| Network | Iterations to reach {reference}'s best val. error ({percent(target)}) | "
        "Best val. error (iteration) | Alignment error seen | Alignment error unseen | "
        "Classification error | Training time | Training it/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        reach = r["iterations_to_reference"]
        lines.append(
            f"| {r['network']} | {'not reached' if reach is None else reach} | "
            f"{percent(r['best_val_error'])} ({r['best_step']}"
            f"{', early stop' if r['stopped_early'] else ''}) | "
            f"{percent(r['alignment_error_seen'])} | {percent(r['alignment_error_unseen'])} | "
            f"{percent(r['classification_error'])} | {r['train_time_s']:.0f} s | "
            f"{r['iterations_per_second']:.2f} |"
        )
    return "\n".join(lines)
