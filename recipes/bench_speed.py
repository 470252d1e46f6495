"""Speed levers of the DDPG recipe (``recipes/ddpg_pour.py``), each timed against what it replaces.

Every measurement interleaves the variants (A, B, A, B, ...) in one process with one torch
thread, so that a busy machine slows them alike; it prints the median over the rounds.

- ``--embedding``: the default run's three embedding networks (the shipped state embedding and
  its reward ensemble's two members) on uint8 frames of the policy camera, as three
  ``ATNetEmbedding`` transforms one after the other (``env.fuse_embeddings=false``) and as one
  ``FusedEmbedding`` (``true``), at batch 1 (a collector step) and batch 10 (a batched
  evaluation step): CPU ms per frame, and the largest difference of their embeddings.
- ``--step``: the default run's train env (collector.backend=single) stepped by fixed random
  actions with separate and with fused networks: wall ms per step, frames per second, and the
  largest difference of their rewards.
- ``--eval``: one evaluation of the default run (``eval.episodes`` episodes of
  ``env.max_episode_steps`` steps, the recipe's eval env from ``make_envs``) as the old default
  ran it (one episode after the other, separate networks), serial with the fused networks, and
  batched with them (``eval.batched=true``, the new default): wall seconds, env frames per
  second, and each episode's return and beads next to the first variant's. ``--actor`` evaluates
  a DDPG run's kept actor (its ``checkpoint.pt``), so that pours are compared too; without it a
  fresh actor.
- ``--learner``: the population's updates after a collector batch (``Population.update``, the
  recipe's learning stage) with the config's learner and with ``--variant``'s overrides
  (default: the learner before, twice the updates per frame on half the batch, the same
  transitions sampled per frame), on a replay buffer of the default run's transitions (a real
  collector batch of random actions, written again and again): ms per update of each member,
  ms per collected frame, and the speed-up per frame.
- ``--runs RUN ...``: finished DDPG runs against the physical limit: each run's DDPG stage (wall
  seconds of collection, learning, in-process evaluation and collector start, from its
  ``throughput.json``) next to what its env frames cost the bare pour world (training frames plus
  every evaluation's frames, times the wall ms of one ``envs.PourEnv`` step with random actions
  and a reset every episode, timed here with the run's camera, size and beads, divided by the
  cores), and their ratio. Time it on idle cores, as the runs were.

Config overrides after the flags are the recipe's (e.g. ``expert.camera=third_person_7
embedding.shipped=one_view`` for the run an ``--actor`` was trained in); the expert is recorded
under ``run.root`` when missing, as the recipe does.

Examples:
    python recipes/bench_speed.py --embedding
    python recipes/bench_speed.py --eval --rounds 2
    python recipes/bench_speed.py --eval --actor runs/ddpg_pour/default/checkpoint.pt
    python recipes/bench_speed.py --learner --rounds 7
    python recipes/bench_speed.py --runs runs/ddpg_pour/default
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python recipes/bench_speed.py` from a checkout without install
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from atnet_rl.agents import buffer_rows, evaluate_policy  # noqa: E402
from atnet_rl.assets import shipped_checkpoint, shipped_ensemble  # noqa: E402
from atnet_rl.config import load_config  # noqa: E402
from atnet_rl.ddpg_recipe.config import DDPGConfig  # noqa: E402
from atnet_rl.ddpg_recipe.factories import (  # noqa: E402
    make_agent,
    make_buffer,
    make_envs,
    make_nstep,
    make_population,
)
from atnet_rl.ddpg_recipe.report import ddpg_stage_seconds  # noqa: E402
from atnet_rl.ddpg_recipe.stages import (  # noqa: E402
    check_inputs,
    checkpoint_seeds,
    embedding_source,
    ensemble_sources,
    ensure_expert,
)
from atnet_rl.nets import load_embedding_net  # noqa: E402
from atnet_rl.transforms import ATNetEmbedding, FusedEmbedding  # noqa: E402

CONFIG = ROOT / "recipes" / "configs" / "ddpg_pour.yaml"
RUN_FILES = ("config.yaml", "eval.json", "throughput.json")  # what --runs reads of a run
EVAL_SEED = 1_000_003  # the recipe's EVAL_SEED_OFFSET with seed 0: its evaluations' start poses


def cpu_name() -> str:
    """The CPU model and the cores this process may use."""
    model = platform.processor() or "unknown CPU"
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines()
                 if line.startswith("model name")]
        model = names[0] if names else model
    return f"{model}, {len(os.sched_getaffinity(0))} cores"


def interleaved(variants: dict[str, Callable[[], object]], rounds: int,
                clock: Callable[[], float]) -> dict[str, float]:
    """The median over ``rounds`` of each variant's seconds by ``clock``, the variants taking
    turns within each round."""
    seconds: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(rounds):
        for name, run in variants.items():
            start = clock()
            run()
            seconds[name].append(clock() - start)
    return {name: statistics.median(values) for name, values in seconds.items()}


def repeat(calls: int, fn: Callable[..., object], *args: object) -> None:
    for _ in range(calls):
        fn(*args)


def separate_embed(transforms: list[ATNetEmbedding], frames: torch.Tensor) -> list[torch.Tensor]:
    return [transform.embed(frames) for transform in transforms]


def bench_embedding(rounds: int, calls: int) -> None:
    nets = [load_embedding_net(path).eval()
            for path in (shipped_checkpoint("atnet"), *shipped_ensemble())]
    keys = [f"e{k}" for k in range(len(nets))]
    separate = [ATNetEmbedding(net, out_keys=[key]) for net, key in zip(nets, keys, strict=True)]
    fused = FusedEmbedding(nets, out_keys=keys)
    size = nets[0].image_size
    print(f"embedding: {len(nets)} shipped AT-Nets at {size} px (state + reward ensemble), "
          f"CPU ms per frame, median of {rounds} rounds of {calls} calls")
    print(f"  {'batch':>5}  {'separate':>9}  {'fused':>9}  {'speed-up':>8}  max |difference|")
    for batch in (1, 10):
        frames = torch.randint(0, 256, (batch, size, size, 3), dtype=torch.uint8,
                               generator=torch.Generator().manual_seed(batch))
        variants = {
            "separate": functools.partial(repeat, calls, separate_embed, separate, frames),
            "fused": functools.partial(repeat, calls, fused.embed, frames),
        }
        for run in variants.values():  # warm-up: the first calls allocate
            run()
        ms = {name: s / calls / batch * 1e3
              for name, s in interleaved(variants, rounds, time.process_time).items()}
        difference = (torch.stack(separate_embed(separate, frames), dim=-2)
                      - fused.embed(frames)).abs().max()
        print(f"  {batch:>5}  {ms['separate']:>9.3f}  {ms['fused']:>9.3f}  "
              f"{ms['separate'] / ms['fused']:>7.2f}x  {float(difference):.2e}")


def default_run(overrides: list[str]):
    """The recipe's config with ``overrides``, its embedding, ensemble and expert (recorded
    under ``run.root`` when missing)."""
    base = load_config(CONFIG, overrides, schema=DDPGConfig)
    user_video = check_inputs(base, ["atnet"])
    embedding = embedding_source(base, "atnet")
    ensemble = ensemble_sources(base)
    demo_seeds = set().union(checkpoint_seeds(embedding), *map(checkpoint_seeds, ensemble))
    return base, embedding, ensemble, ensure_expert(base, demo_seeds, user_video)


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def bench_step(overrides: list[str], rounds: int, steps: int, clock: str) -> None:
    base, embedding, ensemble, expert = default_run(overrides)
    envs = {}
    for fuse in (False, True):
        cfg = load_config(CONFIG, [*overrides, f"env.fuse_embeddings={str(fuse).lower()}",
                                   "eval.batched=false"], schema=DDPGConfig)
        built = make_envs(cfg, embedding, expert, ensemble=ensemble)
        built.eval.close()
        envs["fused" if fuse else "separate"] = built.train
    actions = torch.rand(steps, 6, generator=torch.Generator().manual_seed(0)) * 2 - 1
    rewards: dict[str, torch.Tensor] = {}

    def run(name: str) -> Callable[[], None]:
        def steps_of() -> None:
            env = envs[name]
            env.set_seed(base.seed)
            rewards[name] = env.rollout(steps, actions=actions, break_when_any_done=False)[
                "next", "reward"]
        return steps_of

    print(f"train env step ({len(ensemble) + 1} embedding nets, batch 1, fixed random "
          f"actions): {steps} steps per round, {clock} time, median of {rounds} rounds")
    seconds = interleaved({name: run(name) for name in envs}, rounds, CLOCKS[clock])
    for name, s in seconds.items():
        difference = (rewards[name] - rewards["separate"]).abs().max()
        print(f"  {name:<9} {s / steps * 1e3:7.2f} ms/step  {steps / s:6.1f} frames/s  "
              f"{seconds['separate'] / s:5.2f}x  max |reward - separate's| {float(difference):.2e}")
    for env in envs.values():
        env.close()


def bench_eval(overrides: list[str], rounds: int, actor_checkpoint: Path | None,
               clock: str) -> None:
    base, embedding, ensemble, expert = default_run(overrides)
    variants = {
        "serial, separate nets": ["env.fuse_embeddings=false", "eval.batched=false"],
        "serial, fused nets": ["env.fuse_embeddings=true", "eval.batched=false"],
        "batched, fused nets": ["env.fuse_embeddings=true", "eval.batched=true"],
    }
    episodes, steps = base.eval.episodes, base.env.max_episode_steps
    envs, results, built_in = {}, {}, {}
    for name, extra in variants.items():
        cfg = load_config(CONFIG, [*overrides, *extra], schema=DDPGConfig)
        start = time.perf_counter()
        built = make_envs(cfg, embedding, expert, ensemble=ensemble)
        built.eval.reset()  # a SerialEnv starts its worlds at the first call
        built_in[name] = time.perf_counter() - start
        built.train.close()
        envs[name] = built.eval
    actor = make_agent(base, envs["serial, separate nets"])[0]
    source = "a fresh actor"
    if actor_checkpoint is not None:
        kept = torch.load(actor_checkpoint, map_location="cpu", weights_only=False)["best_actor"]
        actor.load_state_dict(kept["weights"])
        source = f"the kept actor of {actor_checkpoint} ({kept['frames']} frames)"

    def evaluation(name: str) -> Callable[[], None]:
        def run() -> None:
            results[name] = evaluate_policy(envs[name], actor, episodes, steps,
                                            expert.joint_pos, base.eval.success_threshold,
                                            keep_frames=False, seed=EVAL_SEED, progress=False)
        return run

    print(f"evaluation: {episodes} episodes x {steps} steps, {len(ensemble) + 1} embedding "
          f"nets, {source}; {clock} time, median of {rounds} rounds")
    seconds = interleaved({name: evaluation(name) for name in variants}, rounds, CLOCKS[clock])
    first = next(iter(variants))
    for name, s in seconds.items():
        result, reference = results[name], results[first]
        returns = np.abs(np.subtract(result.returns, reference.returns)).max()
        same_beads = sum(a == b for a, b in zip(result.beads_in_target,
                                                reference.beads_in_target, strict=True))
        print(f"  {name:<22} {s:7.2f} s  {episodes * steps / s:6.1f} frames/s  "
              f"{seconds[first] / s:5.2f}x   mean return {np.mean(result.returns):9.4f}  "
              f"mean beads {np.mean(result.beads_in_target):.3f}  success "
              f"{result.summary()['success_rate']:.1f}  max |return - {first}'s| "
              f"{returns:.2e}, beads equal in {same_beads}/{episodes}; envs built in "
              f"{built_in[name]:.1f} s")
    print("  beads per episode:")
    for name in variants:
        print(f"    {name:<22} {np.round(results[name].beads_in_target, 3).tolist()}")
    for env in envs.values():
        env.close()


LEARNER_VARIANT = ("optim.utd_ratio=0.5", "buffer.batch_size=128")  # --variant's default


def bench_learner(overrides: list[str], rounds: int, variant: list[str], batches: int,
                  clock: str) -> None:
    base, embedding, ensemble, expert = default_run(overrides)
    built = make_envs(base, embedding, expert, ensemble=ensemble)
    actions = torch.rand(base.collector.frames_per_batch, 6,
                         generator=torch.Generator().manual_seed(0)) * 2 - 1
    built.train.set_seed(base.seed)
    data = built.train.rollout(len(actions), actions=actions, break_when_any_done=False)
    setups = {}
    for name, extra in {"config": [], " ".join(variant): variant}.items():
        cfg = load_config(CONFIG, [*overrides, *extra], schema=DDPGConfig)
        torch.manual_seed(cfg.seed)
        buffer, updates = make_buffer(cfg)
        rows = buffer_rows(data, make_nstep(cfg))
        for _ in range(cfg.buffer.capacity // 10 // len(rows)):  # a tenth of the buffer full
            buffer.extend(rows)
        setups[name] = (make_population(cfg, built.eval), buffer, rows, updates)
    built.eval.close(raise_if_closed=False)
    built.train.close()

    def learning(name: str) -> Callable[[], None]:
        population, buffer, rows, updates = setups[name]

        def run() -> None:
            for _ in range(batches):  # as the recipe's loop: a batch written, then its updates
                buffer.extend(rows)
                population.update(buffer, updates)
        return run

    frames = batches * base.collector.frames_per_batch
    print(f"learner: {base.population.size} members, {batches} collector batches of "
          f"{base.collector.frames_per_batch} frames per round; {clock} time, median of "
          f"{rounds} rounds")
    seconds = interleaved({name: learning(name) for name in setups}, rounds, CLOCKS[clock])
    for name, s in seconds.items():
        population, buffer, _, updates = setups[name]
        per_update = s / (batches * updates * population.size) * 1e3
        print(f"  {name:<40} {updates:3d} updates of {buffer.batch_size:3d} a batch  "
              f"{per_update:6.2f} ms an update  {s / frames * 1e3:6.2f} ms a frame  "
              f"{seconds['config'] / s:5.2f}x")


def bare_step_ms(image_size: int, camera: str, num_beads: int, episode_steps: int,
                 episodes: int) -> float:
    """Wall ms per step of the bare pour world, ``episodes`` episodes of random actions, each
    reset included."""
    import envs

    env = envs.PourEnv(image_size=image_size, policy_camera=camera, num_beads=num_beads,
                       max_episode_steps=episode_steps, terminate_on_failure=False)
    rng = np.random.default_rng(0)
    try:
        env.reset(seed=0)  # the first reset loads the assets
        start = time.perf_counter()
        for episode in range(episodes):
            env.reset(seed=episode + 1)
            for _ in range(episode_steps):
                env.step(rng.uniform(-1.0, 1.0, size=6).astype(np.float32))
        return 1000 * (time.perf_counter() - start) / (episodes * episode_steps)
    finally:
        env.close()


def run_frames(cfg: Any, summary: dict[str, Any]) -> int:
    """The env frames of a finished run (its config and ``eval.json``): the training frames and
    every evaluation's, each member's during training and the final one's (full-length
    episodes, as the recipe's episodes are)."""
    during = len(summary["evaluations"]) * int(summary.get("population", 1)) * cfg.eval.episodes
    return int(summary["frames"]) + (during + cfg.eval.final_episodes) * cfg.env.max_episode_steps


