"""The multi-view demo format on disk: one writer and the readers beside it.

A demo is a directory::

    <directory>/view0.mp4, view1.mp4, ...   one video per camera (OpenCV, fourcc mp4v)
    <directory>/labels.csv                  header ``frame,<attr...>``, one row per frame
    <directory>/meta.json                   the caller's meta plus num_views, num_frames,
                                            view_num_frames, fps, image_size ([H, W]), views

``labels.csv`` has one row per frame of the longest view, ``frame`` running 0, 1, 2, ...; the
attribute columns keep the order of the first row's keys. Readers trim every view and the labels to
the shortest view (:class:`atnet_rl.data.MultiViewVideos`).

mp4v (MPEG-4 part 2, 4:2:0 chroma) is lossy; OpenCV's FFMPEG writer offers no quality setting.
Measured with OpenCV 5.1 at 64 px: smooth synthetic gradients come back within about 3 grey levels
mean absolute error (max 20); frames rendered by ``envs.PourEnv`` within about 5 (99th percentile
about 47, on sharp coloured edges where chroma is subsampled). TCN's brightness augmentation alone
shifts images by up to 32 levels, so this is harmless for training, but decoded demo frames are
not bit-identical to live env renders. Frame counts round-trip exactly (the tests check it); sizes
that are not multiples of 16 are accepted.

Examples:
    >>> import numpy as np, tempfile, os
    >>> root = tempfile.mkdtemp()
    >>> views = [np.zeros((5, 32, 32, 3), np.uint8), np.zeros((5, 32, 32, 3), np.uint8)]
    >>> path = write_demo(os.path.join(root, "demo0"), views, [{"contact": 0}] * 5, {"seed": 0})
    >>> demo_exists(path)
    True
    >>> read_labels(path / "labels.csv")["contact"].tolist()
    [0, 0, 0, 0, 0]
"""

from __future__ import annotations

import csv
import json
import math
import numbers
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

LABELS_FILE = "labels.csv"
META_FILE = "meta.json"
FOURCC = "mp4v"
# Keys write_demo adds to meta.json; a caller's meta may hold them only with the same value.
_RESERVED_META = ("num_views", "num_frames", "view_num_frames", "fps", "image_size", "views")


def view_file(view: int) -> str:
    """File name of view ``view`` inside a demo directory (``view0.mp4``, ...)."""
    return f"view{view}.mp4"


def _check_views(views: Sequence[np.ndarray]) -> list[np.ndarray]:
    if isinstance(views, np.ndarray) or len(views) == 0:
        got = f"an array of shape {tuple(views.shape)}" if isinstance(views, np.ndarray) else "[]"
        raise ValueError(
            "views must be a non-empty sequence of uint8 [T, H, W, 3] arrays, one per camera; "
            f"got {got}"
        )
    checked = []
    for k, view in enumerate(views):
        if not isinstance(view, np.ndarray):
            raise ValueError(f"views[{k}] must be a numpy array, got {type(view).__name__}")
        if view.dtype != np.uint8:
            raise ValueError(f"views[{k}] must have dtype uint8, got {view.dtype}")
        if view.ndim != 4 or view.shape[-1] != 3:
            raise ValueError(f"views[{k}] must have shape [T, H, W, 3], got {tuple(view.shape)}")
        if view.shape[0] == 0 or view.shape[1] == 0 or view.shape[2] == 0:
            raise ValueError(f"views[{k}] is empty: shape {tuple(view.shape)}")
        if view.shape[1:3] != views[0].shape[1:3]:
            raise ValueError(
                f"views[{k}] has image size {tuple(view.shape[1:3])}, views[0] has "
                f"{tuple(views[0].shape[1:3])}; all views of a demo must share H and W"
            )
        checked.append(view)
    return checked


