"""Tests for atnet_rl.data: the demo format, the multi-view reader, the sampler, augmentation."""

from __future__ import annotations

import colorsys
import json
import os
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from atnet_rl.data import (
    FrameCache,
    MultiViewVideos,
    TCNAugmentation,
    TimeContrastiveSampler,
    demo_exists,
    frames_to_tensor,
    read_labels,
    read_meta,
    read_video,
    square_frame,
    write_demo,
)
from atnet_rl.data.augment import random_saturation, random_zoom
from atnet_rl.data.video_decode import crop_region, decode_video


def smooth_video(num_frames: int, size: int = 32, phase: float = 0.0) -> np.ndarray:
    """Smooth colour gradients moving over time: what a lossy codec keeps well."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    frames = []
    for t in range(num_frames):
        r = 128 + 90 * np.sin(xx / 8 + t / 5 + phase)
        g = 128 + 90 * np.cos(yy / 9 - t / 7 + phase)
        b = np.full_like(r, 40 + 4 * t % 180)
        frames.append(np.stack([r, g, b], -1))
    return np.stack(frames).astype(np.uint8)


def contact_labels(num_frames: int) -> list[dict[str, int]]:
    return [{"contact": int(t >= num_frames // 2), "angle": t % 3} for t in range(num_frames)]


class InterruptingRow(Mapping):
    """A label row that raises KeyboardInterrupt once it has been read a given number of times."""

    def __init__(self, row: dict[str, int], reads_before_interrupt: int):
        self.row, self.reads_left = row, reads_before_interrupt

    def __getitem__(self, key: str) -> int:
        if self.reads_left == 0:
            raise KeyboardInterrupt
        self.reads_left -= 1
        return self.row[key]

    def __iter__(self):
        return iter(self.row)

    def __len__(self) -> int:
        return len(self.row)


def leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir())


def test_write_demo_files_meta_and_labels(tmp_path):
    views = [smooth_video(12), smooth_video(12, phase=1.0)]
    path = write_demo(tmp_path / "demo0", views, contact_labels(12), {"seed": 3}, fps=15.0)
    assert path == tmp_path / "demo0"
    assert demo_exists(path)
    assert leftovers(tmp_path) == ["demo0"]
    assert leftovers(path) == ["labels.csv", "meta.json", "view0.mp4", "view1.mp4"]
    meta = read_meta(path / "meta.json")
    assert meta == {
        "seed": 3, "num_views": 2, "num_frames": 12, "view_num_frames": [12, 12], "fps": 15.0,
        "image_size": [32, 32], "views": ["view0.mp4", "view1.mp4"],
    }
    lines = (path / "labels.csv").read_text().splitlines()
    assert lines[0] == "frame,contact,angle"
    assert lines[1:3] == ["0,0,0", "1,0,1"]
    labels = read_labels(path / "labels.csv")
    assert labels["contact"].tolist() == [0] * 6 + [1] * 6
    assert labels["angle"].tolist() == [t % 3 for t in range(12)]


def test_demo_exists_false_for_incomplete(tmp_path):
    path = write_demo(tmp_path / "d", [smooth_video(4)] * 2, [{}] * 4, {})
    assert demo_exists(path)
    assert not demo_exists(tmp_path / "missing")
    os.remove(path / "view1.mp4")
    assert not demo_exists(path)
    path = write_demo(tmp_path / "e", [smooth_video(4)], [{}] * 4, {})
    (path / "meta.json").write_text("{not json")
    assert not demo_exists(path)


@pytest.mark.parametrize(
    "views, labels, match",
    [
        ([smooth_video(4), smooth_video(4), smooth_video(4).astype(np.float32)], [{}] * 4,
         r"views\[2\] must have dtype uint8, got float32"),
        ([smooth_video(4)[..., :1]], [{}] * 4, r"views\[0\] must have shape \[T, H, W, 3\]"),
        ([smooth_video(4)[0]], [{}] * 4, r"views\[0\] must have shape"),
        ([smooth_video(4), smooth_video(4, size=16)], [{}] * 4, r"views\[1\] has image size"),
        ([], [], "non-empty sequence"),
        ([smooth_video(4)], [{}] * 3, r"one mapping per frame \(4 frames.*got 3 rows"),
        ([smooth_video(2)], [{"a": 1}, {"b": 1}], r"labels\[1\] has keys \['b'\]"),
        ([smooth_video(2)], [{"a": 1}, {"a": 1.5}], r"labels\[1\]\['a'\] must be an int"),
        ([smooth_video(2)], [{"frame": 1}] * 2, r"attribute 'frame' must be"),
    ],
)
def test_write_demo_rejects_bad_input_and_leaves_nothing(tmp_path, views, labels, match):
    with pytest.raises(ValueError, match=match):
        write_demo(tmp_path / "demo", views, labels, {})
    assert leftovers(tmp_path) == []


def test_write_demo_rejects_bad_fps(tmp_path):
    for fps in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="fps must be a positive finite number"):
            write_demo(tmp_path / "demo", [smooth_video(2)], [{}] * 2, {}, fps=fps)
    assert leftovers(tmp_path) == []


def test_write_demo_interrupted_mid_write_leaves_nothing(tmp_path):
    class Unserialisable:
        pass

    with pytest.raises(ValueError, match="JSON-serialisable"):
        write_demo(tmp_path / "demo", [smooth_video(4)], [{}] * 4, {"x": Unserialisable()})
    assert leftovers(tmp_path) == []
    # Ctrl-C while labels.csv is being written (after both videos): the temp dir is removed.
    labels = contact_labels(4)
    labels[3] = InterruptingRow(labels[3], reads_before_interrupt=len(labels[3]))
    with pytest.raises(KeyboardInterrupt):
        write_demo(tmp_path / "demo", [smooth_video(4)] * 2, labels, {})
    assert leftovers(tmp_path) == []


def test_write_demo_replaces_existing_demo_and_protects_other_dirs(tmp_path):
    write_demo(tmp_path / "d", [smooth_video(4)] * 2, [{}] * 4, {"version": 1})
    # A failed rewrite keeps the old demo intact.
    with pytest.raises(ValueError):
        write_demo(tmp_path / "d", [smooth_video(4)], [{}] * 5, {"version": 2})
    assert read_meta(tmp_path / "d" / "meta.json")["version"] == 1
    write_demo(tmp_path / "d", [smooth_video(6)], [{}] * 6, {"version": 2})
    assert read_meta(tmp_path / "d" / "meta.json")["version"] == 2
    assert leftovers(tmp_path / "d") == ["labels.csv", "meta.json", "view0.mp4"]
    assert leftovers(tmp_path) == ["d"]
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not a demo directory"):
        write_demo(tmp_path / "notes", [smooth_video(4)], [{}] * 4, {})
    assert (tmp_path / "notes" / "keep.txt").read_text() == "mine"


def test_write_demo_rejects_contradicting_reserved_meta(tmp_path):
    with pytest.raises(ValueError, match=r"meta\['num_views'\] = 3 contradicts"):
        write_demo(tmp_path / "d", [smooth_video(4)], [{}] * 4, {"num_views": 3})
    path = write_demo(tmp_path / "d", [smooth_video(4)], [{}] * 4, {"num_views": 1})
    assert json.loads((path / "meta.json").read_text())["num_views"] == 1


@pytest.mark.parametrize(
    "text, match",
    [
        ("frame,a\n0,1\n1,x\n", r"labels.csv:3: fields must be ints"),
        ("frame,a\n0,1\n2,0\n", r"labels.csv:3: expected frame 1, got 2"),
        ("frame,a\n0,1,2\n", r"labels.csv:2: expected 2 fields"),
        ("t,a\n0,1\n", r"labels.csv:1: expected a header"),
        ("", r"labels.csv:1: expected a header"),
    ],
)
def test_read_labels_names_file_and_line(tmp_path, text, match):
    path = tmp_path / "labels.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_labels(path)


# -- MultiViewVideos ------------------------------------------------------------------------------


def write_cv2_video(path: Path, frames_rgb: np.ndarray, fps: float = 30.0) -> None:
    """Write a video the way a user's own tools might: plain OpenCV, no write_demo."""
    height, width = frames_rgb.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    for frame in frames_rgb:
        writer.write(np.ascontiguousarray(frame[..., ::-1]))
    writer.release()


