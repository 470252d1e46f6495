"""The expert video's path to the embedding: the reader's pixels, its frame rate, its memory."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from atnet_rl.agents import ExpertVideoError, ShortExpertVideoWarning, load_expert_video
from atnet_rl.data import MultiViewVideos, read_video, square_frame, write_demo
from atnet_rl.data.video_decode import MAX_FPS, decode_video
from atnet_rl.nets import ATNet
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward

SIZE = 32
ROOT = Path(__file__).resolve().parents[1]


def write_video(path: Path, frames: np.ndarray, fps: float) -> Path:
    """RGB frames ``[T, H, W, 3]`` to an mp4v file, as a camera's video would arrive."""
    height, width = frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def landscape(num_frames: int, width: int = 96, height: int = 64) -> np.ndarray:
    """Smooth moving gradients, wider than tall, with different content at the sides."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    frames = [
        np.stack([128 + 100 * np.sin(xx / 9 + t / 4), 128 + 90 * np.cos(yy / 7 - t / 5),
                  40 + 2 * xx], -1)
        for t in range(num_frames)
    ]
    return np.clip(np.stack(frames), 0, 255).astype(np.uint8)


def counter_video(path: Path, num_frames: int, fps: float) -> Path:
    """Frame ``i`` is flat grey ``20 + 5 i``: a frame counter in the pixel intensity."""
    frames = np.stack([np.full((48, 64, 3), 20 + 5 * i, np.uint8) for i in range(num_frames)])
    return write_video(path, frames, fps)


def frame_numbers(frames: np.ndarray, video: Path) -> list[int]:
    """The counter of each frame: the source frame of ``video`` whose grey level it has.

    The codec shifts every level by about 3, far less than the step of 5; the levels are read
    from the decoded video itself, and checked to still count up.
    """
    levels = np.array([f.mean() for f in read_video(video)])
    assert bool((np.diff(levels) > 3).all())
    means = frames.reshape(len(frames), -1).mean(1)
    return np.abs(means[:, None] - levels[None, :]).argmin(1).tolist()


@pytest.fixture(scope="module")
def embedding() -> ATNetEmbedding:
    torch.manual_seed(0)
    return ATNetEmbedding(ATNet(backbone="small", image_size=SIZE).eval())


# ---------------------------------------------------------------- the reader's pixels


@pytest.mark.parametrize("crop", ["center", "pad"])
def test_expert_paths_give_the_readers_pixels(tmp_path, embedding, crop):
    clip = landscape(12)
    for view in range(2):  # the Multi-view Pouring naming: the reader takes the file as it is
        write_video(tmp_path / f"pour_view{view}.mp4", clip, fps=20)
    path = tmp_path / "pour_view0.mp4"
    reader = MultiViewVideos(tmp_path, image_size=SIZE, crop=crop).frames(0, 0).numpy()
    assert reader.shape == (12, SIZE, SIZE, 3)
    # The reader still gives what cropping and resizing the full decoded frames gives.
    full = read_video(path)
    assert np.array_equal(reader, np.stack([square_frame(f, SIZE, crop) for f in full]))
    if crop == "center":  # not the whole 96x64 frame squeezed into a square
        squeezed = np.stack([square_frame(f, SIZE, "stretch") for f in full])
        assert np.abs(reader.astype(float) - squeezed).mean() > 5

    expert = load_expert_video(path, episode_steps=11, image_size=SIZE, control_hz=20, crop=crop)
    assert np.array_equal(expert.frames, reader)
    reward = ExpertAlignmentReward.from_video(path, embedding, control_hz=20, crop=crop)
    assert torch.equal(reward.expert, ExpertAlignmentReward.from_frames(reader, embedding).expert)
    # Without control_hz from_video keeps every frame, the same pixels.
    plain = ExpertAlignmentReward.from_video(path, embedding, crop=crop)
    assert torch.equal(plain.expert, reward.expert)


def test_resampled_expert_frames_are_the_readers_frames(tmp_path, embedding):
    write_video(tmp_path / "pour_view0.mp4", landscape(30), fps=30)
    write_video(tmp_path / "pour_view1.mp4", landscape(30), fps=30)
    reader = MultiViewVideos(tmp_path, image_size=SIZE).frames(0, 0).numpy()
    expert = load_expert_video(tmp_path / "pour_view0.mp4", 19, image_size=SIZE, control_hz=20)
    assert len(expert.frames) == 20
    assert np.array_equal(expert.frames, reader[expert.timing.source_indices])
    reward = ExpertAlignmentReward.from_video(tmp_path / "pour_view0.mp4", embedding,
                                              control_hz=20)
    assert reward.video_timing.source_indices.tolist() == expert.timing.source_indices.tolist()
    by_reader = ExpertAlignmentReward.from_frames(reader[expert.timing.source_indices], embedding)
    assert torch.equal(reward.expert, by_reader.expert)


# ---------------------------------------------------------------- frame rate


def test_resampling_to_the_control_rate_follows_the_frame_counter(tmp_path):
    path = counter_video(tmp_path / "counter.mp4", 45, fps=30)
    assert frame_numbers(read_video(path), path) == list(range(45))  # the counter reads back
    # 30 fps -> 20 Hz: step k shows time k / 20 s, the frame nearest to it is floor(1.5 k + 1/2).
    expert = load_expert_video(path, episode_steps=20, image_size=SIZE, control_hz=20)
    expected = [math.floor(1.5 * k + 0.5) for k in range(30)]
    assert expected[:5] == [0, 2, 3, 5, 6] and expected[-1] == 44
    assert expert.timing.source_indices.tolist() == expected
    assert frame_numbers(expert.frames, path) == expected
    assert expert.report == (
        f"expert video {path}: 45 frames at 30 fps (container), 1.50 s; resampled to 20 fps: "
        "30 frames; 21 used: source frames 0-30 (0.00-1.00 s) (episode of 20 steps)"
    )
    # A given fps wins over the container's: read as 10 fps, every frame is shown for 2 steps.
    slow = load_expert_video(path, episode_steps=20, image_size=SIZE, fps=10, control_hz=20)
    assert frame_numbers(slow.frames, path) == [math.floor(0.5 * k + 0.5) for k in range(89)]
    assert "45 frames at 10 fps (given)" in slow.report
    # At the video's own rate nothing is dropped or repeated.
    same = load_expert_video(path, episode_steps=20, image_size=SIZE, fps=20, control_hz=20)
    assert frame_numbers(same.frames, path) == list(range(45))


def test_expert_demo_joints_are_resampled_with_the_frames(tmp_path):
    frames = [np.stack([np.full((SIZE, SIZE, 3), 20 + 5 * i, np.uint8) for i in range(31)])]
    joints = np.arange(31, dtype=np.float64)[:, None].repeat(6, 1)
    demo = write_demo(tmp_path / "expert", frames, [{"contact": 0}] * 31,
                      {"joint_pos": joints.tolist()}, fps=30)
    expert = load_expert_video(demo, episode_steps=20, image_size=SIZE, control_hz=20)
    assert expert.joint_pos[:, 0].tolist() == [math.floor(1.5 * k + 0.5) for k in range(21)]
    numbers = frame_numbers(expert.frames, demo / "view0.mp4")
    assert numbers == expert.joint_pos[:, 0].astype(int).tolist()
    # A demo recorded at the control rate (the recipe's own expert) is kept frame for frame.
    same = write_demo(tmp_path / "same", frames, [{"contact": 0}] * 31,
                      {"joint_pos": joints.tolist()}, fps=20)
    assert load_expert_video(same, 30, image_size=SIZE).timing.source_indices.tolist() \
        == list(range(31))


def test_a_video_too_short_after_resampling_warns(tmp_path):
    path = counter_video(tmp_path / "short.mp4", 12, fps=30)
    with pytest.warns(ShortExpertVideoWarning, match="8 frames at 20 Hz.*needs 11"):
        load_expert_video(path, episode_steps=10, image_size=SIZE, control_hz=20)


# ---------------------------------------------------------------- memory

MEMORY_PROBE = textwrap.dedent("""
    import sys
    from pathlib import Path
    from atnet_rl.data.video_decode import decode_video

    def kib(key):
        line = next(l for l in Path("/proc/self/status").read_text().splitlines()
                    if l.startswith(key))
        return int(line.split()[1])

    Path("/proc/self/clear_refs").write_text("5")  # the peak restarts from the current size
    before = kib("VmRSS")
    frames, timing = decode_video(sys.argv[1], 64, target_fps=20)
    print(kib("VmHWM") - before, len(frames), timing.source_frames)
