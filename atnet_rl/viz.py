"""Figures of the paper, as PNG files: attention overlays (Fig. 4), reward curves (Fig. 5),
nearest-neighbour alignment strips, validation curves, evaluation curves and several seeds'
evaluation curves side by side.

Every function draws on its own :class:`matplotlib.figure.Figure` with the Agg canvas (no pyplot,
no display, no global state), writes the PNG atomically (temp file + rename) and returns its path.

Examples:
    >>> import tempfile, os
    >>> path = reward_curve_figure({"AT-Net": [-5.0, -4.0, -3.0]}, os.path.join(tempfile.mkdtemp(),
    ...                            "reward.png"), window=2)
    >>> path.suffix
    '.png'
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from atnet_rl.files import atomic_path

ATTENTION_CMAP = "jet"
ATTENTION_ALPHA = 0.5


def _save(fig: Figure, path: str | os.PathLike) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"figures are written as PNG; got the path {path}")
    FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, bbox_inches="tight")
    return path


def _as_images(images: np.ndarray | torch.Tensor, name: str) -> np.ndarray:
    array = images.numpy() if isinstance(images, torch.Tensor) else np.asarray(images)
    if array.ndim != 4 or array.shape[-1] != 3 or array.dtype != np.uint8:
        raise ValueError(
            f"{name} must be uint8 [N, H, W, 3] (RGB frames), got {array.dtype} "
            f"{tuple(array.shape)}"
        )
    return array


def _finish_line_plot(fig: Figure, ax, xlabel: str, ylabel: str, title: str | None,
                      path: str | os.PathLike) -> Path:
    """Axis labels, grid, legend and title of a line plot, then :func:`_save`."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def moving_average(values: Sequence[float], window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start: no padding).

    Examples:
        >>> moving_average([1.0, 2.0, 3.0, 4.0], 2).tolist()
        [1.0, 1.5, 2.5, 3.5]
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"values must be one-dimensional, got shape {x.shape}")
    csum = np.concatenate([[0.0], np.cumsum(x)])
    ends = np.arange(1, len(x) + 1)
    starts = np.maximum(ends - window, 0)
    return (csum[ends] - csum[starts]) / (ends - starts)