def _check_labels(labels: Sequence[Mapping[str, int]], num_frames: int) -> list[str]:
    if isinstance(labels, Mapping) or len(labels) != num_frames:
        got = "a mapping" if isinstance(labels, Mapping) else f"{len(labels)} rows"
        raise ValueError(
            f"labels must be a sequence of one mapping per frame ({num_frames} frames, the longest "
            f"view), got {got}"
        )
    attrs = list(labels[0].keys()) if num_frames else []
    for t, row in enumerate(labels):
        if not isinstance(row, Mapping):
            raise ValueError(f"labels[{t}] must be a mapping attr -> int, got {type(row).__name__}")
        if set(row.keys()) != set(attrs):
            raise ValueError(
                f"labels[{t}] has keys {sorted(row.keys())}, labels[0] has {sorted(attrs)}; every "
                "frame must carry the same attributes"
            )
        for attr in attrs:
            value = row[attr]
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise ValueError(
                    f"labels[{t}][{attr!r}] must be an int, got {type(value).__name__} {value!r}"
                )
    for attr in attrs:
        if not isinstance(attr, str) or not attr or attr == "frame" or "," in attr:
            raise ValueError(f"label attribute {attr!r} must be a non-empty str other than 'frame' "
                             "without commas")
    return attrs


def _full_meta(meta: Mapping[str, Any], views: list[np.ndarray], fps: float) -> dict[str, Any]:
    added = {
        "num_views": len(views),
        "num_frames": max(v.shape[0] for v in views),
        "view_num_frames": [int(v.shape[0]) for v in views],
        "fps": float(fps),
        "image_size": [int(views[0].shape[1]), int(views[0].shape[2])],
        "views": [view_file(k) for k in range(len(views))],
    }
    if not isinstance(meta, Mapping):
        raise ValueError(f"meta must be a mapping, got {type(meta).__name__}")
    full = dict(meta)
    for key in _RESERVED_META:
        if key in full and full[key] != added[key]:
            raise ValueError(
                f"meta[{key!r}] = {full[key]!r} contradicts the written demo ({added[key]!r}); "
                "write_demo sets this key itself"
            )
    full.update(added)
    try:
        json.dumps(full)
    except (TypeError, ValueError) as err:
        raise ValueError(f"meta must be JSON-serialisable: {err}") from err
    return full


def _write_video(path: Path, frames: np.ndarray, fps: float) -> None:
    height, width = frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*FOURCC), fps, (width, height))
    if not writer.isOpened():
        raise OSError(f"OpenCV could not open a {FOURCC} VideoWriter for {path}")
    try:
        for frame in frames:
            writer.write(np.ascontiguousarray(frame[..., ::-1]))  # OpenCV wants BGR
    finally:
        writer.release()


def _looks_like_demo(directory: Path) -> bool:
    names = {p.name for p in directory.iterdir()}
    return not names or META_FILE in names or LABELS_FILE in names or view_file(0) in names


