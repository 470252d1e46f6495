"""Time the evaluation metrics on a validation-sized set of synthetic embeddings.

The default set is the size the brief targets: 50 sequences x 300 frames x 2 views at D=32, with
5 labelled attributes on every frame (30 000 pooled frames for the classification error). Each
sequence is a smooth random walk seen by every view with its own noise, so the metrics have
something to find; numbers are printed with the timings (median of ``--repeats`` runs).

Examples:
    python recipes/bench_metrics.py --seed 0
    python recipes/bench_metrics.py --label-every 2 --threads 2  # real data: every 2nd frame
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from atnet_rl.metrics import alignment_error, classification_error, kendall_tau

# Classes per attribute, as in the Multi-view Pouring labels (contact, distance, container_angle,
# liquid_flowing, has_liquid).
ATTRIBUTE_CLASSES = {"contact": 2, "distance": 2, "container_angle": 4, "liquid_flowing": 2,
                     "has_liquid": 2}


def synthetic_split(sequences: int, frames: int, views: int, dim: int, label_every: int,
                    generator: torch.Generator) -> tuple[list[list[torch.Tensor]], torch.Tensor,
                                                         dict[str, torch.Tensor], torch.Tensor]:
    """Views of smooth random walks, their pooled frames, per-frame labels and sequence ids."""
    split = []
    for _ in range(sequences):
        walk = torch.randn(frames, dim, generator=generator).cumsum(dim=0) * 0.1
        split.append([walk + 0.3 * torch.randn(frames, dim, generator=generator)
                      for _ in range(views)])
    pooled = torch.cat([view for views in split for view in views])
    sequence_ids = torch.arange(sequences).repeat_interleave(views * frames)
    # Labels change at random times along each sequence, the same for every view of it.
    labels = {}
    for name, classes in ATTRIBUTE_CLASSES.items():
        per_frame = torch.randint(classes, (sequences, frames // 30 + 1), generator=generator)
        per_frame = per_frame.repeat_interleave(30, dim=1)[:, :frames]
        per_frame[:, torch.arange(frames) % label_every != 0] = -1
        labels[name] = per_frame[:, None, :].expand(-1, views, -1).reshape(-1)
    return split, pooled, labels, sequence_ids


def timed(fn: Callable[[], object], repeats: int) -> tuple[object, float]:
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        value = fn()
        seconds.append(time.perf_counter() - start)
    return value, statistics.median(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sequences", type=int, default=50)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--views", type=int, default=2)
    parser.add_argument("--dim", type=int, default=32)
    parser.add_argument("--label-every", type=int, default=1,
                        help="label one frame in this many (the real dataset: 2)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    generator = torch.Generator().manual_seed(args.seed)
    split, pooled, labels, sequence_ids = synthetic_split(
        args.sequences, args.frames, args.views, args.dim, args.label_every, generator)
    device = torch.device(args.device)
    split = [[view.to(device) for view in views] for views in split]
    pooled = pooled.to(device)
    labels = {name: value.to(device) for name, value in labels.items()}
    sequence_ids = sequence_ids.to(device)
    first_views = [views[0] for views in split]
    labelled = int((labels["contact"] >= 0).sum())

    print(f"{args.sequences} sequences x {args.frames} frames x {args.views} views, D={args.dim}, "
          f"device={device}, threads={torch.get_num_threads()}, seed={args.seed}")
    runs = [
        ("alignment_error", lambda: alignment_error(split)),
        (f"classification_error ({labelled} pooled frames, {len(labels)} attributes)",
         lambda: classification_error(pooled, labels, sequence_ids)["mean"]),
        ("kendall_tau (view pairs)", lambda: kendall_tau(split)),
        (f"kendall_tau (XIRL: {len(first_views) * (len(first_views) - 1)} ordered sequence pairs)",
         lambda: kendall_tau(first_views)),
    ]
    for name, fn in runs:
        value, seconds = timed(fn, args.repeats)
        print(f"{name:<72} {seconds * 1000:9.1f} ms   value {value:.4f}")


if __name__ == "__main__":
    main()