def upsample_map(attention: torch.Tensor | np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of attention maps [N, 1, h, w] (or [N, h, w]) to [N, H, W] (float64)."""
    if not isinstance(attention, torch.Tensor):
        attention = torch.as_tensor(np.asarray(attention))
    maps = attention.detach().to(torch.float32).cpu()
    if maps.ndim == 3:
        maps = maps[:, None]
    if maps.ndim != 4 or maps.shape[1] != 1:
        raise ValueError(f"attention maps must be [N, 1, h, w] or [N, h, w], got "
                         f"{tuple(maps.shape)}")
    up = F.interpolate(maps, size=size, mode="bilinear", align_corners=False)
    return up[:, 0].double().numpy()


def attention_overlay_figure(
    images: np.ndarray | torch.Tensor,
    maps: Mapping[int, torch.Tensor | np.ndarray],
    path: str | os.PathLike,
    row_labels: Sequence[str] | None = None,
    scale: str = "fixed",
    title: str | None = None,
) -> Path:
    """The paper's Fig. 4: one row per frame; columns image, L1, L2, L3 maps over the image.

    Args:
        images: uint8 RGB frames [R, H, W, 3] (e.g. first-person and third-person views).
        maps: level -> attention maps [R, 1, h, w] of those frames (``ATNet(...,
            return_attention=True)``); each is upsampled bilinearly to H x W and drawn with the
            ``jet`` colour map at half opacity over its frame.
        path: the PNG to write.
        row_labels: one label per row, drawn left of the row.
        scale: ``"fixed"`` draws every map on [0, 1] (sigmoid scores, so an inactive level shows
            as inactive, as in the paper); ``"per_map"`` stretches each map to its own min..max
            (softmax scores, which sum to 1 and are tiny per position).
        title: figure title.

    Examples:
        >>> import tempfile, os, torch
        >>> imgs = torch.zeros(2, 32, 32, 3, dtype=torch.uint8)
        >>> maps = {1: torch.rand(2, 1, 8, 8), 2: torch.rand(2, 1, 4, 4)}
        >>> p = attention_overlay_figure(imgs, maps, os.path.join(tempfile.mkdtemp(), "a.png"))
        >>> p.is_file()
        True
    """
    frames = _as_images(images, "images")
    rows, height, width = frames.shape[:3]
    if not maps:
        raise ValueError("maps is empty: attention overlays need at least one level (TCN has none)")
    if scale not in ("fixed", "per_map"):
        raise ValueError(f"scale must be 'fixed' or 'per_map', got {scale!r}")
    if row_labels is not None and len(row_labels) != rows:
        raise ValueError(f"row_labels has {len(row_labels)} entries for {rows} rows")
    levels = sorted(maps)
    upsampled = {}
    for level in levels:
        up = upsample_map(maps[level], (height, width))
        if up.shape[0] != rows:
            raise ValueError(f"maps[{level}] has {up.shape[0]} maps for {rows} images")
        upsampled[level] = up
    cell = 2.0
    fig = Figure(figsize=(cell * (1 + len(levels)), cell * rows))
    axes = fig.subplots(rows, 1 + len(levels), squeeze=False)
    for r in range(rows):
        axes[r, 0].imshow(frames[r])
        for c, level in enumerate(levels, start=1):
            m = upsampled[level][r]
            lo, hi = (0.0, 1.0) if scale == "fixed" else (float(m.min()), float(m.max()) + 1e-12)
            axes[r, c].imshow(frames[r])
            axes[r, c].imshow(m, cmap=ATTENTION_CMAP, alpha=ATTENTION_ALPHA, vmin=lo, vmax=hi)
        if row_labels is not None:
            axes[r, 0].set_ylabel(row_labels[r], fontsize=8)
    for c, name in enumerate(["image", *(f"L{level}" for level in levels)]):
        axes[0, c].set_title(name, fontsize=9)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def alignment_strip_figure(
    top: np.ndarray | torch.Tensor,
    bottom: np.ndarray | torch.Tensor,
    path: str | os.PathLike,
    top_indices: Sequence[int] | None = None,
    bottom_indices: Sequence[int] | None = None,
    top_label: str = "view 0",
    bottom_label: str = "view 1 (nearest neighbour)",
    title: str | None = None,
) -> Path:
    """Frames of one view on top, the frames of another view the embedding matches them to below.

    Args:
        top: uint8 frames [N, H, W, 3] (queries, e.g. evenly spaced frames of view 0).
        bottom: uint8 frames [N, H', W', 3], ``bottom[i]`` the nearest neighbour of ``top[i]``.
        path: the PNG to write.
        top_indices, bottom_indices: frame numbers written under each frame (``t=..``).
        top_label, bottom_label: row labels.
        title: figure title (e.g. the sequence name and its alignment error).

    Examples:
        >>> import tempfile, os, numpy as np
        >>> f = np.zeros((3, 16, 16, 3), np.uint8)
        >>> alignment_strip_figure(f, f, os.path.join(tempfile.mkdtemp(), "s.png")).name
        's.png'
    """
    upper = _as_images(top, "top")
    lower = _as_images(bottom, "bottom")
    if len(upper) != len(lower) or len(upper) == 0:
        raise ValueError(f"top and bottom must hold the same non-zero number of frames, got "
                         f"{len(upper)} and {len(lower)}")
    for name, idx in (("top_indices", top_indices), ("bottom_indices", bottom_indices)):
        if idx is not None and len(idx) != len(upper):
            raise ValueError(f"{name} has {len(idx)} entries for {len(upper)} frames")
    n = len(upper)
    fig = Figure(figsize=(1.6 * n, 3.6))
    axes = fig.subplots(2, n, squeeze=False)
    for i in range(n):
        for row, frames, idx in ((0, upper, top_indices), (1, lower, bottom_indices)):
            ax = axes[row, i]
            ax.imshow(frames[i])
            ax.set_xticks([])
            ax.set_yticks([])
            if idx is not None:
                ax.set_xlabel(f"t={int(idx[i])}", fontsize=8)
    axes[0, 0].set_ylabel(top_label, fontsize=8)
    axes[1, 0].set_ylabel(bottom_label, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def reward_curve_figure(
    curves: Mapping[str, Sequence[float]],
    path: str | os.PathLike,
    window: int = 10,
    title: str | None = None,
    ylabel: str = "accumulated reward per episode",
) -> Path:
    """The paper's Fig. 5: per-episode accumulated reward, raw (faint) and moving average (bold).

    Args:
        curves: run name -> accumulated reward of each episode, in order; one colour per run.
        path: the PNG to write.
        window: the trailing moving-average window, in episodes (:func:`moving_average`).
        title: figure title.
        ylabel: y-axis label.

    Examples:
        >>> import tempfile, os
        >>> p = reward_curve_figure({"TCN": [-9, -8, -8], "AT-Net": [-7, -5, -4]},
        ...                         os.path.join(tempfile.mkdtemp(), "fig5.png"), window=2)
        >>> p.name
        'fig5.png'
    """
    if not curves:
        raise ValueError("curves is empty: pass at least one run name -> rewards")
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    for i, (name, rewards) in enumerate(curves.items()):
        values = np.asarray(rewards, dtype=np.float64)
        if values.ndim != 1 or len(values) == 0:
            raise ValueError(f"curves[{name!r}] must be a non-empty 1-D sequence, got shape "
                             f"{values.shape}")
        episodes = np.arange(1, len(values) + 1)
        colour = f"C{i}"
        ax.plot(episodes, values, color=colour, alpha=0.25, linewidth=0.8)
        ax.plot(episodes, moving_average(values, window), color=colour, linewidth=2.0,
                label=f"{name} (moving average, {window})")
    return _finish_line_plot(fig, ax, "episode", ylabel, title, path)


def validation_curve_figure(
    curves: Mapping[str, tuple[Sequence[int], Sequence[float]]],
    path: str | os.PathLike,
    target: float | None = None,
    ylabel: str = "validation alignment error",
    title: str | None = None,
) -> Path:
    """Validation metric against training iteration, one line per run.

    Args:
        curves: run name -> (iterations, values), same length.
        path: the PNG to write.
        target: a horizontal reference line (e.g. the baseline's best error).
        ylabel: y-axis label.
        title: figure title.

    Examples:
        >>> import tempfile, os
        >>> p = validation_curve_figure({"TCN": ([100, 200], [0.3, 0.2])},
        ...                             os.path.join(tempfile.mkdtemp(), "val.png"), target=0.2)
        >>> p.name
        'val.png'
    """
    if not curves:
        raise ValueError("curves is empty: pass at least one run name -> (iterations, values)")
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    for i, (name, (steps, values)) in enumerate(curves.items()):
        if len(steps) != len(values):
            raise ValueError(f"curves[{name!r}] has {len(steps)} iterations and {len(values)} "
                             "values")
        ax.plot(steps, values, color=f"C{i}", marker=".", label=name)
    if target is not None:
        ax.axhline(target, color="grey", linestyle="--", linewidth=1.0,
                   label=f"reference {target:.4f}")
    return _finish_line_plot(fig, ax, "training iteration", ylabel, title, path)


def evaluation_curve_figure(
    curves: Mapping[str, Sequence[Mapping[str, float]]],
    path: str | os.PathLike,
    target: float = 0.8,
    title: str | None = None,
) -> Path:
    """Success rate (solid) and mean beads in the target (dashed) of each evaluation against
    training frames, one colour per run; rows hold ``frames``, ``success_rate`` and
    ``mean_beads_in_target`` (the DDPG recipe's ``evaluations``).

    Examples:
        >>> import tempfile, os
        >>> rows = [{"frames": 2000, "success_rate": 0.1, "mean_beads_in_target": 0.2}]
        >>> path = os.path.join(tempfile.mkdtemp(), "e.png")
        >>> evaluation_curve_figure({"AT-Net": rows}, path).name
        'e.png'
    """
    if not curves:
        raise ValueError("curves is empty: pass at least one run name -> evaluation rows")
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    for i, (name, rows) in enumerate(curves.items()):
        frames = [r["frames"] for r in rows]
        ax.plot(frames, [r["success_rate"] for r in rows], color=f"C{i}", marker=".",
                label=f"{name}: success rate")
        ax.plot(frames, [r["mean_beads_in_target"] for r in rows], color=f"C{i}",
                linestyle="--", label=f"{name}: mean beads in target")
    ax.axhline(target, color="grey", linestyle=":", linewidth=1.0, label=f"target {target:g}")
    ax.set_ylim(-0.02, 1.02)
    return _finish_line_plot(fig, ax, "training frames", "fraction", title, path)


def alignment_by_phase_figure(
    phases: Mapping[str, Sequence[float]], path: str | os.PathLike, title: str | None = None
) -> Path:
    """Alignment error per phase of the task (:func:`atnet_rl.metrics.alignment_error_by_phase`),
    one line per network.

    Args:
        phases: network name -> its per-phase errors (fractions of the sequence length).
        path: the PNG to write.
        title: figure title.

    Examples:
        >>> import tempfile, os
        >>> p = alignment_by_phase_figure({"AT-Net": [0.0, 0.3]},
        ...                               os.path.join(tempfile.mkdtemp(), "phase.png"))
        >>> p.name
        'phase.png'
    """
    if not phases:
        raise ValueError("phases is empty: pass at least one network name -> per-phase errors")
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    for i, (name, values) in enumerate(phases.items()):
        bins = len(values)
        centres = (np.arange(bins) + 0.5) / bins * 100
        ax.plot(centres, np.asarray(values, dtype=float) * 100, color=f"C{i}", marker="o",
                label=name)
    ax.set_xlim(0, 100)
    return _finish_line_plot(fig, ax, "phase of the task (% of the sequence)",
                             "alignment error in that phase (% of the sequence)", title, path)


def seed_curves_figure(
    curves: Mapping[str, Sequence[Mapping[str, float]]],
    finals: Mapping[str, tuple[float, float, float]],
    path: str | os.PathLike,
    target: float = 0.8,
    threshold: float | None = 0.7,
    title: str | None = None,
) -> Path:
    """Several runs' evaluations against training frames, one colour per run: success rate
    (top) and mean beads in the target per episode (bottom), each run's final held-out result
    as a star (``recipes/bench_seeds.py``).

    Args:
        curves: run name -> evaluation rows with ``frames``, ``success_rate`` and
            ``mean_beads_in_target``.
        finals: run name -> (frames, success rate, mean beads) of its final evaluation.
        path: the PNG to write.
        target: the success rate a run must reach (a dotted line on top).
        threshold: the bead fraction an episode needs to count as a success (a dotted line at
            the bottom; ``None``: none).
        title: figure title.

    Examples:
        >>> import tempfile, os
        >>> rows = [{"frames": 2000, "success_rate": 0.1, "mean_beads_in_target": 0.2}]
        >>> path = os.path.join(tempfile.mkdtemp(), "seeds.png")
        >>> seed_curves_figure({"seed 0": rows}, {"seed 0": (2000, 0.9, 0.8)}, path).name
        'seeds.png'
    """
    if not curves and not finals:
        raise ValueError("curves and finals are empty: pass at least one run")
    fig = Figure(figsize=(7.2, 6.0))
    top, bottom = fig.subplots(2, 1, sharex=True)
    names = list(dict.fromkeys([*curves, *finals]))
    # runs of one budget end at the same frame: the stars stand side by side, not on each other
    stagger = 0.012 * max([at for at, _, _ in finals.values()], default=0.0)
    for i, name in enumerate(names):
        rows, colour = curves.get(name, ()), f"C{i}"
        frames = [r["frames"] for r in rows]
        top.plot(frames, [r["success_rate"] for r in rows], color=colour, marker=".", label=name)
        bottom.plot(frames, [r["mean_beads_in_target"] for r in rows], color=colour, marker=".")
        if name in finals:
            at, success, beads = finals[name]
            at += (i - (len(names) - 1) / 2) * stagger
            top.plot([at], [success], color=colour, marker="*", markersize=14,
                     markeredgecolor="black", linestyle="none")
            bottom.plot([at], [beads], color=colour, marker="*", markersize=14,
                        markeredgecolor="black", linestyle="none")
    top.axhline(target, color="grey", linestyle=":", linewidth=1.0, label=f"target {target:g}")
    if threshold is not None:
        bottom.axhline(threshold, color="grey", linestyle=":", linewidth=1.0,
                       label=f"success: >= {threshold:g} of the beads")
        bottom.legend(fontsize=8)
    for ax in (top, bottom):
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    top.set_ylabel("success rate")
    bottom.set_ylabel("mean beads in target")
    top.legend(fontsize=8, ncol=2)
    if title:
        top.set_title(title, fontsize=10)
    bottom.set_xlabel("training frames")
    return _save(fig, path)
