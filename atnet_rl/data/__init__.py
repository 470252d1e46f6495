"""Multi-view demo videos: the on-disk format, reading, time-contrastive batching, augmentation.

Examples:
    >>> from atnet_rl.data import MultiViewVideos, TimeContrastiveSampler
    >>> ds = MultiViewVideos("runs/demos", split="train", image_size=64)  # doctest: +SKIP
    >>> batch = next(iter(TimeContrastiveSampler(ds, sequences_per_batch=2)))  # doctest: +SKIP
"""

from atnet_rl.data.augment import TCNAugmentation
from atnet_rl.data.demo_format import demo_exists, read_labels, read_meta, view_file, write_demo
from atnet_rl.data.sampler import TimeContrastiveSampler
from atnet_rl.data.splits import open_split
from atnet_rl.data.videos import (
    FrameCache,
    MultiViewVideos,
    frames_to_tensor,
    read_video,
    square_frame,
)

__all__ = [
    "FrameCache",
    "MultiViewVideos",
    "TCNAugmentation",
    "TimeContrastiveSampler",
    "demo_exists",
    "frames_to_tensor",
    "open_split",
    "read_labels",
    "read_meta",
    "read_video",
    "square_frame",
    "view_file",
    "write_demo",
]