def mean_abs_error(decoded: torch.Tensor, original: np.ndarray) -> float:
    return float(np.abs(decoded.numpy().astype(np.int64) - original.astype(np.int64)).mean())


# mp4v on smooth 32 px gradients: about 3 grey levels of mean absolute error (measured).
CODEC_TOLERANCE = 6.0


def test_round_trip_frames_labels_meta(tmp_path):
    views = [smooth_video(10), smooth_video(10, phase=2.0)]
    write_demo(tmp_path / "train" / "demo0", views, contact_labels(10), {"seed": 7})
    ds = MultiViewVideos(tmp_path, split="train", image_size=32)
    assert len(ds) == 1 and ds.names == ["demo0"]
    assert ds.num_views(0) == 2 and ds.length(0) == 10
    for k in range(2):
        frames = ds.frames(0, k)
        assert frames.dtype == torch.uint8 and frames.shape == (10, 32, 32, 3)
        assert mean_abs_error(frames, views[k]) < CODEC_TOLERANCE
    # The two views are told apart (the codec error is far below their difference).
    assert mean_abs_error(ds.frames(0, 0), views[1]) > 4 * CODEC_TOLERANCE
    labels = ds.labels(0)
    assert set(labels) == {"contact", "angle"}
    assert labels["contact"].dtype == torch.long
    assert labels["contact"].tolist() == [0] * 5 + [1] * 5
    assert ds.meta(0)["seed"] == 7 and ds.meta(0)["num_views"] == 2
    tensors = ds.sequence_tensors(0)
    assert len(tensors) == 2 and tensors[0].shape == (10, 3, 32, 32)
    assert torch.equal(tensors[1], frames_to_tensor(ds.frames(0, 1)))


