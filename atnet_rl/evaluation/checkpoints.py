"""Evaluating embedding checkpoints the way the paper's tables do.

For a checkpoint and a dataset: temporal alignment error on the test split (cameras seen in
training) and on ``test_unseen`` (new camera angles), classification error per attribute and
their mean, Kendall's tau (all from :mod:`atnet_rl.metrics`; definitions in docs/design.md), the
trainable parameter count and the training iteration the checkpoint comes from.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from atnet_rl import viz
from atnet_rl.data import MultiViewVideos, open_split
from atnet_rl.evaluation.embed import embed_dataset
from atnet_rl.evaluation.figures import alignment_strip, attention_figure, figure_rows, file_stem
from atnet_rl.evaluation.tables import write_tables
from atnet_rl.metrics import (
    alignment_error,
    alignment_error_by_phase,
    classification_error,
    kendall_tau,
)
from atnet_rl.nets import load_embedding_net
from atnet_rl.nets.checkpoint import read_checkpoint

DEFAULT_EXCLUDED_ATTRIBUTES = ("fullness",)
PHASE_FIGURE = "alignment_by_phase.png"


def scored_attributes(
    dataset: MultiViewVideos,
    attributes: Sequence[str] | None = None,
    exclude: Sequence[str] = DEFAULT_EXCLUDED_ATTRIBUTES,
) -> list[str]:
    """The label attributes classification error is computed on, checked against the dataset.

    Args:
        dataset: the split; every sequence must have labels.csv holding the attributes.
        attributes: the attributes to score; None: every attribute of the first sequence's
            labels except ``exclude`` (the TCN reference does not score ``fullness``).
        exclude: attributes left out when ``attributes`` is None.

    Raises:
        ValueError: a sequence has no labels, lacks an asked-for attribute, or nothing is left
            to score.
    """
    found: list[str] | None = None
    for i in range(len(dataset)):
        labels = dataset.labels(i)
        if not labels:
            raise ValueError(
                f"sequence {dataset.names[i]!r} of {dataset.root} (split {dataset.split!r}) has no "
                "labels (labels.csv missing or without attribute columns); classification error "
                "needs per-frame labels; skip it with eval.classification=false"
            )
        if found is None:
            found = list(labels)
        wanted = list(attributes) if attributes is not None else found
        missing = [a for a in wanted if a not in labels]
        if missing:
            raise ValueError(
                f"sequence {dataset.names[i]!r} of {dataset.root} (split {dataset.split!r}) has "
                f"no label column {missing}; its labels.csv holds {sorted(labels)}"
            )
    chosen = list(attributes) if attributes is not None else [
        a for a in (found or []) if a not in set(exclude)
    ]
    if not chosen:
        raise ValueError(
            f"no attribute left to score in {dataset.root} (split {dataset.split!r}): found "
            f"{found}, excluded {list(exclude)}"
        )
    return chosen


def pooled_labels(
    dataset: MultiViewVideos,
    embeddings: list[list[torch.Tensor]],
    attributes: Sequence[str],
) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
    """All views' frames of a split pooled: (embeddings [N, D], {attr: [N]}, sequence ids [N])."""
    flat, ids = [], []
    labels: dict[str, list[torch.Tensor]] = {a: [] for a in attributes}
    for i, views in enumerate(embeddings):
        sequence_labels = dataset.labels(i) or {}
        for view in views:
            flat.append(view)
            ids.append(torch.full((len(view),), i, dtype=torch.long))
            for attr in attributes:
                labels[attr].append(sequence_labels[attr][: len(view)])
    return (
        torch.cat(flat),
        {a: torch.cat(v) for a, v in labels.items()},
        torch.cat(ids),
    )


def _checkpoint_name(checkpoint: Mapping[str, Any], path: Path) -> str:
    name = checkpoint.get("name")
    return str(name) if name else path.parent.name or path.stem



