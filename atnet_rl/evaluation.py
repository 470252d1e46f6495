"""Evaluating embedding checkpoints the way the paper's tables do.

For a checkpoint and a dataset: temporal alignment error on the test split (cameras seen in
training) and on ``test_unseen`` (new camera angles), classification error per attribute and
their mean, Kendall's tau (all from :mod:`atnet_rl.metrics`, REFERENCE 4), the trainable parameter
count and the training iteration the checkpoint comes from. :func:`write_tables` lays the rows out
like the paper's Tables I-III (network, iterations, parameters, alignment error seen / unseen,
classification error) in markdown and JSON; :func:`evaluate_checkpoints` also draws the attention
maps (Fig. 4) and a nearest-neighbour alignment strip per checkpoint.

Every frame of every view is embedded in eval mode (no dropout, batch-norm running statistics),
without augmentation, in batches; nothing here trains.

Examples:
    >>> rows = evaluate_checkpoints(["runs/train_embedding/atnet/best.pt"], "runs/datasets/pour",
    ...                             "runs/evaluate_embedding/default")  # doctest: +SKIP
    >>> rows[0]["alignment_error_seen"]  # doctest: +SKIP
    0.043
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from atnet_rl import viz
from atnet_rl.data import MultiViewVideos, frames_to_tensor
from atnet_rl.files import write_json, write_text
from atnet_rl.metrics import (
    alignment_error,
    alignment_error_by_phase,
    classification_error,
    kendall_tau,
)
from atnet_rl.nets import EmbeddingNet, load_embedding_net
from atnet_rl.nets.checkpoint import read_checkpoint

DEFAULT_EXCLUDED_ATTRIBUTES = ("fullness",)
TABLE_FILE = "table"
PHASE_FIGURE = "alignment_by_phase.png"


@torch.no_grad()
def embed_frames(
    net: EmbeddingNet,
    frames: torch.Tensor,
    batch_size: int = 128,
    device: str | torch.device = "cpu",
) -> torch.Tensor:
    """Embed uint8 frames [T, H, W, 3] in batches with ``net`` as it is -> float [T, D] on the CPU.

    The caller puts ``net`` in eval mode (:func:`embed_dataset` does).
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    out = [
        net(frames_to_tensor(frames[i : i + batch_size]).to(device)).float().cpu()
        for i in range(0, len(frames), batch_size)
    ]
    return torch.cat(out)


def embed_dataset(
    net: EmbeddingNet,
    dataset: MultiViewVideos,
    batch_size: int = 128,
    device: str | torch.device = "cpu",
    frame_stride: int = 1,
    max_sequences: int = 0,
) -> list[list[torch.Tensor]]:
    """Embeddings of every view of every sequence: ``out[i][v]`` is [T_i / frame_stride, D].

    Args:
        net: the embedding net; evaluated in eval mode, its previous mode restored after.
        dataset: the split to embed (its ``image_size`` must be the net's).
        batch_size: images per forward pass.
        device: where the net runs.
        frame_stride: embed every ``frame_stride``-th frame only (faster validation; 1 = all).
        max_sequences: embed only the first ``max_sequences`` sequences (0 = all).
    """
    if dataset.image_size != net.image_size:
        raise ValueError(
            f"the dataset gives {dataset.image_size} px frames, the net was built for "
            f"{net.image_size} px; open the dataset with image_size={net.image_size}"
        )
    if frame_stride < 1:
        raise ValueError(f"frame_stride must be >= 1, got {frame_stride}")
    count = len(dataset) if max_sequences <= 0 else min(max_sequences, len(dataset))
    was_training = net.training
    net.eval()
    try:
        return [
            [embed_frames(net, view[::frame_stride], batch_size, device) for view in
             dataset.views(i)]
            for i in range(count)
        ]
    finally:
        net.train(was_training)


def scored_attributes(
    dataset: MultiViewVideos,
    attributes: Sequence[str] | None = None,
    exclude: Sequence[str] = DEFAULT_EXCLUDED_ATTRIBUTES,
) -> list[str]:
    """The label attributes classification error is computed on, checked against the dataset.

    Args:
        dataset: the split; every sequence must have labels.csv holding the attributes.
        attributes: the attributes to score; None: every attribute of the first sequence's
            labels except ``exclude`` (``fullness`` is not scored, REFERENCE 4).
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


def _camera_names(dataset: MultiViewVideos, index: int) -> list[str]:
    cameras = dataset.meta(index).get("cameras")
    views = dataset.num_views(index)
    if isinstance(cameras, list) and len(cameras) == views:
        return [str(c) for c in cameras]
    return [f"view {v}" for v in range(views)]


def nearest_frames(query: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
    """Index of each query row's nearest key row (Euclidean; ties to the lowest index)."""
    distances = torch.cdist(query.double(), keys.double())
    return distances.argmin(dim=1)