def test_resize_to_image_size(tmp_path):
    video = smooth_video(4, size=32)
    write_demo(tmp_path / "d", [video, video], [{}] * 4, {})
    ds = MultiViewVideos(tmp_path, image_size=16)
    expected = np.stack([cv2.resize(f, (16, 16), interpolation=cv2.INTER_AREA) for f in video])
    assert ds.frames(0, 1).shape == (4, 16, 16, 3)
    assert mean_abs_error(ds.frames(0, 1), expected) < CODEC_TOLERANCE


def test_tcn_naming_and_flat_layout_with_centre_crop(tmp_path):
    folder = tmp_path / "videos" / "val"
    folder.mkdir(parents=True)
    wide = smooth_video(6, size=48)[:, 8:40]  # [6, 32, 48, 3]: landscape like 1920x1080
    for k in range(2):
        write_cv2_video(folder / f"juice_to_cup1_real_view{k}.mov", wide)
    flat = tmp_path / "val"
    flat.mkdir()
    for k in range(2):
        write_cv2_video(flat / f"a_fake_view{k}.mp4", smooth_video(5))
    write_demo(tmp_path / "val" / "b_ours", [smooth_video(4)] * 2, [{"x": 1}] * 4, {})
    ds = MultiViewVideos(tmp_path, split="val", image_size=32)
    assert ds.names == ["a_fake", "b_ours", "juice_to_cup1_real"]
    assert [ds.length(i) for i in range(3)] == [5, 4, 6]
    assert ds.labels(0) is None and ds.meta(0) == {}
    assert ds.labels(1)["x"].tolist() == [1] * 4
    centre = wide[:, :, 8:40]  # the centred 32x32 square (the 200 px side padding is not reached)
    assert mean_abs_error(ds.frames(2, 0), centre) < CODEC_TOLERANCE
    padded = MultiViewVideos(tmp_path, split="val", image_size=32, crop="pad").frames(2, 0)
    # 32x48 padded to 48x48 then resized to 32: black bands of 8 * 32 / 48 rows, top and bottom.
    assert padded[:, :5].float().mean() < 2 and padded[:, -5:].float().mean() < 2
    assert padded[:, 6:-6].float().mean() > 60


