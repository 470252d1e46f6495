"""Synchronised multi-view videos on disk, decoded on demand into a bounded frame cache.

Two layouts are read, in any mix, inside ``<root>/<split>/`` and ``<root>/videos/<split>/``
(``<root>/`` and ``<root>/videos/`` when ``split`` is None):

* ours (:func:`atnet_rl.data.write_demo`): ``<name>/view<k>.mp4`` + ``labels.csv`` + ``meta.json``;
* the Multi-view Pouring naming: ``<name>_view<k>.mov`` (or ``.mp4``) side by side, no labels.

Hidden entries (``.*``, e.g. write_demo's temp dirs) are ignored. Sequences are sorted by name.
Views must be numbered 0, 1, ... without gaps, and a sequence needs ``min_views`` of them.

Frame counts come from the container (``CAP_PROP_FRAME_COUNT``) when the dataset is built, which
is cheap but not exact: a variable-frame-rate .mov reports duration x nominal fps. Decoding a view
verifies its count; a mismatch warns and the decoded count wins, so :meth:`MultiViewVideos.length`
can change once a view is decoded. :meth:`MultiViewVideos.views` decodes all views of a sequence
first and so always returns views of equal length.

Decoding is :func:`atnet_rl.data.video_decode.decode_video`, the path the expert video and the
expert reward take too: each frame is squared (``crop``) and resized as it is read.

Examples:
    >>> ds = MultiViewVideos("runs/ddpg_pour/default/demos", split="train")  # doctest: +SKIP
    >>> ds.frames(0, view=1).shape  # doctest: +SKIP
    torch.Size([100, 64, 64, 3])
"""

from __future__ import annotations

import os
import re
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch

from atnet_rl.data.demo_format import LABELS_FILE, META_FILE, read_labels, read_meta

# The decoding path every video that reaches an embedding shares; re-exported from here too.
from atnet_rl.data.video_decode import CropMode, decode_video, read_video, square_frame

__all__ = ["CropMode", "FrameCache", "MultiViewVideos", "frames_to_tensor", "read_video",
           "square_frame"]

_VIDEO_EXT = r"(?:mp4|mov|avi|mkv)"
_DIR_VIEW = re.compile(rf"view(\d+)\.{_VIDEO_EXT}", re.IGNORECASE)
_FLAT_VIEW = re.compile(rf"(.+)_view(\d+)\.{_VIDEO_EXT}", re.IGNORECASE)

def frames_to_tensor(frames: torch.Tensor | np.ndarray) -> torch.Tensor:
    """uint8 images ``[..., H, W, 3]`` -> float32 ``[..., 3, H, W]`` in [0, 1].

    Examples:
        >>> frames_to_tensor(torch.full((2, 4, 4, 3), 255, dtype=torch.uint8)).shape
        torch.Size([2, 3, 4, 4])
    """
    frames = torch.as_tensor(frames)
    if frames.dtype != torch.uint8 or frames.ndim < 3 or frames.shape[-1] != 3:
        raise ValueError(
            f"expected uint8 images [..., H, W, 3], got {frames.dtype} {tuple(frames.shape)}"
        )
    return frames.movedim(-1, -3).float().div_(255.0)