""")


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux /proc")
def test_memory_is_bounded_by_the_output_frames(tmp_path):
    # 10 s of 960x540 at 30 fps: 466 MiB of decoded frames, 2.4 MiB once at 64 px and 20 Hz.
    width, height, count = 960, 540, 300
    yy, xx = np.mgrid[0:height, 0:2 * width]
    texture = ((xx[..., None] * np.array([1, 2, 3]) + yy[..., None] * np.array([3, 1, 2])) % 256)
    texture = texture.astype(np.uint8)
    path = tmp_path / "long.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (width, height))
    for i in range(count):
        shift = (7 * i) % width
        writer.write(np.ascontiguousarray(texture[:, shift : shift + width]))
    writer.release()
    probe = subprocess.run([sys.executable, "-c", MEMORY_PROBE, str(path)], capture_output=True,
                           text=True, check=True, cwd=ROOT)
    growth_kib, frames, decoded = map(int, probe.stdout.split())
    assert (frames, decoded) == (200, count)
    full_mib = count * width * height * 3 / 2**20
    assert full_mib > 400
    assert growth_kib / 1024 < 100, f"peak grew by {growth_kib / 1024:.0f} MiB"


# ---------------------------------------------------------------- bad input


def test_frames_smaller_than_the_crop_name_the_file(tmp_path, embedding):
    path = write_video(tmp_path / "tiny.mp4", landscape(4, width=40, height=24), fps=20)
    with pytest.raises(ExpertVideoError, match=r"tiny\.mp4: frames are 40x24 px.*24x24 px, "
                                               r"smaller than the 32x32"):
        load_expert_video(path, episode_steps=3, image_size=SIZE, control_hz=20)
    with pytest.raises(ValueError, match=r"tiny\.mp4: frames are 40x24"):
        ExpertAlignmentReward.from_video(path, embedding)
    # "pad" squares to the long side (40 px), which is large enough.
    assert load_expert_video(path, 3, image_size=SIZE, control_hz=20, crop="pad").frames.shape \
        == (4, SIZE, SIZE, 3)


@pytest.mark.parametrize("fps", [0, -30, math.nan, math.inf])
def test_fps_must_be_positive(tmp_path, embedding, fps):
    path = counter_video(tmp_path / "clip.mp4", 5, fps=30)
    with pytest.raises(ExpertVideoError, match=r"clip\.mp4: fps .* must be a positive frame rate"):
        load_expert_video(path, episode_steps=4, image_size=SIZE, fps=fps, control_hz=20)
    with pytest.raises(ValueError, match=r"clip\.mp4: fps"):
        ExpertAlignmentReward.from_video(path, embedding, fps=fps, control_hz=20)


def without_frame_rate(source: Path, target: Path) -> Path:
    """``source`` (mp4) with every frame at time 0: a stream with no frame rate to report.

    The sample table's one delta and the media duration are set to 0, as in a variable-frame-
    rate file whose time stamps carry no rate; OpenCV then falls back to the time base.
    """
    data = bytearray(source.read_bytes())
    stts, mdhd = data.find(b"stts"), data.find(b"mdhd")
    assert struct.unpack(">I", data[stts + 8 : stts + 12]) == (1,)  # one (count, delta) entry
    data[stts + 16 : stts + 20] = struct.pack(">I", 0)
    assert data[mdhd + 4] == 0  # version 0: 32-bit times
    data[mdhd + 20 : mdhd + 24] = struct.pack(">I", 0)
    target.write_bytes(bytes(data))
    return target


def test_a_video_reporting_no_frame_rate_asks_for_fps(tmp_path, embedding):
    path = without_frame_rate(counter_video(tmp_path / "c.mp4", 30, fps=30), tmp_path / "vfr.mp4")
    reported = cv2.VideoCapture(str(path)).get(cv2.CAP_PROP_FPS)
    assert not 0 < reported < MAX_FPS  # what the check sees: no usable rate
    assert frame_numbers(read_video(path), path) == list(range(30))  # the frames themselves decode
    with pytest.raises(ExpertVideoError, match=r"vfr\.mp4: the container reports no frame rate"
                                               r".*expert\.fps=30"):
        load_expert_video(path, episode_steps=10, image_size=SIZE, control_hz=20)
    with pytest.raises(ValueError, match=r"vfr\.mp4: the container reports no frame rate"):
        ExpertAlignmentReward.from_video(path, embedding, control_hz=20)
    # Told the rate, it resamples; without resampling the rate is not needed at all.
    told = load_expert_video(path, episode_steps=10, image_size=SIZE, fps=30, control_hz=20)
    assert frame_numbers(told.frames, path) == [math.floor(1.5 * k + 0.5) for k in range(20)]
    frames, timing = decode_video(path, SIZE)
    assert len(frames) == 30 and timing.fps is None and "frame rate unknown" in timing.describe()


def test_recipe_config_has_expert_fps():
    from atnet_rl.config import load_config

    config = ROOT / "recipes" / "configs" / "ddpg_pour.yaml"
    assert load_config(config, []).expert.fps is None
    assert load_config(config, ["expert.fps=29.97"]).expert.fps == pytest.approx(29.97)