@pytest.mark.parametrize("crop", ["center", "pad", "stretch"])
def test_reader_crops_as_the_full_frames_would_be_cropped(tmp_path, crop):
    # Frames are squared before the colour conversion now (cheaper on 1080p): every mode, the
    # portrait centre crop that reaches into the side padding included, gives the same pixels.
    portrait = smooth_video(5, size=48)[:, :, 12:36]  # [5, 48, 24, 3]
    for k in range(2):
        write_cv2_video(tmp_path / f"tall_view{k}.mp4", portrait)
    frames = MultiViewVideos(tmp_path, image_size=16, crop=crop, side_pad=8).frames(0, 0)
    full = read_video(tmp_path / "tall_view0.mp4")
    expected = np.stack([square_frame(f, 16, crop, side_pad=8) for f in full])
    assert np.array_equal(frames.numpy(), expected)
    region = crop_region(48, 24, crop, side_pad=8)
    assert region == {"center": (40, 40), "pad": (48, 48), "stretch": (48, 24)}[crop]
    kept, timing = decode_video(tmp_path / "tall_view0.mp4", None)  # no size: frames as they are
    assert np.array_equal(kept, full) and timing.source_indices.tolist() == list(range(5))


def test_square_frame_modes_exact():
    frame = np.arange(2 * 6 * 3, dtype=np.uint8).reshape(2, 6, 3)
    assert np.array_equal(square_frame(frame, 2, "center"), frame[:, 2:4])
    tall = np.full((6, 2, 3), 200, np.uint8)
    # Portrait: pad 1 px each side (side_pad=1), crop the centred 4x4 square of the 6x4 image.
    out = square_frame(tall, 4, "center", side_pad=1)
    assert out.shape == (4, 4, 3)
    assert (out[:, 0] == 0).all() and (out[:, 3] == 0).all() and (out[:, 1:3] == 200).all()
    padded = square_frame(np.full((2, 4, 3), 9, np.uint8), 4, "pad")
    assert (padded[0] == 0).all() and (padded[1:3] == 9).all() and (padded[3] == 0).all()
    assert square_frame(frame, 3, "stretch").shape == (3, 3, 3)


def test_views_trimmed_to_shortest_with_labels(tmp_path):
    views = [smooth_video(12), smooth_video(9)]
    write_demo(tmp_path / "d", views, contact_labels(12), {})
    ds = MultiViewVideos(tmp_path, image_size=32)
    assert ds.length(0) == 9
    assert ds.frames(0, 0).shape[0] == 9 and ds.frames(0, 1).shape[0] == 9
    assert ds.labels(0)["angle"].tolist() == [t % 3 for t in range(9)]


def test_length_difference_drops_sequence_with_warning(tmp_path):
    write_demo(tmp_path / "long_short", [smooth_video(12), smooth_video(5)], [{}] * 12, {})
    write_demo(tmp_path / "ok", [smooth_video(6), smooth_video(5)], [{}] * 6, {})
    with pytest.warns(UserWarning, match=r"dropping .*long_short \(sequence 'long_short'\): "
                                         r".*\(view0.mp4: 12, view1.mp4: 5\)"):
        ds = MultiViewVideos(tmp_path, image_size=32, max_length_diff=2)
    assert ds.names == ["ok"] and ds.length(0) == 5