def third_person_views(data: MultiViewVideos, embeddings: Sequence[Sequence[torch.Tensor]]
                       ) -> list[list[torch.Tensor]]:
    """Of each sequence with at least two third-person views (its ``meta.json`` ``cameras``:
    every one but ``first_person``), those views' embeddings: the pairs that tell how well the
    embedding finds a moment across third-person angles and distances, as an expert filmed
    from another camera than the agent's needs."""
    chosen = []
    for index, views in enumerate(embeddings):
        cameras = data.meta(index).get("cameras") or []
        third = [v for v, camera in zip(views, cameras, strict=False) if camera != "first_person"]
        if len(third) >= 2:
            chosen.append(third)
    return chosen


def evaluate_checkpoint(
    checkpoint: str | os.PathLike,
    data_root: str | os.PathLike,
    name: str | None = None,
    seen_split: str = "test",
    unseen_split: str | None = "test_unseen",
    classification: bool = True,
    attributes: Sequence[str] | None = None,
    exclude_attributes: Sequence[str] = DEFAULT_EXCLUDED_ATTRIBUTES,
    batch_size: int = 128,
    device: str | torch.device = "cpu",
    figures_dir: str | os.PathLike | None = None,
    figure_frames: int = 8,
    dataset_kwargs: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """One row of the results table for one checkpoint.

    Args:
        checkpoint: a checkpoint written by
            :func:`atnet_rl.embedding_trainer.train_embedding` (or any :meth:`EmbeddingNet.save`
            file; then ``iterations`` is None).
        data_root: the dataset root holding the splits.
        name: the network's name in the table (default: the run name stored in the checkpoint).
        seen_split: split with the cameras seen in training (alignment error "seen",
            classification error, Kendall's tau).
        unseen_split: split with new camera angles (alignment error "unseen"); None skips it.
        classification: compute classification error (needs labels.csv in every seen sequence).
        attributes: attributes to score (None: all but ``exclude_attributes``).
        exclude_attributes: attributes not scored when ``attributes`` is None.
        batch_size: images per forward pass.
        device: where the net runs.
        figures_dir: write ``<name>_attention.png`` (AT-Net only) and ``<name>_alignment.png``
            there; None draws nothing.
        figure_frames: frames in the alignment strip.
        dataset_kwargs: extra :class:`MultiViewVideos` arguments (max_length_diff, cache_bytes).

    Returns:
        ``{"network", "architecture", "checkpoint", "iterations", "parameters",
        "alignment_error_seen", "alignment_error_by_phase_seen" (ten phases of the task, see
        :func:`~atnet_rl.metrics.alignment_error_by_phase`), "alignment_error_unseen",
        "alignment_error_across_views" (between the third-person views of the seen split's
        demos that have two or more, :func:`third_person_views`),
        "classification_error",
        "classification_error_per_attribute", "kendall_tau_seen", "figures"}``; errors are
        fractions (0.043 is 4.3%); absent values are None.

    Raises:
        ValueError: a split is empty, a sequence lacks labels for classification, the checkpoint
            does not load. All are checked before anything is embedded.
    """
    path = Path(checkpoint)
    state = read_checkpoint(path)
    net = load_embedding_net(path).to(device)
    kwargs = dict(dataset_kwargs or {})
    seen = open_split(data_root, seen_split, net.image_size, "eval.seen_split", **kwargs)
    unseen = (
        open_split(data_root, unseen_split, net.image_size, "eval.unseen_split", **kwargs)
        if unseen_split else None
    )
    scored = scored_attributes(seen, attributes, exclude_attributes) if classification else []
    name = name or _checkpoint_name(state, path)

    seen_embeddings = embed_dataset(net, seen, batch_size, device)
    row: dict[str, Any] = {
        "network": name,
        "architecture": state["architecture"],
        "checkpoint": str(path),
        "iterations": state.get("step"),
        "parameters": net.num_trainable_parameters(),
        "alignment_error_seen": alignment_error(seen_embeddings),
        "alignment_error_by_phase_seen": alignment_error_by_phase(seen_embeddings).tolist(),
        "alignment_error_unseen": None,
        "alignment_error_across_views": None,
        "classification_error": None,
        "classification_error_per_attribute": None,
        "kendall_tau_seen": kendall_tau(seen_embeddings),
        "figures": {},
    }
    across = third_person_views(seen, seen_embeddings)
    if across:
        row["alignment_error_across_views"] = alignment_error(across)
    unseen_embeddings = embed_dataset(net, unseen, batch_size, device) if unseen else None
    if unseen_embeddings is not None:
        row["alignment_error_unseen"] = alignment_error(unseen_embeddings)
    if scored:
        pooled, labels, ids = pooled_labels(seen, seen_embeddings, scored)
        errors = classification_error(pooled, labels, ids)
        row["classification_error"] = float(errors["mean"])
        row["classification_error_per_attribute"] = {
            a: float(errors[a]) for a in scored
        }
    if figures_dir is not None:
        figures = Path(figures_dir)
        rows = figure_rows(seen, unseen)
        attention = attention_figure(
            net, rows, figures / f"{file_stem(name)}_attention.png", title=f"{name}: attention"
        )
        if attention is not None:
            row["figures"]["attention"] = str(attention)
        strip = alignment_strip(
            seen, seen_embeddings, figures / f"{file_stem(name)}_alignment.png",
            num_frames=figure_frames, title=f"{name}: {seen.names[0]} ({seen_split})",
        )
        row["figures"]["alignment"] = str(strip)
    return row



def evaluate_checkpoints(
    checkpoints: Sequence[str | os.PathLike],
    data_root: str | os.PathLike,
    out_dir: str | os.PathLike,
    names: Sequence[str] | None = None,
    **kwargs: Any,
) -> list[dict[str, Any]]:
    """Evaluate several checkpoints on the same data; write the tables and the figures.

    Args:
        checkpoints: checkpoint files.
        data_root: the dataset root.
        out_dir: gets ``table.md``, ``table.json``, the figures of each checkpoint and
            ``alignment_by_phase.png`` (every network's alignment error per phase of the task).
        names: table names, one per checkpoint (default: the run names stored in them; a
            repeated name gets ``_2``, ``_3``, ... appended).
        **kwargs: passed to :func:`evaluate_checkpoint` (splits, attributes, device, ...).

    Raises:
        ValueError: no checkpoints, or ``names`` of the wrong length.
    """
    if not checkpoints:
        raise ValueError("no checkpoints to evaluate")
    if names is not None and len(names) not in (0, len(checkpoints)):
        raise ValueError(f"{len(names)} names for {len(checkpoints)} checkpoints")
    missing = [str(c) for c in checkpoints if not Path(c).is_file()]
    if missing:
        raise FileNotFoundError(f"checkpoint files not found: {missing}")
    chosen = list(names) if names else [
        _checkpoint_name(read_checkpoint(c), Path(c)) for c in checkpoints
    ]
    seen: dict[str, int] = {}
    for i, name in enumerate(chosen):  # unique names keep the figure files apart
        seen[name] = seen.get(name, 0) + 1
        if seen[name] > 1:
            chosen[i] = f"{name}_{seen[name]}"
    rows = [
        evaluate_checkpoint(c, data_root, name=chosen[i], figures_dir=out_dir, **kwargs)
        for i, c in enumerate(checkpoints)
    ]
    write_tables(rows, out_dir)
    viz.alignment_by_phase_figure(
        {row["network"]: row["alignment_error_by_phase_seen"] for row in rows},
        Path(out_dir) / PHASE_FIGURE, title="where in the task time alignment fails (seen cameras)",
    )
    return rows


def evaluation_options(cfg: Any, device: str | torch.device = "cpu") -> dict[str, Any]:
    """:func:`evaluate_checkpoint` keyword arguments from a config's ``data`` and ``eval`` blocks
    (the layout of ``recipes/configs/embedding/base.yaml``)."""
    attributes = cfg.eval.attributes
    return {
        "seen_split": str(cfg.eval.seen_split),
        "unseen_split": None if cfg.eval.unseen_split is None else str(cfg.eval.unseen_split),
        "classification": bool(cfg.eval.classification),
        "attributes": None if attributes is None else [str(a) for a in attributes],
        "exclude_attributes": [str(a) for a in cfg.eval.exclude_attributes],
        "batch_size": int(cfg.eval.batch_size),
        "figure_frames": int(cfg.eval.figure_frames),
        "device": device,
        "dataset_kwargs": {
            "max_length_diff": int(cfg.data.max_length_diff),
            "cache_bytes": int(cfg.data.cache_bytes),
        },
    }
