"""Throughput of the time-contrastive sampler: batches/s with a cold and a warm frame cache.

Reads ``--root``/``--split`` if given, else writes a small synthetic dataset with
:func:`atnet_rl.data.write_demo` into a temporary directory (removed afterwards).

Examples:
    python recipes/bench_data.py                      # synthetic, 64 px, S=2, K=16
    python recipes/bench_data.py --root runs/ddpg_pour/default/demos --split train
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from atnet_rl.data import MultiViewVideos, TimeContrastiveSampler, write_demo


def synthetic_dataset(root: Path, sequences: int, frames: int, size: int, seed: int) -> None:
    """Moving colour gradients plus noise, two views per sequence, 4 label attributes."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    for i in tqdm(range(sequences), desc="writing synthetic demos"):
        views = []
        for k in range(2):
            t = np.arange(frames, dtype=np.float32)[:, None, None]
            r = 128 + 90 * np.sin(xx / 9 + t / 6 + i + k)
            g = 128 + 90 * np.cos(yy / 7 - t / 8 + 2 * k)
            b = 128 + 60 * np.sin((xx + yy) / 11 + t / 10)
            video = np.stack([r, g, b], -1) + rng.normal(0, 8, (frames, size, size, 3))
            views.append(video.clip(0, 255).astype(np.uint8))
        labels = [{"contact": int(t > frames // 2), "angle": 4 * t // frames}
                  for t in range(frames)]
        write_demo(root / "train" / f"synthetic{i:03d}", views, labels, {"seed": seed, "index": i})


def run(sampler: TimeContrastiveSampler, batches: int, desc: str) -> tuple[float, float]:
    """Batches per second of wall time and of this process's CPU time (robust to a busy box)."""
    wall, cpu = time.perf_counter(), time.process_time()
    for step in tqdm(range(batches), desc=desc):
        sampler.batch(step)
    return batches / (time.perf_counter() - wall), batches / (time.process_time() - cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=None)
    parser.add_argument("--split", default="train")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--sequences-per-batch", type=int, default=2)
    parser.add_argument("--steps-per-sequence", type=int, default=16)
    parser.add_argument("--batches", type=int, default=100)
    parser.add_argument("--synthetic-sequences", type=int, default=8)
    parser.add_argument("--synthetic-frames", type=int, default=100)
    parser.add_argument("--cache-bytes", type=int, default=2**30)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory() as tmp:
        root = args.root
        if root is None:
            root = Path(tmp)
            began = time.perf_counter()
            synthetic_dataset(root, args.synthetic_sequences, args.synthetic_frames,
                              args.image_size, args.seed)
            print(f"wrote {args.synthetic_sequences} synthetic demos of {args.synthetic_frames} "
                  f"frames in {time.perf_counter() - began:.2f} s")
        began = time.perf_counter()
        ds = MultiViewVideos(root, split=args.split, image_size=args.image_size,
                             cache_bytes=args.cache_bytes)
        print(f"{ds}: indexed in {time.perf_counter() - began:.3f} s")
        s, k = args.sequences_per_batch, args.steps_per_sequence
        for augment in (True, False):
            sampler = TimeContrastiveSampler(ds, s, k, augment=augment, seed=args.seed)
            if augment:
                began = time.perf_counter()
                for i in tqdm(range(len(ds)), desc="decoding (cold cache)"):
                    ds.views(i)
                decode = time.perf_counter() - began
                frames = sum(ds.length(i) * ds.num_views(i) for i in range(len(ds)))
                print(f"cold decode: {frames} frames in {decode:.2f} s "
                      f"({frames / decode:.0f} frames/s); cache {ds.cache.nbytes / 2**20:.1f} MiB "
                      f"in {len(ds.cache)} views")
            hits, misses = ds.cache.hits, ds.cache.misses
            wall, cpu = run(sampler, args.batches, f"augment={augment}")
            print(f"augment={augment}: {wall:.1f} batches/s wall, {cpu:.1f} per CPU-second "
                  f"(N={s * k} pairs, {2 * s * k} images of {args.image_size} px); cache hits "
                  f"+{ds.cache.hits - hits}, misses +{ds.cache.misses - misses}")


if __name__ == "__main__":
    main()
