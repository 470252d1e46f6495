"""Benchmark: PrioritizedCombinedSampler against TorchRL's PrioritizedSampler on a 1M buffer.

Both buffers hold the same transitions (44-float observation and next observation, 6-float
action, reward, done, terminated: about 390 B each, so about 0.8 GB for the two buffers at the
default size) and run the same loop: sample a batch, write a fake ``td_error`` into it, and
``update_tensordict_priority``. Rounds alternate the order of the two samplers; the report gives
the median and best round of each and the ratio of the medians (target: ours >= 0.9x). Rounds
are timed in CPU seconds of this process (``time.process_time``, one torch thread), which other
jobs on a shared machine disturb far less than wall-clock time. A second
table times the samplers alone (``sampler.sample`` + ``sampler.update_priority``, no storage
reads), which isolates what the CER bookkeeping costs.

Usage:
    python recipes/bench_replay.py --seed 0
    python recipes/bench_replay.py --capacity 100000 --iterations 100 --rounds 3
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import PrioritizedSampler
from tqdm import tqdm

from atnet_rl.memory import peak_memory_bytes
from atnet_rl.replay import make_replay_buffer

OBS_DIM, ACT_DIM = 44, 6


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacity", type=int, default=1_000_000)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--iterations", type=int, default=200, help="sample+update steps a round")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--alpha", type=float, default=0.6)
    parser.add_argument("--beta", type=float, default=0.4)
    parser.add_argument("--chunk", type=int, default=20_000, help="transitions per extend")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    return parser.parse_args()


def fake_transitions(count: int, generator: torch.Generator) -> TensorDict:
    def randn(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=generator)

    return TensorDict(
        {
            "observation": randn(count, OBS_DIM),
            "action": torch.rand(count, ACT_DIM, generator=generator) * 2 - 1,
            "next": {
                "observation": randn(count, OBS_DIM),
                "reward": randn(count, 1),
                "done": torch.zeros(count, 1, dtype=torch.bool),
                "terminated": torch.zeros(count, 1, dtype=torch.bool),
            },
        },
        [count],
    )


def build_buffers(args: argparse.Namespace) -> dict[str, TensorDictReplayBuffer]:
    eps = 1e-6
    ours = make_replay_buffer(
        args.capacity, args.batch_size, alpha=args.alpha, beta=args.beta, eps=eps,
        num_envs=args.num_envs, generator=torch.Generator().manual_seed(args.seed),
    )
    torchrl = TensorDictReplayBuffer(
        storage=LazyTensorStorage(args.capacity),
        sampler=PrioritizedSampler(args.capacity, args.alpha, args.beta, eps=eps),
        priority_key="td_error",
        batch_size=args.batch_size,
        generator=torch.Generator().manual_seed(args.seed),
    )
    buffers = {"ours (PrioritizedCombinedSampler)": ours, "torchrl (PrioritizedSampler)": torchrl}
    data_rng = torch.Generator().manual_seed(args.seed)
    chunk = args.chunk - args.chunk % args.num_envs
    for start in tqdm(range(0, args.capacity, chunk), desc="filling both buffers"):
        data = fake_transitions(min(chunk, args.capacity - start), data_rng)
        for rb in buffers.values():
            rb.extend(data.clone())
    return buffers


def buffer_round(rb: TensorDictReplayBuffer, td_errors: torch.Tensor) -> float:
    start = time.process_time()
    for td_error in td_errors:
        batch = rb.sample()
        batch["td_error"] = td_error
        rb.update_tensordict_priority(batch)
    return time.process_time() - start


def sampler_round(rb: TensorDictReplayBuffer, td_errors: torch.Tensor) -> float:
    sampler, storage = rb.sampler, rb.storage
    start = time.process_time()
    for td_error in td_errors:
        index, _ = sampler.sample(storage, td_error.numel())
        sampler.update_priority(index, td_error)
    return time.process_time() - start


def compare(
    name: str,
    run_round: Callable[[TensorDictReplayBuffer, torch.Tensor], float],
    buffers: dict[str, TensorDictReplayBuffer],
    args: argparse.Namespace,
) -> None:
    td_rng = torch.Generator().manual_seed(args.seed + 1)
    td_errors = torch.rand(args.iterations, args.batch_size, generator=td_rng) * 3
    for rb in buffers.values():  # warm-up: first-touch of pages, allocator
        run_round(rb, td_errors[:10])
    seconds: dict[str, list[float]] = {key: [] for key in buffers}
    order = list(buffers)
    for _ in tqdm(range(args.rounds), desc=name):
        for key in order:
            seconds[key].append(run_round(buffers[key], td_errors))
        order.reverse()  # neither sampler always runs first
    print(f"\n{name}: {args.iterations} x (sample {args.batch_size} + update), "
          f"{args.rounds} rounds, CPU time")
    median, best = {}, {}
    for key, times in seconds.items():
        median[key], best[key] = statistics.median(times), min(times)
        print(f"  {key:36s} median {args.iterations / median[key]:8.1f} it/s "
              f"({args.iterations * args.batch_size / median[key]:10.0f} items/s)   "
              f"best {args.iterations / best[key]:8.1f} it/s")
    ours, theirs = buffers
    print(f"  ratio ours / torchrl: median {median[theirs] / median[ours]:.3f}, "
          f"best {best[theirs] / best[ours]:.3f}")


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    buffers = build_buffers(args)
    for rb in buffers.values():
        if len(rb) != args.capacity:
            raise RuntimeError(f"buffer holds {len(rb)} items, expected {args.capacity}")
    ours = next(iter(buffers.values()))
    print(f"buffers of {args.capacity} items, num_envs={args.num_envs}; newest indices forced "
          f"into each batch of ours: {ours.sampler.newest_index.tolist()}")
    compare("buffer", buffer_round, buffers, args)
    compare("sampler only", sampler_round, buffers, args)
    max_rss_gb = peak_memory_bytes()["self"] / 2**30
    print(f"\npeak resident memory: {max_rss_gb:.2f} GB")


if __name__ == "__main__":
    main()