def bench_runs(runs: list[Path], episodes: int) -> None:
    from omegaconf import OmegaConf

    cores = len(os.sched_getaffinity(0))
    print(f"runs against the bare env on {cores} cores (its step timed over {episodes} episodes)")
    print(f"  {'run':<36} {'frames':>7} {'DDPG stage':>11} {'bare env':>9} {'ratio':>6}")
    for run in runs:
        cfg = OmegaConf.load(run / "config.yaml")
        summary = json.loads((run / "eval.json").read_text())
        times = json.loads((run / "throughput.json").read_text())
        frames, stage = run_frames(cfg, summary), ddpg_stage_seconds(times)
        step = bare_step_ms(cfg.env.image_size, cfg.env.policy_camera, cfg.env.num_beads,
                            cfg.env.max_episode_steps, episodes)
        bare = frames * step / 1000 / cores
        print(f"  {str(run):<36} {frames:7d} {stage:9.0f} s {bare:7.0f} s {stage / bare:6.2f}"
              f"   ({step:.2f} ms a step)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--embedding", action="store_true", help="the fused forward")
    parser.add_argument("--step", action="store_true", help="the train env's step, fused")
    parser.add_argument("--steps", type=int, default=160, help="--step: steps per round")
    parser.add_argument("--eval", action="store_true", help="the batched evaluation")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds per lever")
    parser.add_argument("--calls", type=int, default=40, help="--embedding: calls per round")
    parser.add_argument("--actor", type=Path, default=None,
                        help="--eval: a DDPG run's checkpoint.pt whose kept actor evaluates")
    parser.add_argument("--learner", action="store_true", help="the population's updates")
    parser.add_argument("--variant", nargs="+", default=list(LEARNER_VARIANT),
                        help="--learner: the overrides timed against the config's learner")
    parser.add_argument("--batches", type=int, default=5,
                        help="--learner: collector batches of updates per round")
    parser.add_argument("--runs", type=Path, nargs="+", default=None,
                        help="finished DDPG runs against the bare env's cost of their frames")
    parser.add_argument("--env-episodes", type=int, default=5,
                        help="--runs: episodes to time the bare env step over")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                        help="--step, --eval, --learner: wall time, or this process's CPU "
                             "time (the envs and networks all run in it), which other work "
                             "on the cores disturbs less")
    args, overrides = parser.parse_known_args()
    if not (args.embedding or args.step or args.eval or args.learner or args.runs):
        parser.error("pick at least one of --embedding, --step, --eval, --learner, --runs")
    for run in args.runs or []:
        missing = [name for name in RUN_FILES if not (run / name).is_file()]
        if missing:
            print(f"bench_speed.py: error: {run} has no {', '.join(missing)}: not a finished "
                  "DDPG run", file=sys.stderr)
            sys.exit(2)
    torch.set_num_threads(1)  # the recipe's num_threads
    print(f"machine: {cpu_name()}; torch {torch.__version__}, 1 thread")
    if args.embedding:
        bench_embedding(args.rounds, args.calls)
    if args.step:
        bench_step(overrides, args.rounds, args.steps, args.clock)
    if args.eval:
        bench_eval(overrides, args.rounds, args.actor, args.clock)
    if args.learner:
        bench_learner(overrides, args.rounds, args.variant, args.batches, args.clock)
    if args.runs:
        bench_runs(args.runs, args.env_episodes)


if __name__ == "__main__":
    main()