def test_cache_never_exceeds_cap_and_counts_hits(tmp_path):
    for i in range(3):
        write_demo(tmp_path / f"d{i}", [smooth_video(8 + i), smooth_video(8 + i)], [{}] * (8 + i),
                   {})
    view_bytes = 9 * 32 * 32 * 3
    cap = int(2.5 * view_bytes)
    ds = MultiViewVideos(tmp_path, image_size=32, cache_bytes=cap)
    rng = np.random.default_rng(0)
    for _ in range(30):
        i, v = int(rng.integers(3)), int(rng.integers(2))
        first = ds.frames(i, v)
        assert ds.cache.nbytes <= cap
        assert ds.cache.nbytes == sum(t.nbytes for t in ds.cache._items.values())
        assert torch.equal(ds.frames(i, v), first)  # an immediate repeat is a hit
    assert ds.cache.hits >= 30 and ds.cache.misses >= 3
    assert MultiViewVideos(tmp_path, image_size=32, cache_bytes=100).frames(0, 0).shape[0] == 8


def test_frame_cache_lru_exact():
    cache = FrameCache(max_bytes=10)
    cache.put("a", torch.zeros(4, dtype=torch.uint8))
    cache.put("b", torch.zeros(4, dtype=torch.uint8))
    assert cache.get("a") is not None  # "b" is now the least recently used
    cache.put("c", torch.zeros(4, dtype=torch.uint8))
    assert cache.get("b") is None and cache.get("a") is not None and cache.nbytes == 8
    cache.put("huge", torch.zeros(11, dtype=torch.uint8))
    assert cache.get("huge") is None and cache.nbytes == 8
    assert (cache.hits, cache.misses) == (2, 2)


def test_missing_views_and_single_view(tmp_path):
    write_demo(tmp_path / "gap", [smooth_video(4)] * 3, [{}] * 4, {})
    os.remove(tmp_path / "gap" / "view1.mp4")
    missing = r"gap \(sequence 'gap'\): missing view1 \(found view0.mp4, view2.mp4\)"
    with pytest.raises(ValueError, match=missing):
        MultiViewVideos(tmp_path)
    write_demo(tmp_path / "gap", [smooth_video(4)], [{}] * 4, {})
    with pytest.raises(ValueError, match=r"'gap'.*1 view\(s\) \(view0.mp4\), at least 2"):
        MultiViewVideos(tmp_path)
    assert MultiViewVideos(tmp_path, min_views=1).num_views(0) == 1
    flat = tmp_path / "flat"
    flat.mkdir()
    write_cv2_video(flat / "pour_view1.mov", smooth_video(3))
    with pytest.raises(ValueError, match=r"flat/pour_view\* \(sequence 'pour'\): missing view0"):
        MultiViewVideos(flat)


def test_corrupt_and_truncated_videos_named(tmp_path):
    write_demo(tmp_path / "bad", [smooth_video(6)] * 2, [{}] * 6, {})
    view1 = tmp_path / "bad" / "view1.mp4"
    data = view1.read_bytes()
    view1.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"bad/view1.mp4: OpenCV cannot open"):
        MultiViewVideos(tmp_path)
    view1.write_bytes(b"not a video" * 50)
    with pytest.raises(ValueError, match=r"bad/view1.mp4: OpenCV cannot open"):
        MultiViewVideos(tmp_path)
    write_demo(tmp_path / "good", [smooth_video(6)] * 2, [{}] * 6, {})
    with pytest.warns(UserWarning, match=r"skipping: .*bad/view1.mp4"):
        ds = MultiViewVideos(tmp_path, on_error="skip")
    assert ds.names == ["good"]


def test_frame_count_verified_when_decoding(tmp_path):
    write_demo(tmp_path / "d", [smooth_video(30), smooth_video(30)], [{}] * 30, {})
    view1 = tmp_path / "d" / "view1.mp4"
    data = bytearray(view1.read_bytes())
    start, end = data.find(b"mdat") + 8, data.find(b"moov") - 4
    data[start + 200 : end] = np.random.default_rng(0).integers(0, 256, end - start - 200,
                                                                np.uint8).tobytes()
    view1.write_bytes(bytes(data))  # the container still says 30 frames; the stream is damaged
    ds = MultiViewVideos(tmp_path, image_size=32)
    assert ds.length(0) == 30
    with pytest.warns(UserWarning, match=r"view1.mp4: the container reports 30 frames, decoding"):
        views = ds.views(0)
    assert ds.length(0) < 30
    assert views[0].shape[0] == views[1].shape[0] == ds.length(0)
    strict = MultiViewVideos(tmp_path, image_size=32, max_length_diff=5)
    with pytest.raises(ValueError, match=r"view1.mp4: decoded only"), pytest.warns(UserWarning):
        strict.views(0)


