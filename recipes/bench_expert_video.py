"""Expert reward from a camera-sized video: peak memory, wall time, and the reader's pixels.

Writes (OpenCV, mp4v) a ``--width`` x ``--height`` video of ``--seconds`` at ``--fps`` into a
temporary directory: a textured scene sliding sideways, so the centre crop and the whole frame
differ. Then, in a fresh subprocess (so that nothing this process allocated counts), builds
``ExpertAlignmentReward.from_video`` from it with an untrained small AT-Net at ``--image-size``,
resampled to ``--control-hz``, and measures the peak resident memory growth (Linux: the peak
is restarted through ``/proc/self/clear_refs`` just before; elsewhere ``ru_maxrss`` minus the
resident size before) and the wall time. Last, it reads the same file with the dataset reader
(``MultiViewVideos``) and compares: the mean absolute pixel difference (in [0, 1] units) between
the frames ``from_video`` embeds and the reader's frames at the same source indices, and the
largest difference between the reward's trajectory and the embedding of the reader's frames.

Targets: memory growth under 300 MiB, pixel difference under 0.01; the exit status is 1 when one
is missed.

Examples:
    python recipes/bench_expert_video.py                      # 1920x1080, 30 fps, 60 s
    python recipes/bench_expert_video.py --seconds 10 --width 1280 --height 720
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

MEMORY_TARGET_MIB = 300.0
PIXEL_TARGET = 0.01

# Runs in the subprocess: only what building the reward allocates counts.
CHILD = """
import json, resource, sys, time
from pathlib import Path
import torch
from atnet_rl.nets import ATNet
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward

video, image_size, control_hz, out = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
torch.manual_seed(0)
net = ATNet(backbone="small", image_size=image_size).eval()
embedding = ATNetEmbedding(net)
embedding.embed(torch.zeros(64, image_size, image_size, 3, dtype=torch.uint8))  # warm up

def kib(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key):
            return int(line.split()[1])
    return None

try:
    Path("/proc/self/clear_refs").write_text("5")  # restart the peak from the current size
    method = "VmHWM after clear_refs"
except OSError:
    method = "ru_maxrss"
before = kib("VmRSS") or resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
start = time.perf_counter()
reward = ExpertAlignmentReward.from_video(video, embedding, control_hz=control_hz)
wall = time.perf_counter() - start
peak = kib("VmHWM") if method.startswith("VmHWM") else None
peak = peak or resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
torch.save({"expert": reward.expert, "state_dict": net.state_dict(),
            "indices": torch.from_numpy(reward.video_timing.source_indices)}, out)
print(json.dumps({"growth_mib": (peak - before) / 1024, "wall_s": wall, "method": method,
                  "timing": reward.video_timing.describe()}))
"""


def write_video(path: Path, width: int, height: int, fps: float, seconds: float) -> int:
    """A texture twice the frame's width slides through it; returns the frame count."""
    yy, xx = np.mgrid[0:height, 0 : 2 * width].astype(np.float32)
    texture = np.stack([
        128 + 100 * np.sin(xx / 37) * np.cos(yy / 53),
        128 + 90 * np.cos(xx / 71 + yy / 29),
        (xx / (2 * width) * 200 + yy / height * 55),
    ], -1).clip(0, 255).astype(np.uint8)
    count = round(fps * seconds)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise RuntimeError(f"{path}: OpenCV cannot write mp4v video here")
    for i in range(count):
        shift = (4 * i) % width
        writer.write(np.ascontiguousarray(texture[:, shift : shift + width]))
    writer.release()
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1920)
    parser.add_argument("--height", type=int, default=1080)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--control-hz", type=float, default=20.0)
    args = parser.parse_args()

    from atnet_rl.data import MultiViewVideos
    from atnet_rl.data.video_decode import decode_video
    from atnet_rl.nets import ATNet
    from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        video = root / "expert_view0.mp4"
        start = time.perf_counter()
        count = write_video(video, args.width, args.height, args.fps, args.seconds)
        print(f"wrote {video.name}: {args.width}x{args.height}, {count} frames at {args.fps:g} "
              f"fps ({video.stat().st_size / 2**20:.0f} MiB) in {time.perf_counter() - start:.1f}"
              " s")
        full_gib = count * args.width * args.height * 3 / 2**30
        print(f"  (all its frames decoded at full size: {full_gib:.1f} GiB)")

        result_path = root / "reward.pt"
        child = subprocess.run(
            [sys.executable, "-c", CHILD, str(video), str(args.image_size), str(args.control_hz),
             str(result_path)],
            capture_output=True, text=True, check=True,
        )
        built = json.loads(child.stdout.strip().splitlines()[-1])
        saved = torch.load(result_path)
        print(f"\nfrom_video ({args.image_size} px, resampled to {args.control_hz:g} Hz), in a "
              "fresh process:")
        print(f"  {built['timing']}")
        print(f"  wall time:          {built['wall_s']:.1f} s")
        print(f"  peak memory growth: {built['growth_mib']:.0f} MiB ({built['method']}); "
              f"target < {MEMORY_TARGET_MIB:.0f} MiB")

        start = time.perf_counter()
        reader = MultiViewVideos(root, image_size=args.image_size, min_views=1).frames(0, 0)
        reader_s = time.perf_counter() - start
        indices = saved["indices"]
        frames, _ = decode_video(video, args.image_size, target_fps=args.control_hz,
                                 allow_upscale=False)  # what from_video embeds
        pixel = np.abs(frames.astype(np.float32) - reader.numpy()[indices.numpy()]).mean() / 255
        net = ATNet(backbone="small", image_size=args.image_size).eval()
        net.load_state_dict(saved["state_dict"])
        by_reader = ExpertAlignmentReward.from_frames(reader[indices], ATNetEmbedding(net)).expert
        embedding_diff = (by_reader - saved["expert"]).abs().max().item()
        print(f"\nthe reader (MultiViewVideos, {len(reader)} frames in {reader_s:.1f} s):")
        print(f"  mean abs pixel difference: {pixel:.4f} (target < {PIXEL_TARGET})")
        print(f"  largest embedding difference: {embedding_diff:.2e}")

    ok = built["growth_mib"] < MEMORY_TARGET_MIB and pixel < PIXEL_TARGET
    print("\ntargets met" if ok else "\nTARGET MISSED")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
