"""The one decoding path of every video that reaches an embedding, and its frame-rate resampling.

The dataset reader (:class:`atnet_rl.data.MultiViewVideos`), the expert video
(:func:`atnet_rl.agents.load_expert_video`) and
:meth:`atnet_rl.transforms.ExpertAlignmentReward.from_video` all call :func:`decode_video`, so an
embedding trained through the reader sees at reward time the pixels it was trained on. Frames are
decoded one at a time with OpenCV and each is squared (:func:`square_frame`) and resized as soon
as it is read, so memory holds the output frames and one full-size frame, whatever the length and
resolution of the input (a minute of 1080p at 30 fps is 10 GiB of full frames, 22 MiB at 64 px).

Resampling in time (``target_fps``): output frame ``k`` shows time ``k / target_fps`` and is the
source frame nearest to it, ``floor(k * fps / target_fps + 1/2)``; frames are dropped when the
video is faster than the target, repeated when it is slower, and the output ends with the video.
The source rate is ``fps`` when given, else the container's; a container that reports none (a
variable-frame-rate video without an average, or OpenCV's fallback to the stream's time base) is
an error asking for ``fps``.

Examples:
    >>> import tempfile, os, cv2
    >>> path = os.path.join(tempfile.mkdtemp(), "clip.mp4")
    >>> writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (96, 64))
    >>> for i in range(30):
    ...     _ = writer.write(np.full((64, 96, 3), 8 * i, np.uint8))
    >>> writer.release()
    >>> frames, timing = decode_video(path, 32, target_fps=20)
    >>> frames.shape, timing.source_indices[:4].tolist()
    ((20, 32, 32, 3), [0, 2, 3, 5])
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

CropMode = Literal["center", "pad", "stretch"]

# A container "frame rate" at or above this is OpenCV's fallback to the stream's time base (1000
# for millisecond time stamps, 90000 for MPEG ones, ...), which a stream without one reports.
MAX_FPS = 1000.0
# Output frames allocated at once when the container's frame count is missing or implausible.
_CHUNK_FRAMES = 256


def square_frame(
    frame: np.ndarray, image_size: int, crop: CropMode = "center", side_pad: int = 200
) -> np.ndarray:
    """Make one ``[H, W, 3]`` frame square and resize it to ``image_size``.

    ``crop="center"`` is the TCN evaluation preprocessing: pad ``side_pad`` black pixels left and
    right, crop the centred square of side ``min(H, W + 2 * side_pad)``, resize. For landscape
    video the padding never reaches the crop, so it is a plain centre crop. ``"pad"`` pads the
    short side to a square (keeps all content); ``"stretch"`` just resizes. Square frames come
    out the same in every mode. Downscaling uses area interpolation. Every step treats the three
    channels alike, so the result is the same for RGB and BGR input.
    """
    height, width = frame.shape[:2]
    if crop == "center":
        side = min(height, width + 2 * side_pad)
        if side > width:  # the crop reaches into the padding (portrait video)
            frame = cv2.copyMakeBorder(frame, 0, 0, side_pad, side_pad, cv2.BORDER_CONSTANT)
            width += 2 * side_pad
        top, left = (height - side) // 2, (width - side) // 2
        frame = frame[top : top + side, left : left + side]
    elif crop == "pad":
        side = max(height, width)
        top, left = (side - height) // 2, (side - width) // 2
        frame = cv2.copyMakeBorder(
            frame, top, side - height - top, left, side - width - left, cv2.BORDER_CONSTANT
        )
    elif crop != "stretch":
        raise ValueError(f"crop must be 'center', 'pad' or 'stretch', got {crop!r}")
    if frame.shape[0] == image_size and frame.shape[1] == image_size:
        return frame
    shrink = frame.shape[0] > image_size
    interpolation = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return cv2.resize(frame, (image_size, image_size), interpolation=interpolation)


def crop_region(height: int, width: int, crop: CropMode, side_pad: int = 200) -> tuple[int, int]:
    """``(h, w)`` of the part of an ``H x W`` frame that :func:`square_frame` resizes.

    Below ``image_size`` on either side, the network would see an upscaled, blurred frame.
    """
    if crop == "center":
        side = min(height, width + 2 * side_pad)
        return side, side
    if crop == "pad":
        side = max(height, width)
        return side, side
    if crop == "stretch":
        return height, width
    raise ValueError(f"crop must be 'center', 'pad' or 'stretch', got {crop!r}")


@dataclass(frozen=True)
class VideoTiming:
    """Where in the source video the decoded frames come from.

    Attributes:
        path: the video file.
        source_frames: frames the file decoded to.
        fps: the source frame rate used (``fps`` given, else the container's); None when it was
            not needed and the container reports none.
        fps_given: whether ``fps`` came from the caller rather than the container.
        target_fps: the rate the frames were resampled to; None: every frame kept.
        source_indices: int64 ``[T]``, the source frame of each output frame.
    """

    path: Path
    source_frames: int
    fps: float | None
    fps_given: bool
    target_fps: float | None
    source_indices: np.ndarray

    @property
    def frames(self) -> int:
        return len(self.source_indices)

    def describe(self, used: int | None = None) -> str:
        """One line for a report: rates, counts, and the source span of the first ``used`` frames.

        Examples:
            >>> VideoTiming(Path("pour.mov"), 120, 30.0, False, 20.0,
            ...             np.arange(80) * 3 // 2).describe(used=41)
            'pour.mov: 120 frames at 30 fps (container), 4.00 s; resampled to 20 fps: 80 frames; 41 used: source frames 0-60 (0.00-2.00 s)'
        """  # noqa: E501
        if self.fps is None:
            text = f"{self.path}: {self.source_frames} frames (frame rate unknown)"
        else:
            origin = "given" if self.fps_given else "container"
            text = (
                f"{self.path}: {self.source_frames} frames at {self.fps:g} fps ({origin}), "
                f"{self.source_frames / self.fps:.2f} s"
            )
        if self.target_fps is not None:
            text += f"; resampled to {self.target_fps:g} fps: {self.frames} frames"
        used = self.frames if used is None else max(1, min(int(used), self.frames))
        first, last = int(self.source_indices[0]), int(self.source_indices[used - 1])
        text += f"; {used} used: source frames {first}-{last}"
        if self.fps is not None:
            text += f" ({first / self.fps:.2f}-{last / self.fps:.2f} s)"
        return text


def _checked_rate(value: float, path: Path, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{path}: {what} must be a number of frames per second, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{path}: {what} must be a positive frame rate, got {value!r}")
    return float(value)


def _open(path: str | os.PathLike) -> tuple[Path, cv2.VideoCapture]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: video does not exist")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise ValueError(f"{path}: OpenCV cannot open this video (corrupt or truncated?)")
    return path, cap


def _frames(
    cap: cv2.VideoCapture, keep: Callable[[int], int], decoded: list[int]
) -> Iterator[tuple[int, int, np.ndarray]]:
    """``(index, copies, BGR frame)`` for every source frame that ``keep(index)`` wants.

    A frame nobody wants (``copies == 0``) is only grabbed (decoded, never converted to BGR),
    and the BGR buffer is reused from frame to frame, so a long video costs one full-size frame
    of memory. ``decoded[0]`` counts the frames the file held once the iteration ends.
    """
    buffer = None
    index = 0
    while True:
        copies = keep(index)
        if copies == 0:
            if not cap.grab():
                break
        else:
            ok, buffer = cap.read(buffer)
            if not ok:
                break
            yield index, copies, buffer
        index += 1
    decoded[0] = index


def read_video(
    path: str | os.PathLike, transform: Callable[[np.ndarray], np.ndarray] | None = None
) -> np.ndarray:
    """Every frame of a video file as ``uint8 [T, H, W, 3]`` RGB, at full size unless transformed.

    For frames that reach an embedding use :func:`decode_video`, which crops and resizes them as
    they are read and so never holds the full-size video.

    Args:
        path: the video file.
        transform: applied to each RGB frame as it is decoded.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: OpenCV cannot open it, or no frame decodes; the message names the file.
    """
    path, cap = _open(path)
    frames: list[np.ndarray] = []
    try:
        for _, _, frame in _frames(cap, lambda _: 1, [0]):
            rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            frames.append(rgb if transform is None else transform(rgb))
    finally:
        cap.release()
    if not frames:
        raise ValueError(f"{path}: no frame could be decoded (empty or corrupt video?)")
    return np.stack(frames)


class _Growing:
    """uint8 ``[T, H, W, 3]`` frames appended one at a time into one preallocated array."""

    def __init__(self, expected: int, shape: tuple[int, ...]):
        self.shape = shape
        self.array = np.empty((max(1, expected), *self.shape), np.uint8)
        self.count = 0

    def slot(self) -> np.ndarray:
        if self.count == len(self.array):
            grown = np.empty((len(self.array) + max(_CHUNK_FRAMES, len(self.array) // 2),
                              *self.shape), np.uint8)
            grown[: self.count] = self.array
            self.array = grown
        self.count += 1
        return self.array[self.count - 1]

    def result(self) -> np.ndarray:
        # Untouched preallocated pages were never resident; a copy only when much is unused.
        if self.count < 0.9 * len(self.array):
            return self.array[: self.count].copy()
        return self.array[: self.count]


def decode_video(
    path: str | os.PathLike,
    image_size: int | None,
    crop: CropMode = "center",
    side_pad: int = 200,
    *,
    fps: float | None = None,
    target_fps: float | None = None,
    allow_upscale: bool = True,
) -> tuple[np.ndarray, VideoTiming]:
    """A video's frames as the embedding takes them: ``uint8 [T, S, S, 3]`` RGB, ``S = image_size``.

    Args:
        path: the video file.
        image_size: side of the square output frames; None keeps every frame as it is (full
            size, not squared: for small videos only).
        crop: how a non-square frame becomes square (:func:`square_frame`).
        side_pad: the black padding of ``crop="center"``.
        fps: the source frame rate, overriding the container's (which can be wrong or missing).
        target_fps: resample in time to this rate (see the module docstring); None keeps every
            frame.
        allow_upscale: False makes frames whose crop is smaller than ``image_size`` an error
            instead of upscaling them (the dataset reader keeps its old leniency).

    Returns:
        The frames and their :class:`VideoTiming`.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: naming the file: OpenCV cannot open it or no frame decodes; ``fps`` or
            ``target_fps`` is not a positive number; resampling needs the source rate and the
            container reports none; frames smaller than the crop with ``allow_upscale=False``.
    """
    path = Path(path)
    if image_size is not None and image_size <= 0:
        raise ValueError(f"{path}: image_size must be positive, got {image_size}")
    crop_region(1, 1, crop)  # validates the mode before any decoding
    if fps is not None:
        fps = _checked_rate(fps, path, "fps (the video's frame rate)")
    if target_fps is not None:
        target_fps = _checked_rate(target_fps, path, "target_fps (the rate to resample to)")
    path, cap = _open(path)
    try:
        reported = cap.get(cv2.CAP_PROP_FPS)
        container_fps = reported if math.isfinite(reported) and 0 < reported < MAX_FPS else None
        rate = fps if fps is not None else container_fps
        if target_fps is not None and rate is None:
            raise ValueError(
                f"{path}: the container reports no frame rate (OpenCV reads {reported:g}), as a "
                "variable-frame-rate video may; resampling to the env's rate needs it: pass the "
                "video's frames per second (expert.fps=30 in the recipe, fps=30 in Python) or "
                "re-encode it at a constant rate"
            )
        if target_fps is None or rate is None:

            def source_index(k: int) -> int:
                return k

        else:
            step = rate / target_fps

            def source_index(k: int) -> int:
                return math.floor(k * step + 0.5)

        expected = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if target_fps is not None and rate is not None and expected > 0:
            expected = math.floor((expected - 1) * target_fps / rate) + 1
        if not 0 < expected <= 1 << 16:
            expected = _CHUNK_FRAMES
        out: _Growing | None = None
        indices: list[int] = []
        wanted = [0]  # the next output frame k

        def keep(i: int) -> int:
            k = wanted[0]
            while source_index(k) == i:
                k += 1
            copies = k - wanted[0]
            wanted[0] = k
            return copies

        decoded = [0]
        for index, copies, frame in _frames(cap, keep, decoded):
            if not indices and image_size is not None and not allow_upscale:
                height, width = frame.shape[:2]
                region = crop_region(height, width, crop, side_pad)
                if min(region) < image_size:
                    raise ValueError(
                        f"{path}: frames are {width}x{height} px; the {crop!r} crop is "
                        f"{region[1]}x{region[0]} px, smaller than the {image_size}x{image_size} "
                        "px the embedding takes, so the network would see an upscaled, blurred "
                        "frame: use a higher-resolution video or an embedding of a smaller size"
                    )
            small = frame if image_size is None else square_frame(frame, image_size, crop, side_pad)
            if out is None:
                out = _Growing(expected, small.shape)
            first = out.slot()
            cv2.cvtColor(small, cv2.COLOR_BGR2RGB, dst=first)
            for _ in range(copies - 1):
                out.slot()[...] = first
            indices += [index] * copies
    finally:
        cap.release()
    if out is None:
        raise ValueError(f"{path}: no frame could be decoded (empty or corrupt video?)")
    timing = VideoTiming(
        path=path,
        source_frames=decoded[0],
        fps=rate,
        fps_given=fps is not None,
        target_fps=target_fps,
        source_indices=np.asarray(indices, dtype=np.int64),
    )
    return out.result(), timing