def test_empty_and_missing_dataset_folders(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"train"):
        MultiViewVideos(tmp_path, split="train")
    (tmp_path / "train").mkdir()
    with pytest.raises(ValueError, match=r"no usable sequences in .*train"):
        MultiViewVideos(tmp_path, split="train")
    (tmp_path / "train" / ".d.tmp-123").mkdir()  # a write_demo in progress is not a sequence
    with pytest.raises(ValueError, match=r"no usable sequences"):
        MultiViewVideos(tmp_path, split="train")


def test_bad_labels_named_with_line(tmp_path):
    write_demo(tmp_path / "d", [smooth_video(4)] * 2, contact_labels(4), {})
    labels = tmp_path / "d" / "labels.csv"
    lines = labels.read_text().splitlines()
    lines[3] = "2,1,oops"
    labels.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"d/labels.csv:4: fields must be ints"):
        MultiViewVideos(tmp_path)
    labels.write_text("\n".join(lines[:3]) + "\n")
    with pytest.raises(ValueError, match=r"labels.csv: has 2 label rows, the views have 4"):
        MultiViewVideos(tmp_path)
    os.remove(labels)
    assert MultiViewVideos(tmp_path).labels(0) is None


def test_frames_to_tensor_exact():
    frames = torch.tensor([[[[0, 51, 255]]]], dtype=torch.uint8)  # [1, 1, 1, 3]
    out = frames_to_tensor(frames)
    assert out.shape == (1, 3, 1, 1) and out.dtype == torch.float32
    assert out.flatten().tolist() == pytest.approx([0.0, 0.2, 1.0])
    assert frames_to_tensor(np.zeros((2, 5, 4, 4, 3), np.uint8)).shape == (2, 5, 3, 4, 4)
    with pytest.raises(ValueError, match="expected uint8 images"):
        frames_to_tensor(torch.zeros(1, 4, 4, 3))
    with pytest.raises(ValueError, match="expected uint8 images"):
        frames_to_tensor(torch.zeros(1, 3, 4, 4, dtype=torch.uint8))


# -- TimeContrastiveSampler and augmentation -----------------------------------------------------


@pytest.fixture(scope="module")
def three_view_dataset(tmp_path_factory) -> MultiViewVideos:
    root = tmp_path_factory.mktemp("demos")
    for i, length in enumerate((20, 24, 30)):
        views = [smooth_video(length, phase=float(i + 3 * k)) for k in range(3)]
        write_demo(root / "train" / f"seq{i}", views, contact_labels(length), {"seed": i})
    return MultiViewVideos(root, split="train", image_size=32)


def test_sampler_pairs_share_sequence_and_time_and_differ_in_view(three_view_dataset):
    ds = three_view_dataset
    sampler = TimeContrastiveSampler(ds, sequences_per_batch=2, steps_per_sequence=8,
                                     augment=False, seed=0)
    for batch in (sampler.batch(step) for step in range(4)):
        n = 16
        assert batch["anchor"].shape == batch["positive"].shape == (n, 3, 32, 32)
        assert batch["anchor"].dtype == torch.float32
        assert torch.equal(batch["labels"], torch.arange(n))
        sequences = batch["sequence"].tolist()
        assert len(set(sequences)) == 2 and all(sequences.count(s) == 8 for s in set(sequences))
        for s in set(sequences):
            times = batch["time"][batch["sequence"] == s]
            assert len(set(times.tolist())) == 8 and int(times.max()) < ds.length(s)
        assert (batch["anchor_view"] != batch["positive_view"]).all()
        for j in range(n):
            s, t = int(batch["sequence"][j]), int(batch["time"][j])
            a, p = int(batch["anchor_view"][j]), int(batch["positive_view"][j])
            assert torch.equal(batch["anchor"][j], frames_to_tensor(ds.frames(s, a)[t]))
            assert torch.equal(batch["positive"][j], frames_to_tensor(ds.frames(s, p)[t]))
    views = torch.cat([sampler.batch(s)["positive_view"] for s in range(10)])
    assert set(views.tolist()) == {0, 1, 2}


