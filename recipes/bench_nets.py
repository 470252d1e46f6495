"""Forward-pass throughput of AT-Net and the TCN baseline, per backbone, in frames per second.

Each net runs in eval mode under ``torch.no_grad`` on a batch of random images at the backbone's
natural size (small 64 px, resnet18 224 px, inception_v3 299 px; ``--sizes`` overrides), on the
CPU and, when one is there, on CUDA. It prints one line per (backbone, device) with both rates
and the AT-Net / TCN ratio at equal backbone. A rate is the batch size over the fastest of
``--repeats`` passes (after one warm-up), the passes of the two nets interleaved. The backbone
is frozen as when pretrained (random weights here: the speed does not depend on them).

Examples:
    python recipes/bench_nets.py --threads 2
    python recipes/bench_nets.py --sizes small=96,resnet18=128 --repeats 5 --devices cpu
"""

from __future__ import annotations

import argparse
import time

import torch
from tqdm import tqdm

from atnet_rl.nets import BACKBONES, TCN, ATNet, EmbeddingNet

NATURAL_SIZES = {"small": 64, "resnet18": 224, "inception_v3": 299}


def parse_sizes(text: str) -> dict[str, int]:
    """``"small=64,resnet18=128"`` -> {"small": 64, "resnet18": 128}; unknown backbone: error."""
    sizes = {}
    for item in filter(None, text.split(",")):
        name, _, value = item.partition("=")
        if name not in BACKBONES or not value.isdigit():
            raise argparse.ArgumentTypeError(
                f"--sizes expects BACKBONE=PIXELS items with BACKBONE in {list(BACKBONES)}, "
                f"got {item!r}"
            )
        sizes[name] = int(value)
    return sizes


def timed_pass(net: EmbeddingNet, images: torch.Tensor) -> float:
    """Seconds for one forward pass (eval, no_grad), waiting for CUDA to finish."""
    with torch.no_grad():
        if images.is_cuda:
            torch.cuda.synchronize()
        start = time.perf_counter()
        net(images)
        if images.is_cuda:
            torch.cuda.synchronize()
    return time.perf_counter() - start


def best_rates(
    nets: dict[str, EmbeddingNet], images: torch.Tensor, repeats: int
) -> dict[str, float]:
    """Frames per second of each net from its fastest of ``repeats`` passes after one warm-up.

    The nets' passes alternate, so a change in load from other processes hits them alike, and
    the fastest pass is the one least disturbed by it.
    """
    for net in nets.values():
        timed_pass(net, images)
    best = {name: float("inf") for name in nets}
    for _ in range(repeats):
        for name, net in nets.items():
            best[name] = min(best[name], timed_pass(net, images))
    return {name: images.shape[0] / seconds for name, seconds in best.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=parse_sizes, default={}, help="e.g. small=96,resnet18=128")
    parser.add_argument("--backbones", default=",".join(BACKBONES), help="comma-separated")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument(
        "--repeats", type=int, default=2, help="timed passes per net (best is kept)"
    )
    parser.add_argument("--devices", default="cpu,cuda", help="cuda is skipped when absent")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op CPU threads")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    backbones = [name for name in args.backbones.split(",") if name]
    unknown = sorted(set(backbones) - set(BACKBONES))
    if unknown:
        parser.error(f"--backbones: unknown {unknown}; expected names from {list(BACKBONES)}")
    devices = [d for d in args.devices.split(",") if d != "cuda" or torch.cuda.is_available()]
    cases = [(name, device) for name in backbones for device in devices]

    rows = []
    for name, device in tqdm(cases, desc="bench", unit="case"):
        size = args.sizes.get(name, NATURAL_SIZES[name])
        images = torch.rand(args.batch, 3, size, size, generator=torch.Generator().manual_seed(0))
        images = images.to(device)
        nets = {
            cls.__name__: cls(backbone=name, image_size=size, freeze_backbone=True)
            .to(device)
            .eval()
            for cls in (ATNet, TCN)
        }
        rates = best_rates(nets, images, args.repeats)
        rows.append((name, size, device, rates["ATNet"], rates["TCN"]))

    print(
        f"batch {args.batch}, best of {args.repeats} passes after 1 warm-up, eval + no_grad, "
        f"{args.threads} CPU threads, torch {torch.__version__}"
    )
    print(
        f"{'backbone':<13} {'px':>4} {'device':<6} {'ATNet fps':>10} {'TCN fps':>10} {'ratio':>6}"
    )
    for name, size, device, atnet, tcn in rows:
        print(f"{name:<13} {size:>4} {device:<6} {atnet:>10.1f} {tcn:>10.1f} {atnet / tcn:>6.2f}")


if __name__ == "__main__":
    main()
