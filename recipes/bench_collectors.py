"""Env frames per second with learning, and the start-up cost, of each ``collector.backend``.

Runs ``recipes/ddpg_pour.py`` once per setting, each in a fresh process, with the same budget
(``--frames`` frames in 160-frame batches, one agent, the same number of updates), the
``joints`` reward (no embedding training; the embedding of ``--checkpoint`` is still computed
for the state) and no evaluation during training, then prints each run's ``throughput.json``
side by side. With ``--reward default`` the runs pay the default run's reward instead: the
shipped embedding and the worst case with its shipped ensemble, three embeddings per frame.

- ``single``, 1 worker: TorchRL's ``Collector``, env and embedding in the learner's process;
- ``single``, 2 ParallelEnv workers: the embedding once, in the learner's process;
- ``pipelined``, 1 worker: TorchRL's ``Collector`` in a second process, one batch ahead, which
  collects the next batch while the learner learns;
- ``multi_sync``, 2 collectors: two processes, each with its env, embedding and policy copy;
- ``ray``, 2 workers: the same in two Ray actors on a local cluster started by the run.

``collector start`` is the time to build the collectors (processes, the Ray cluster, the
workers' envs); ``process`` is the whole recipe run (imports, the final one-episode evaluation
and the outputs included).

Examples:
    python recipes/bench_collectors.py
    python recipes/bench_collectors.py --frames 8000 --backends multi_sync ray
    python recipes/bench_collectors.py --reward default --backends single multi_sync
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from atnet_rl.assets import shipped_checkpoint

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ddpg_pour.py"
BATCH = 160  # two 80-step episodes: one per worker of the two-worker settings
SETTINGS = {  # run name: (what the table calls it, backend, overrides)
    "single_1": ("single, 1 worker", "single", []),
    "single_2": ("single, 2 ParallelEnv workers", "single", ["collector.num_workers=2"]),
    "pipelined_1": ("pipelined, 1 worker process", "pipelined", []),
    "multi_sync_2": ("multi_sync, 2 collectors", "multi_sync", ["collector.num_collectors=2"]),
    "ray_2": ("ray, 2 workers (local cluster)", "ray",
              ["collector.num_collectors=2", "collector.ray.num_cpus=2"]),
}


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=4000, help="env frames per setting")
    parser.add_argument("--backends", nargs="+",
                        default=["single", "pipelined", "multi_sync", "ray"],
                        help="the settings of these backends only")
    parser.add_argument("--checkpoint", type=Path, default=shipped_checkpoint("atnet"),
                        help="an AT-Net checkpoint at 64 px (default: the shipped one)")
    parser.add_argument("--reward", choices=["joints", "default"], default="joints",
                        help="joints: the joints ceiling; default: the default run's reward (the "
                             "shipped embedding's worst case with the shipped ensemble; "
                             "--checkpoint is not used)")
    parser.add_argument("--run-root", type=Path, default=None,
                        help="where the runs land (default: a temporary directory)")
    return parser.parse_args()


def run_setting(run_name: str, backend: str, extra: list[str], args: argparse.Namespace,
                run_root: Path) -> dict[str, float]:
    """One recipe run in a fresh process; its throughput.json and the process's wall time."""
    reward = (["reward.source=joints", f"embedding.checkpoints.atnet={args.checkpoint}"]
              if args.reward == "joints" else [])
    overrides = [
        *reward, f"collector.total_frames={args.frames}",
        f"collector.frames_per_batch={BATCH}", f"collector.backend={backend}", *extra,
        "population.size=1", "eval.every_frames=0", "eval.final_episodes=1",
        "logger.use_wandb=false",
        f"run.checkpoint_every_frames={args.frames}", f"run.root={run_root}",
        f"run.name={run_name}",
    ]
    env = {**os.environ, "WANDB_MODE": "disabled", "RL_WARNINGS": "False"}
    start = time.perf_counter()
    result = subprocess.run([sys.executable, str(RECIPE), *overrides], capture_output=True,
                            text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - start
    if result.returncode != 0:
        raise RuntimeError(f"{run_name}: the recipe failed:\n{result.stderr[-3000:]}")
    numbers = json.loads((run_root / run_name / "throughput.json").read_text())
    return {**numbers, "process_s": wall}


def main() -> None:
    args = parse_args()
    run_root = args.run_root or Path(tempfile.mkdtemp(prefix="bench_collectors_"))
    rows = {}
    for run_name, (label, backend, extra) in SETTINGS.items():
        if backend in args.backends:
            print(f"{label} ...", flush=True)
            rows[label] = run_setting(run_name, backend, extra, args, run_root)
    reward = "reward.source=joints" if args.reward == "joints" else "the default reward"
    print(f"\n{args.frames} env frames in {BATCH}-frame batches, {reward}, "
          f"learning as configured (runs in {run_root})\n")
    print("| setting | collector start (s) | env frames/s collecting | "
          "env frames/s with learning | process (s) |")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['collector_start_s']:.1f} | {r['env_frames_per_second']:.1f} | "
              f"{r['frames_per_second_with_learning']:.1f} | {r['process_s']:.1f} |")


if __name__ == "__main__":
    main()