def write_demo(
    directory: str | os.PathLike,
    views: Sequence[np.ndarray],
    labels: Sequence[Mapping[str, int]],
    meta: Mapping[str, Any],
    fps: float = 20.0,
) -> Path:
    """Write one multi-view demo atomically and return its path.

    Everything is validated before anything is written; the files go into a hidden sibling temp
    directory that is renamed to ``directory`` when complete, so a reader never sees a partial
    demo and an exception leaves nothing behind. An existing ``directory`` that is a demo (or
    empty) is replaced: it is first renamed aside, the new demo renamed in, then the old one
    removed. POSIX cannot swap two directories in one step, so a crash between those two renames
    leaves the old demo under ``.<name>.old-*`` beside ``directory`` and nothing at ``directory``.
    A ``directory`` holding anything else raises ``FileExistsError`` rather than being deleted.

    Args:
        directory: where the demo goes; its parent is created if missing.
        views: one uint8 RGB array [T_k, H, W, 3] per camera; all share H and W; T_k may differ.
        labels: one mapping attr -> int per frame of the longest view (may be empty mappings).
        meta: JSON-serialisable facts about the demo (seed, cameras, ...); the format's own keys
            (num_views, num_frames, view_num_frames, fps, image_size, views) are added.
        fps: frame rate stored in the videos and in meta.json.

    Examples:
        >>> import numpy as np, tempfile, os
        >>> d = os.path.join(tempfile.mkdtemp(), "d")
        >>> v = np.full((3, 16, 16, 3), 128, np.uint8)
        >>> write_demo(d, [v, v], [{}] * 3, {}).name
        'd'
    """
    directory = Path(directory)
    views = _check_views(views)
    attrs = _check_labels(labels, max(v.shape[0] for v in views))
    if not (isinstance(fps, numbers.Real) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive finite number, got {fps!r}")
    full_meta = _full_meta(meta, views, fps)
    if directory.exists() and not (directory.is_dir() and _looks_like_demo(directory)):
        raise FileExistsError(f"{directory} exists and is not a demo directory; not replacing it")

    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.tmp-", dir=directory.parent))
    try:
        for k, frames in enumerate(views):
            _write_video(tmp / view_file(k), frames, float(fps))
        with open(tmp / LABELS_FILE, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["frame", *attrs])
            for t, row in enumerate(labels):
                writer.writerow([t, *(int(row[a]) for a in attrs)])
        with open(tmp / META_FILE, "w") as f:
            json.dump(full_meta, f, indent=2)
        _replace_dir(tmp, directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return directory


def _replace_dir(src: Path, dst: Path) -> None:
    try:
        os.rename(src, dst)  # atomic when dst is absent (or an empty directory)
        return
    except OSError:
        if not dst.exists():
            raise
    old = Path(tempfile.mkdtemp(prefix=f".{dst.name}.old-", dir=dst.parent))
    os.rename(dst, old / "demo")
    try:
        os.rename(src, dst)
    except BaseException:
        os.rename(old / "demo", dst)
        old.rmdir()
        raise
    shutil.rmtree(old, ignore_errors=True)


def demo_exists(directory: str | os.PathLike) -> bool:
    """Whether a complete demo written by :func:`write_demo` is at ``directory``.

    True when meta.json parses and names ``num_views``, and labels.csv and every
    ``view<k>.mp4`` (k < num_views) are non-empty files. It does not decode the videos.
    """
    directory = Path(directory)
    try:
        meta = read_meta(directory / META_FILE)
        num_views = int(meta["num_views"])
    except (OSError, ValueError, KeyError, TypeError):
        return False
    files = [directory / LABELS_FILE] + [directory / view_file(k) for k in range(num_views)]
    return num_views > 0 and all(p.is_file() and p.stat().st_size > 0 for p in files)


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """The dict stored in a demo's ``meta.json``; a non-object or bad JSON raises ValueError."""
    path = Path(path)
    try:
        with open(path) as f:
            meta = json.load(f)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(meta).__name__}")
    return meta


def read_labels(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Parse a demo's ``labels.csv`` into ``{attr: LongTensor [T]}``.

    The header must be ``frame,<attr...>``; row ``t`` (0-based, after the header) must have
    ``frame == t`` and an int in every column. A bad header or row raises ValueError naming the
    file and the 1-based line number.

    Examples:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "labels.csv")
        >>> _ = open(p, "w").write("frame,contact\\n0,1\\n1,0\\n")
        >>> read_labels(p)["contact"].tolist()
        [1, 0]
    """
    path = Path(path)
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows or not rows[0] or rows[0][0].strip() != "frame":
        header = ",".join(rows[0]) if rows else "<empty file>"
        raise ValueError(f"{path}:1: expected a header 'frame,<attr...>', got {header!r}")
    attrs = [a.strip() for a in rows[0][1:]]
    if len(set(attrs)) != len(attrs) or not all(attrs):
        raise ValueError(f"{path}:1: attribute names must be unique and non-empty, got {attrs}")
    columns: list[list[int]] = [[] for _ in attrs]
    frame = 0
    for line, row in enumerate(rows[1:], start=2):
        if not row:  # a trailing blank line
            continue
        if len(row) != len(attrs) + 1:
            raise ValueError(
                f"{path}:{line}: expected {len(attrs) + 1} fields (frame,{','.join(attrs)}), "
                f"got {len(row)}: {','.join(row)!r}"
            )
        try:
            values = [int(v) for v in row]
        except ValueError as err:
            raise ValueError(f"{path}:{line}: fields must be ints, got {','.join(row)!r}") from err
        if values[0] != frame:
            raise ValueError(f"{path}:{line}: expected frame {frame}, got {values[0]}")
        frame += 1
        for column, value in zip(columns, values[1:], strict=True):
            column.append(value)
    return {a: torch.tensor(c, dtype=torch.long) for a, c in zip(attrs, columns, strict=True)}
