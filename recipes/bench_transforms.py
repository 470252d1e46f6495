"""Benchmark: what ATNetEmbedding costs on top of the bare network, and against R3MTransform.

Prints, for a batch of uint8 frames:

1. the bare ``ATNet(backbone="small")`` forward on the already-converted float batch,
2. ``ATNetEmbedding`` on the uint8 batch in a TensorDict (conversion, resize check, forward),
   and their ratio (target: at most 1.1x),
3. TorchRL's ``R3MTransform("resnet18")`` with random weights (``download=False``) at the same
   image size, per frame (target: ATNetEmbedding is faster per frame).

The three are timed interleaved (one run of each per round, ``--repeats`` rounds after
``--warmup``) so that load from other processes hits them alike; times are per-round medians and
the ratio is the median of the per-round ratios.

Usage:
    python recipes/bench_transforms.py --seed 0 --image-size 64
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torchrl.envs.transforms import R3MTransform
from tqdm import tqdm

from atnet_rl.nets import ATNet
from atnet_rl.transforms import ATNetEmbedding


def interleaved_medians(
    fns: dict[str, Callable[[], object]], repeats: int, warmup: int
) -> tuple[dict[str, float], dict[str, list[float]]]:
    """Median seconds per function, and every round's seconds, running one of each per round."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in tqdm(range(repeats), desc="rounds", leave=False):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(t) for name, t in times.items()}, times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = parser.parse_args()

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    size, batch = args.image_size, args.batch
    generator = torch.Generator().manual_seed(args.seed)
    frames = torch.randint(0, 256, (batch, size, size, 3), dtype=torch.uint8, generator=generator)
    images = frames.permute(0, 3, 1, 2).float().div(255).contiguous()

    net = ATNet(backbone="small", image_size=size).eval()
    embedding = ATNetEmbedding(net)
    r3m = R3MTransform("resnet18", in_keys=["pixels"], size=size, download=False).eval()

    def bare() -> torch.Tensor:
        with torch.no_grad():
            return net(images)

    def transform() -> TensorDict:
        return embedding(TensorDict(pixels=frames, batch_size=[batch]))

    def r3m_transform() -> TensorDict:
        return r3m(TensorDict(pixels=frames, batch_size=[batch]))

    out = transform()["atnet_embedding"]
    if not torch.allclose(out, bare(), atol=1e-5):
        raise RuntimeError("ATNetEmbedding and the bare forward disagree; the timing is moot")

    medians, rounds = interleaved_medians(
        {"bare": bare, "transform": transform, "r3m": r3m_transform}, args.repeats, args.warmup
    )
    t_bare, t_transform, t_r3m = medians["bare"], medians["transform"], medians["r3m"]
    ratio = statistics.median(
        t / b for t, b in zip(rounds["transform"], rounds["bare"], strict=True)
    )
    ms = 1e3
    print(f"cpu, threads {args.threads}, batch {batch}, image size {size}, seed {args.seed}")
    print(f"bare ATNet(small) forward        {t_bare * ms:8.2f} ms/batch")
    print(f"ATNetEmbedding (uint8 -> emb)    {t_transform * ms:8.2f} ms/batch")
    print(f"ratio transform / bare           {ratio:8.3f} x   (target <= 1.1)")
    print(f"ATNetEmbedding per frame         {t_transform / batch * ms:8.3f} ms")
    print(f"R3MTransform(resnet18) per frame {t_r3m / batch * ms:8.3f} ms")
    print(f"R3M / ATNetEmbedding per frame   {t_r3m / t_transform:8.2f} x   (target > 1)")


if __name__ == "__main__":
    main()