def test_sampler_seeded_and_window(three_view_dataset):
    first = next(iter(TimeContrastiveSampler(three_view_dataset, 2, 4, augment=True, seed=5)))
    again = TimeContrastiveSampler(three_view_dataset, 2, 4, augment=True, seed=5)
    for key, value in again.batch(0).items():
        assert torch.equal(value, first[key]), key
    other = TimeContrastiveSampler(three_view_dataset, 2, 4, augment=True, seed=6).batch(0)
    assert not torch.equal(other["anchor"], first["anchor"])
    stream = again.iterate(start=3)
    assert torch.equal(next(stream)["anchor"], again.batch(3)["anchor"])
    windowed = TimeContrastiveSampler(three_view_dataset, 3, 5, augment=False, seed=0, window=6)
    for step in range(5):
        batch = windowed.batch(step)
        for s in batch["sequence"].unique():
            times = batch["time"][batch["sequence"] == s]
            assert int(times.max() - times.min()) < 6


def test_sampler_rejects_impossible_settings(three_view_dataset):
    with pytest.raises(ValueError, match=r"sequences_per_batch must be in \[1, 3\]"):
        TimeContrastiveSampler(three_view_dataset, sequences_per_batch=4)
    with pytest.raises(ValueError, match=r"'seq0' has 20 frames, fewer than steps_per_sequence=21"):
        TimeContrastiveSampler(three_view_dataset, sequences_per_batch=1, steps_per_sequence=21)


@pytest.fixture(scope="module")
def outcome_dataset(tmp_path_factory) -> MultiViewVideos:
    root = tmp_path_factory.mktemp("outcomes")
    for i, (length, success) in enumerate(((20, True), (24, False), (22, True), (26, None))):
        views = [smooth_video(length, phase=float(i + 3 * k)) for k in range(2)]
        meta = {"seed": i} if success is None else {"seed": i, "success": success}
        write_demo(root / "train" / f"seq{i}", views, contact_labels(length), meta)
    return MultiViewVideos(root, split="train", image_size=32)


def test_aligned_sampler_shares_steps_and_labels_of_successes(outcome_dataset):
    ds = outcome_dataset
    k = 5
    sampler = TimeContrastiveSampler(ds, 4, k, augment=False, seed=2, align_successes=True)
    assert [sampler.is_successful(i) for i in range(4)] == [True, False, True, False]
    for step in range(6):
        batch = sampler.batch(step)
        sequence, time, labels = batch["sequence"], batch["time"], batch["labels"]
        steps = time[:k]
        assert len(set(steps.tolist())) == k and int(steps.max()) < 20  # the shortest sequence
        for j in range(len(labels)):
            assert int(time[j]) == int(steps[j % k])
            if int(sequence[j]) in (0, 2):
                assert int(labels[j]) == j % k
            else:
                assert int(labels[j]) == j + k
        # Pairs share a label exactly when both are successful and at the same step.
        same = labels[:, None] == labels[None, :]
        success = torch.tensor([sampler.is_successful(int(i)) for i in sequence])
        expected = (time[:, None] == time[None, :]) & success[:, None] & success[None, :]
        assert torch.equal(same, expected | torch.eye(len(labels), dtype=torch.bool))
    plain = TimeContrastiveSampler(ds, 4, k, augment=False, seed=2)
    assert torch.equal(plain.batch(0)["labels"], torch.arange(4 * k))


def test_aligned_sampler_needs_two_successes(three_view_dataset):
    with pytest.raises(ValueError, match=r'at least two sequences whose meta.json has "success": '
                                         r"true, got 0 of 3"):
        TimeContrastiveSampler(three_view_dataset, 2, 4, align_successes=True)


