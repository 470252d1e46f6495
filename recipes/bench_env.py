"""Speed and quality of the pour world: steps/s, render / physics cost, expert and failure pours.

Prints, for ``envs.PourEnv`` with one policy camera of ``--image-size`` px on this process's one
core: env steps per second (wall and CPU time, random actions), render ms per frame, physics ms per
step, label/state ms per step, reset ms; then the scripted expert's success rate (>= 90 % of the
beads in the target, target standing) over ``--expert-seeds`` seeds and each failure kind's mean
fill fraction (and how often it toppled the target) over ``--failure-seeds`` seeds. With
``--dataset`` it also records the default dataset into a temporary directory and prints the wall
time, the size on disk and the peak memory (PSS) of the recording processes together.

Examples:
    python recipes/bench_env.py
    python recipes/bench_env.py --expert-seeds 50 --failure-seeds 10 --dataset
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python recipes/bench_env.py` from a checkout without install
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

import envs  # noqa: E402


def timed(fn, repeats: int) -> tuple[float, float]:
    """(wall ms, CPU ms) per call of ``fn``."""
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(repeats):
        fn()
    return (
        (time.perf_counter() - wall) / repeats * 1e3,
        (time.process_time() - cpu) / repeats * 1e3,
    )


def bench_speed(image_size: int, steps: int, seed: int) -> None:
    env = envs.PourEnv(image_size=image_size, max_episode_steps=10**9)
    rng = np.random.default_rng(seed)
    reset_ms = timed(lambda: env.reset(seed=int(rng.integers(1 << 30))), 10)
    actions = rng.uniform(-0.3, 0.3, size=(steps, 6)).astype(np.float32)
    env.reset(seed=seed)
    it = iter(actions)
    step_ms = timed(lambda: env.step(next(it)), steps)
    render_ms = timed(lambda: env.render_camera(env.policy_camera), 100)
    render128_ms = timed(lambda: env.render_camera(env.policy_camera, 128), 50)
    physics_ms = timed(lambda: env._drive(np.zeros(6), env.substeps), 100)
    state_ms = timed(lambda: envs.labels.measure(env.pour_state()), 200)
    env.close()
    print(
        f"env: {image_size} px policy camera, {env.control_hz} Hz control, "
        f"{env.physics_hz} Hz physics x {env.substeps} substeps, {env.num_beads} beads"
    )
    print(f"  steps/s (random actions)  wall {1e3 / step_ms[0]:7.1f}   cpu {1e3 / step_ms[1]:7.1f}")
    print(f"  step ms                   wall {step_ms[0]:7.2f}   cpu {step_ms[1]:7.2f}")
    size = f"{image_size:>3}"
    print(f"  render ms/frame {size} px    wall {render_ms[0]:7.2f}   cpu {render_ms[1]:7.2f}")
    print(f"  render ms/frame 128 px    wall {render128_ms[0]:7.2f}   cpu {render128_ms[1]:7.2f}")
    print(f"  physics ms/step           wall {physics_ms[0]:7.2f}   cpu {physics_ms[1]:7.2f}")
    print(f"  state+labels ms/step      wall {state_ms[0]:7.2f}   cpu {state_ms[1]:7.2f}")
    print(f"  reset ms                  wall {reset_ms[0]:7.2f}   cpu {reset_ms[1]:7.2f}")


def pour(env: envs.PourEnv, seed: int, failure: str | None) -> tuple[float, bool, int]:
    """(fill fraction at the end, target toppled, steps) of one scripted episode."""
    expert = envs.ScriptedExpert(env, failure=failure, seed=seed)
    obs, _ = env.reset(seed=seed)
    toppled, truncated = False, False
    while not truncated:
        obs, _, _, truncated, info = env.step(expert(obs))
        toppled = toppled or info["target_toppled"]
    return info["beads_in_target"], toppled, env.step_count


def bench_expert(expert_seeds: int, failure_seeds: int, max_episode_steps: int) -> None:
    env = envs.PourEnv(
        image_size=32, max_episode_steps=max_episode_steps, terminate_on_failure=False
    )
    fills, ok = [], []
    for seed in tqdm(range(expert_seeds), desc="expert pours"):
        fill, toppled, _ = pour(env, seed, None)
        fills.append(fill)
        ok.append(fill >= 0.9 and not toppled)
    print(
        f"expert ({max_episode_steps} steps): success {np.mean(ok) * 100:.1f} % of "
        f"{expert_seeds} seeds; fill mean {np.mean(fills):.3f}, min {np.min(fills):.3f}"
    )
    for kind in envs.FAILURE_KINDS:
        fills, topples = [], []
        for seed in tqdm(range(failure_seeds), desc=f"{kind} pours"):
            fill, toppled, _ = pour(env, seed, kind)
            fills.append(fill)
            topples.append(toppled)
        under = np.mean([f < 0.2 or t for f, t in zip(fills, topples, strict=True)])
        print(
            f"failure {kind:8s}: fill mean {np.mean(fills):.3f}, max {np.max(fills):.3f}, "
            f"toppled {np.mean(topples) * 100:.0f} %, (<20 % or toppled) {under * 100:.0f} % "
            f"of {failure_seeds} seeds"
        )
    env.close()


def _tree_memory_bytes(pid: int) -> int:
    """Proportional set size (PSS: shared pages split between their users) of ``pid`` and all its
    descendants, from Linux /proc; summing plain RSS would count shared libraries once per
    process."""
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/smaps_rollup") as f:
                total += next(int(line.split()[1]) for line in f if line.startswith("Pss:")) * 1024
            with open(f"/proc/{p}/task/{p}/children") as f:
                todo.extend(int(c) for c in f.read().split())
        except (OSError, StopIteration):
            continue
    return total


def bench_dataset(workers: int, seed: int) -> None:
    root = Path(tempfile.mkdtemp(prefix="bench_pour_dataset_"))
    peak, done = [0], threading.Event()

    def watch() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], _tree_memory_bytes(os.getpid()))
            time.sleep(0.2)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    start = time.perf_counter()
    try:
        envs.make_dataset(root / "demos", preset="default", seed=seed, workers=workers)
        elapsed = time.perf_counter() - start
        done.set()
        watcher.join()
        files = [p for p in (root / "demos").rglob("*") if p.is_file()]
        size = sum(p.stat().st_size for p in files)
        demos = len(list((root / "demos").glob("*/*/meta.json")))
        print(
            f"dataset (default preset, {workers} workers): {demos} demos in {elapsed:.1f} s, "
            f"{size / 2**20:.1f} MiB on disk, peak memory (PSS) of all processes "
            f"{peak[0] / 2**30:.2f} GiB"
        )
    finally:
        done.set()
        shutil.rmtree(root, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--expert-seeds", type=int, default=50)
    parser.add_argument("--failure-seeds", type=int, default=10)
    parser.add_argument("--max-episode-steps", type=int, default=100)
    parser.add_argument("--dataset", action="store_true", help="also time the default dataset")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    bench_speed(args.image_size, args.steps, args.seed)
    if args.expert_seeds or args.failure_seeds:
        bench_expert(args.expert_seeds, args.failure_seeds, args.max_episode_steps)
    if args.dataset:
        bench_dataset(args.workers, args.seed)


if __name__ == "__main__":
    main()