def _frame_count(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise ValueError(f"{path}: OpenCV cannot open this video (corrupt or truncated?)")
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if count <= 0:  # some containers do not store it: count by grabbing
            count = 0
            while cap.grab():
                count += 1
    finally:
        cap.release()
    if count == 0:
        raise ValueError(f"{path}: the video holds no frames (corrupt or empty)")
    return count


@dataclass
class _Sequence:
    name: str
    paths: list[Path]
    counts: list[int]
    labels_path: Path | None
    meta_path: Path | None
    labels: dict[str, torch.Tensor] | None = None


@dataclass
class _Found:
    """What discovery saw of one sequence before it is checked."""

    location: Path
    views: dict[int, Path] = field(default_factory=dict)
    labels_path: Path | None = None
    meta_path: Path | None = None
    errors: list[str] = field(default_factory=list)

    def add_view(self, view: int, path: Path) -> None:
        if view in self.views:
            self.errors.append(f"{path}: view{view} is given twice (also {self.views[view]})")
        self.views[view] = path


class FrameCache:
    """LRU cache of uint8 tensors whose summed ``nbytes`` never exceeds ``max_bytes``.

    An item larger than ``max_bytes`` is not stored. ``hits`` and ``misses`` count lookups.

    Examples:
        >>> cache = FrameCache(max_bytes=8)
        >>> cache.put("a", torch.zeros(6, dtype=torch.uint8))
        >>> cache.put("b", torch.zeros(4, dtype=torch.uint8))
        >>> cache.get("a") is None, cache.nbytes
        (True, 4)
    """

    def __init__(self, max_bytes: int):
        if max_bytes < 0:
            raise ValueError(f"cache max_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self.nbytes = 0
        self.hits = 0
        self.misses = 0
        self._items: OrderedDict[Any, torch.Tensor] = OrderedDict()

    def __len__(self) -> int:
        return len(self._items)

    def get(self, key: Any) -> torch.Tensor | None:
        item = self._items.get(key)
        if item is None:
            self.misses += 1
            return None
        self.hits += 1
        self._items.move_to_end(key)
        return item

    def put(self, key: Any, value: torch.Tensor) -> None:
        if key in self._items:
            self.nbytes -= self._items.pop(key).nbytes
        size = value.nbytes
        if size > self.max_bytes:
            return
        while self.nbytes + size > self.max_bytes:
            self.nbytes -= self._items.popitem(last=False)[1].nbytes
        self._items[key] = value
        self.nbytes += size


class MultiViewVideos:
    """A split of synchronised multi-view videos: names, lengths, frames, labels, meta.

    Views of a sequence are trimmed to the shortest one; a sequence whose views differ by more
    than ``max_length_diff`` frames is dropped with a warning. Labels are trimmed
    the same way. Decoded frames (RGB, squared and resized to ``image_size``) are kept in an LRU
    cache of at most ``cache_bytes`` bytes (per process: DataLoader workers each hold their own).

    Args:
        root: dataset root (see the module docstring for the layouts).
        split: sub-folder such as ``"train"``, ``"val"``, ``"test"``, ``"test_unseen"``; None reads
            ``root`` itself.
        image_size: side of the square frames returned.
        max_length_diff: largest allowed difference between the view lengths of one sequence.
        cache_bytes: bound on the decoded frames kept in memory.
        on_error: ``"raise"``: a bad sequence (unopenable video, missing view, bad labels.csv)
            raises ValueError naming the file; ``"skip"``: it is left out with a warning. This
            applies to what is found when the dataset is built; damage that only decoding reveals
            always raises. A split with no sequences always raises.
        crop: how non-square frames become square, see :func:`square_frame`.
        side_pad: the black padding of ``crop="center"``.
        min_views: fewest views a sequence must have (time-contrastive training needs two).

    Examples:
        >>> ds = MultiViewVideos("data/pouring", split="val", image_size=299)  # doctest: +SKIP
        >>> len(ds), ds.names[0], ds.num_views(0), ds.length(0)  # doctest: +SKIP
        (6, 'juice_to_cup1_real', 2, 412)
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str | None = None,
        image_size: int = 64,
        max_length_diff: int = 100,
        cache_bytes: int = 2**30,
        on_error: Literal["raise", "skip"] = "raise",
        crop: CropMode = "center",
        side_pad: int = 200,
        min_views: int = 2,
    ):
        if on_error not in ("raise", "skip"):
            raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
        if crop not in ("center", "pad", "stretch"):
            raise ValueError(f"crop must be 'center', 'pad' or 'stretch', got {crop!r}")
        if image_size <= 0:
            raise ValueError(f"image_size must be positive, got {image_size}")
        self.root = Path(root)
        self.split = split
        self.image_size = int(image_size)
        self.max_length_diff = int(max_length_diff)
        self.on_error = on_error
        self.crop: CropMode = crop
        self.side_pad = int(side_pad)
        self.min_views = int(min_views)
        self.cache = FrameCache(cache_bytes)
        self._sequences = self._discover()

    # -- discovery ------------------------------------------------------------------------------

    def _folders(self) -> list[Path]:
        base = [self.root, self.root / "videos"]
        candidates = base if self.split is None else [p / self.split for p in base]
        folders = [p for p in candidates if p.is_dir()]
        if not folders:
            raise FileNotFoundError(
                f"no dataset folder: none of {', '.join(str(p) for p in candidates)} exists"
            )
        return folders

    def _discover(self) -> list[_Sequence]:
        found: dict[str, _Found] = {}
        folders = self._folders()
        for folder in folders:
            for entry in sorted(folder.iterdir()):
                if entry.name.startswith("."):
                    continue
                if entry.is_dir():
                    files = sorted(entry.iterdir())
                    views = [(m, f) for f in files if (m := _DIR_VIEW.fullmatch(f.name))]
                    labels, meta = entry / LABELS_FILE, entry / META_FILE
                    if not views and not (labels.exists() or meta.exists()):
                        continue  # an unrelated folder (e.g. videos/ beside the splits)
                    record = found.setdefault(entry.name, _Found(entry))
                    if record.views or record.labels_path or record.meta_path:
                        record.errors.append(f"{entry}: sequence {entry.name!r} appears twice")
                    record.labels_path = labels if labels.exists() else None
                    record.meta_path = meta if meta.exists() else None
                    for match, file in views:
                        record.add_view(int(match.group(1)), file)
                elif match := _FLAT_VIEW.fullmatch(entry.name):
                    location = folder / f"{match.group(1)}_view*"
                    record = found.setdefault(match.group(1), _Found(location))
                    record.add_view(int(match.group(2)), entry)
        sequences, problems = [], []
        for name in sorted(found):
            record = found[name]
            try:
                if record.errors:
                    raise ValueError(record.errors[0])
                sequence = self._check_sequence(name, record)
            except ValueError as err:
                problems.append(str(err))
                continue
            if sequence is not None:
                sequences.append(sequence)
        for problem in problems:
            if self.on_error == "raise":
                raise ValueError(problem)
            warnings.warn(f"skipping: {problem}", stacklevel=3)
        if not sequences:
            raise ValueError(
                f"no usable sequences in {', '.join(str(f) for f in folders)} (expected "
                "<name>/view<k>.mp4 demo folders or <name>_view<k>.mov|mp4 files)"
            )
        return sequences

    def _check_sequence(self, name: str, record: _Found) -> _Sequence | None:
        views, labels_path = record.views, record.labels_path
        where = f"{record.location} (sequence {name!r})"
        present = ", ".join(p.name for _, p in sorted(views.items())) or "no view files"
        missing = [k for k in range(max(views, default=-1) + 1) if k not in views]
        if missing:
            raise ValueError(f"{where}: missing view{missing[0]} (found {present})")
        if len(views) < self.min_views:
            raise ValueError(
                f"{where}: has {len(views)} view(s) ({present}), at least {self.min_views} needed"
            )
        paths = [views[k] for k in range(len(views))]
        counts = [_frame_count(p) for p in paths]
        if max(counts) - min(counts) > self.max_length_diff:
            lengths = ", ".join(f"{p.name}: {c}" for p, c in zip(paths, counts, strict=True))
            warnings.warn(
                f"dropping {where}: view lengths differ by more than {self.max_length_diff} "
                f"frames ({lengths})",
                stacklevel=4,
            )
            return None
        sequence = _Sequence(name, paths, counts, labels_path, record.meta_path)
        if labels_path is not None:
            sequence.labels = read_labels(labels_path)
            rows = min((len(v) for v in sequence.labels.values()), default=min(counts))
            if rows < min(counts):
                raise ValueError(
                    f"{labels_path}: has {rows} label rows, the views have {min(counts)} frames"
                )
        return sequence

    # -- access ---------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._sequences)

    @property
    def names(self) -> list[str]:
        return [s.name for s in self._sequences]

    def _sequence(self, index: int) -> _Sequence:
        if not -len(self) <= index < len(self):
            raise IndexError(f"sequence index {index} out of range for {len(self)} sequences")
        return self._sequences[index]

    def num_views(self, index: int) -> int:
        return len(self._sequence(index).paths)

    def length(self, index: int) -> int:
        """Frames per view after trimming to the shortest view (exact once all are decoded)."""
        return min(self._sequence(index).counts)

    def view_paths(self, index: int) -> list[Path]:
        return list(self._sequence(index).paths)

    def frames(self, index: int, view: int) -> torch.Tensor:
        """uint8 ``[length(index), image_size, image_size, 3]`` RGB frames of one view.

        The tensor shares memory with the cache: copy it before modifying it in place.
        """
        sequence = self._sequence(index)
        if not 0 <= view < len(sequence.paths):
            raise IndexError(
                f"sequence {sequence.name!r} has {len(sequence.paths)} views, asked for {view}"
            )
        key = (index % len(self), view)
        frames = self.cache.get(key)
        if frames is None:
            frames = self._decode(sequence, view)
            self.cache.put(key, frames)
        return frames[: self.length(index)]

    def views(self, index: int) -> list[torch.Tensor]:
        """All views of a sequence as uint8 ``[T, S, S, 3]``, decoded first so T is exact."""
        decoded = [self.frames(index, v) for v in range(self.num_views(index))]
        return [f[: self.length(index)] for f in decoded]

    def sequence_tensors(self, index: int) -> list[torch.Tensor]:
        """All views as float ``[T, 3, S, S]`` in [0, 1], ready for an embedding net."""
        return [frames_to_tensor(f) for f in self.views(index)]

    def labels(self, index: int) -> dict[str, torch.Tensor] | None:
        """``{attr: LongTensor [length]}`` from labels.csv, or None if the sequence has none."""
        labels = self._sequence(index).labels
        if labels is None:
            return None
        return {attr: values[: self.length(index)] for attr, values in labels.items()}

    def meta(self, index: int) -> dict[str, Any]:
        """The sequence's meta.json as a dict, ``{}`` when it has none."""
        path = self._sequence(index).meta_path
        return read_meta(path) if path is not None else {}

    def _decode(self, sequence: _Sequence, view: int) -> torch.Tensor:
        path = sequence.paths[view]
        frames, _ = decode_video(path, self.image_size, self.crop, self.side_pad)
        expected = sequence.counts[view]
        if len(frames) != expected:
            warnings.warn(
                f"{path}: the container reports {expected} frames, decoding gave {len(frames)}; "
                "using the decoded count",
                stacklevel=3,
            )
            sequence.counts[view] = len(frames)
            if max(sequence.counts) - min(sequence.counts) > self.max_length_diff:
                raise ValueError(
                    f"{path}: decoded only {len(frames)} of {expected} frames, now the views of "
                    f"{sequence.name!r} differ by more than {self.max_length_diff} frames "
                    f"({sequence.counts}); the video is probably corrupt"
                )
        return torch.from_numpy(frames)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(root={str(self.root)!r}, split={self.split!r}, "
            f"sequences={len(self)}, image_size={self.image_size})"
        )