def test_augmented_batch_stays_in_range_and_differs(three_view_dataset):
    batch = TimeContrastiveSampler(three_view_dataset, 2, 8, augment=True, seed=1).batch(0)
    plain = TimeContrastiveSampler(three_view_dataset, 2, 8, augment=False, seed=1).batch(0)
    for key in ("anchor", "positive"):
        assert batch[key].shape == plain[key].shape
        assert batch[key].min() >= 0 and batch[key].max() <= 1
        assert (batch[key] - plain[key]).abs().flatten(1).amax(1).min() > 0  # each image changed


def test_brightness_shift_bounded_and_uniform_per_image():
    images = torch.full((64, 3, 8, 8), 0.5)
    out = TCNAugmentation(zoom=None, saturation=None)(images, torch.Generator().manual_seed(0))
    shift = out - 0.5
    per_image = shift.flatten(1)
    assert torch.allclose(per_image, per_image[:, :1].expand_as(per_image))
    assert per_image.abs().max() <= 32 / 255 + 1e-6
    assert per_image[:, 0].max() > 20 / 255 and per_image[:, 0].min() < -20 / 255


def test_saturation_matches_hsv_definition():
    rng = np.random.default_rng(0)
    pixels = rng.random((16, 3)).astype(np.float32)
    images = torch.from_numpy(pixels)[:, :, None, None]  # 16 images of one pixel
    for factor in (0.5, 1.0, 1.5):
        out = random_saturation(images, factor, factor, torch.Generator())
        for pixel, got in zip(pixels, out[:, :, 0, 0].numpy(), strict=True):
            h, s, v = colorsys.rgb_to_hsv(*pixel)
            expected = colorsys.hsv_to_rgb(h, min(1.0, s * factor), v)
            assert got == pytest.approx(expected, abs=1e-5)
    grey = torch.full((4, 3, 2, 2), 0.3)
    assert torch.allclose(random_saturation(grey, 0.5, 1.5, torch.Generator()), grey)


def test_zoom_in_stays_inside_image_and_zoom_out_adds_black_border():
    ones = torch.ones(200, 3, 16, 16)
    zoomed_in = random_zoom(ones, 1.0, 3.0, torch.Generator().manual_seed(0))
    assert torch.allclose(zoomed_in, ones, atol=1e-5)  # the window never leaves the image
    zoomed_out = random_zoom(ones, 0.8, 1.0, torch.Generator().manual_seed(0))
    content = zoomed_out.mean(dim=(1, 2, 3))
    assert content.min() >= 0.8**2 - 0.1 and content.max() <= 1 + 1e-6
    assert (content < 0.95).sum() > 50  # about half the images were zoomed out
    # Zooming in by up to 3x magnifies: a checkerboard's edges get sparser.
    board = (torch.arange(16)[:, None] + torch.arange(16)[None, :]) % 2
    board = board.float().expand(200, 3, 16, 16)
    magnified = random_zoom(board, 1.0, 3.0, torch.Generator().manual_seed(0))
    assert magnified.diff(dim=-1).abs().mean() < board.diff(dim=-1).abs().mean()


def test_augmentation_rejects_bad_settings_and_input():
    with pytest.raises(ValueError, match="zoom must be"):
        TCNAugmentation(zoom=(1.2, 3.0))
    with pytest.raises(ValueError, match="expected float images"):
        TCNAugmentation()(torch.zeros(2, 8, 8, 3), torch.Generator())


def test_docstring_examples_run(tmp_path, monkeypatch):
    import doctest

    import atnet_rl.data.augment
    import atnet_rl.data.demo_format
    import atnet_rl.data.videos

    monkeypatch.chdir(tmp_path)
    for module in (atnet_rl.data.augment, atnet_rl.data.demo_format, atnet_rl.data.videos):
        result = doctest.testmod(module, extraglobs={"torch": torch})
        assert result.failed == 0, module.__name__