@torch.no_grad()
def attention_figure(
    net: EmbeddingNet,
    frames: Sequence[tuple[str, torch.Tensor]],
    path: str | os.PathLike,
    title: str | None = None,
) -> Path | None:
    """Fig. 4 for ``net``: ``frames`` is a list of (row label, uint8 [H, W, 3]); None for TCN."""
    images = torch.stack([f for _, f in frames])
    was_training = net.training
    net.eval()
    try:
        _, maps = net(frames_to_tensor(images), return_attention=True)
    finally:
        net.train(was_training)
    if not maps:
        return None
    scale = "per_map" if net.config.get("normalization") == "softmax" else "fixed"
    return viz.attention_overlay_figure(
        images, maps, path, row_labels=[label for label, _ in frames], scale=scale, title=title
    )


def alignment_strip(
    dataset: MultiViewVideos,
    embeddings: list[list[torch.Tensor]],
    path: str | os.PathLike,
    index: int = 0,
    num_frames: int = 8,
    title: str | None = None,
) -> Path:
    """Evenly spaced frames of view 0 of sequence ``index``, and the view-1 frames they match."""
    views = dataset.views(index)
    first, second = embeddings[index][0], embeddings[index][1]
    picks = torch.linspace(0, len(first) - 1, min(num_frames, len(first))).round().long()
    matches = nearest_frames(first[picks], second)
    cameras = _camera_names(dataset, index)
    return viz.alignment_strip_figure(
        views[0][picks], views[1][matches], path,
        top_indices=picks.tolist(), bottom_indices=matches.tolist(),
        top_label=cameras[0], bottom_label=f"{cameras[1]} (nearest)", title=title,
    )


def _open_split(root: str | os.PathLike, split: str, image_size: int, **kwargs: Any):
    dataset = MultiViewVideos(root, split=split, image_size=image_size, **kwargs)
    if len(dataset) == 0:
        raise ValueError(f"split {split!r} of {root} holds no sequences")
    return dataset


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
        checkpoint: a checkpoint written by :func:`atnet_rl.train.train_embedding` (or any
            :meth:`EmbeddingNet.save` file; then ``iterations`` is None).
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
    seen = _open_split(data_root, seen_split, net.image_size, **kwargs)
    unseen = (
        _open_split(data_root, unseen_split, net.image_size, **kwargs) if unseen_split else None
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
        "classification_error": None,
        "classification_error_per_attribute": None,
        "kendall_tau_seen": kendall_tau(seen_embeddings),
        "figures": {},
    }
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
        rows = _figure_rows(seen, unseen)
        attention = attention_figure(
            net, rows, figures / f"{_file_stem(name)}_attention.png", title=f"{name}: attention"
        )
        if attention is not None:
            row["figures"]["attention"] = str(attention)
        strip = alignment_strip(
            seen, seen_embeddings, figures / f"{_file_stem(name)}_alignment.png",
            num_frames=figure_frames, title=f"{name}: {seen.names[0]} ({seen_split})",
        )
        row["figures"]["alignment"] = str(strip)
    return row


def _figure_rows(
    seen: MultiViewVideos, unseen: MultiViewVideos | None
) -> list[tuple[str, torch.Tensor]]:
    # Like Fig. 4: one mid-task frame of each view of a seen sequence, then one of an unseen camera.
    rows = []
    cameras = _camera_names(seen, 0)
    views = seen.views(0)
    for v, frames in enumerate(views):
        rows.append((f"{cameras[v]} (seen)", frames[len(frames) // 2]))
    if unseen is not None:
        unseen_views = unseen.views(0)
        camera = _camera_names(unseen, 0)[-1]
        frames = unseen_views[-1]
        rows.append((f"{camera} (unseen)", frames[len(frames) // 2]))
    return rows


def _file_stem(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _percent(value: float | None) -> str:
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
            f"{_percent(r.get('alignment_error_seen'))} | "
            f"{_percent(r.get('alignment_error_unseen'))} | "
            f"{_percent(r.get('classification_error'))} | {tau} |"
        )
    per_attribute = [r for r in rows if r.get("classification_error_per_attribute")]
    if per_attribute:
        attrs = list(per_attribute[0]["classification_error_per_attribute"])
        lines += ["", "Classification error per attribute:", "",
                  "| Network | " + " | ".join(attrs) + " | mean |",
                  "|---|" + "---|" * (len(attrs) + 1)]
        for r in per_attribute:
            errs = r["classification_error_per_attribute"]
            cells = " | ".join(_percent(errs.get(a)) for a in attrs)
            lines.append(f"| {r['network']} | {cells} | {_percent(r['classification_error'])} |")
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
