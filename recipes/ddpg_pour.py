"""DDPG learns to pour by imitating one expert video through an AT-Net embedding (paper II-C).

    python recipes/ddpg_pour.py                        # the whole pipeline on 2 CPU cores
    python recipes/ddpg_pour.py reward.source=joints   # the ceiling: a perfect reward
    python recipes/ddpg_pour.py compare=true           # AT-Net vs TCN, same seed and budget
    python recipes/ddpg_pour.py preset=paper           # the paper's scale (GPU / a long night)
    python recipes/ddpg_pour.py expert.video=my_pour.mp4 env.layout=random

Config: ``recipes/configs/ddpg_pour.yaml`` (every key commented). Stages, each reused when its
output is under ``runs/``: demos -> expert video -> embedding (``atnet_rl.ddpg_recipe``) ->
DDPG (the loop below) -> evaluation. Outputs in ``runs/ddpg_pour/<run.name>/``: ``config.yaml``,
``metrics.csv``, ``evaluations.csv``, ``eval.json``, ``reward_curve.png``, ``eval_curve.png``,
``eval_side_by_side.mp4``, ``checkpoint.pt`` (+ ``replay_buffer_<frames>/``), ``throughput.json``.
A killed run resumes from ``checkpoint.pt`` when started again with the same ``run.name``.
"""

from __future__ import annotations

import functools
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import tqdm

from atnet_rl.agents import (
    ExpertVideo,
    Progress,
    StageTimer,
    TrainingCheckpoint,
    buffer_rows,
)
from atnet_rl.agents.collectors import in_flight, shutdown
from atnet_rl.config import load_config, run_cli, save_config, to_dict
from atnet_rl.ddpg_recipe.config import DDPGConfig
from atnet_rl.ddpg_recipe.factories import (
    evaluates_in_background,
    make_buffer,
    make_envs,
    make_evaluator,
    make_nstep,
    make_population,
    make_train_collector,
)
from atnet_rl.ddpg_recipe.report import (
    print_report,
    run_summary,
    write_comparison,
    write_run_outputs,
)
from atnet_rl.ddpg_recipe.stages import (
    check_inputs,
    ensemble_sources,
    ensure_demos_and_expert,
    ensure_embedding,
)
from atnet_rl.files import file_digest
from atnet_rl.memory import peak_memory_bytes
from atnet_rl.run_logger import RunLogger

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "recipes" / "configs" / "ddpg_pour.yaml"
FINAL_EVAL_SEED_OFFSET = 2_000_003  # other start poses than the evaluations during training


def log_evaluations(rows: list[dict[str, float]], logger: RunLogger, bar: tqdm.tqdm,
                    step: int) -> int:
    """Logs each evaluation's metrics at ``step`` (the frames when its result came in), shows
    the last on the progress bar; returns how many there were."""
    for row in rows:
        logger.log(row, step=step)
        bar.set_postfix(success=row["eval_success_rate"],
                        beads=f"{row['eval_mean_beads_in_target']:.2f}")
    return len(rows)


def train_ddpg(
    cfg: DDPGConfig, embedding_checkpoint: Path, expert: ExpertVideo, run_dir: Path,
) -> dict[str, Any]:
    """Trains and evaluates one DDPG agent; resumes from ``run_dir/checkpoint.pt`` if present."""
    checkpoint, progress, timer = TrainingCheckpoint(run_dir), Progress(), StageTimer()
    ensemble = ensemble_sources(cfg)
    digest = "+".join(file_digest(p) for p in [embedding_checkpoint, *ensemble])
    stored = checkpoint.start(cfg.population.size, evaluates_in_background(cfg), digest)
    save_config(cfg, run_dir / "config.yaml")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    first_episode = len(stored["progress"]["episodes"]) if stored else 0  # the episodes' seeds
    envs = make_envs(cfg, embedding_checkpoint, expert, first_episode, ensemble)
    population = make_population(cfg, envs.eval)
    evaluator = make_evaluator(cfg, envs, population, expert, progress, timer)
    buffer, updates_per_batch = make_buffer(cfg)
    nstep = make_nstep(cfg)
    parts = dict(exploration=population.policy[-1], progress=progress,
                 **population.learner_parts())
    state = checkpoint.load(buffer, **parts) if stored else {}
    save = functools.partial(checkpoint.save, buffer, embedding_digest=digest, **parts)
    frames_per_batch, total_frames = cfg.collector.frames_per_batch, cfg.collector.total_frames
    if state:
        evaluator.load_state_dict(state)
        timer.load_state_dict(progress.seconds)
        print(f"{run_dir}: resuming from {checkpoint.path} at {progress.frames} frames")
    population.start_at(progress.frames // frames_per_batch)
    logger = RunLogger(run_dir, project=cfg.logger.project, config=to_dict(cfg),
                       use_wandb=cfg.logger.use_wandb,
                       resume_step=progress.frames if state else None)
    threads = torch.get_num_threads()
    with timer.stage("collector_start"):  # None for a run resumed with its budget collected
        collector = make_train_collector(cfg, envs, population, progress.frames,
                                         state.get("collector_in_flight"), timer)
    if state:  # after the collector, which draws from torch's RNG when it is built
        torch.set_rng_state(state["torch_rng"])
    bar = tqdm.tqdm(total=total_frames, initial=progress.frames, desc="ddpg frames", unit="frame")
    start = time.perf_counter()
    # not `collector or ()`: TorchRL 0.14.1's RayCollector cannot answer the len() it calls
    for data in collector if collector is not None else ():
        timer.add("collect", time.perf_counter() - start)
        bar.update(data.numel())
        member = population.label_of_batch(progress.frames // frames_per_batch)
        for episode in progress.add_batch(data, member):
            logger.log(episode, step=progress.frames)
        buffer.extend(buffer_rows(data, nstep))
        metrics: dict[str, float] = {}
        if progress.frames >= cfg.collector.init_random_frames:
            with timer.stage("learning"):
                metrics = population.update(buffer, updates_per_batch)
        with timer.stage("collect"):  # the next batch: its member, with the weights just learned
            population.ready(progress.frames // frames_per_batch)
            collector.update_policy_weights_()
        done = progress.frames >= total_frames
        with timer.stage("eval"):
            log_evaluations(evaluator.after_batch(progress.frames, done), logger, bar,
                            progress.frames)
        logger.log(metrics, step=progress.frames)
        progress.seconds = timer.state_dict()
        if progress.frames % cfg.run.checkpoint_every_frames < frames_per_batch or done:
            save(progress.frames, collector_in_flight=in_flight(collector),
                 **evaluator.state_dict())
        start = time.perf_counter()
    shutdown(collector, envs.train, threads)
    with timer.stage("eval"):  # a run resumed with its budget collected: the one under way
        if log_evaluations(evaluator.finish(), logger, bar, progress.frames):
            progress.seconds = timer.state_dict()
            save(progress.frames, collector_in_flight=None, **evaluator.state_dict())
    bar.close()
    with timer.stage("eval"):  # the kept actor (the agent's own reward; the beads are not used)
        result, actor = evaluator.final(cfg.eval.final_episodes,
                                        cfg.seed + FINAL_EVAL_SEED_OFFSET, cfg.eval.keep_best)
    evaluator.close()
    summary = run_summary(result, actor, progress, population, architecture=envs.net.architecture,
                          reward_source=cfg.reward.source,
                          embedding_checkpoint=embedding_checkpoint, expert=expert)
    logger.log({"final_mean_return": summary["mean_return"],
                "final_success_rate": summary["success_rate"]}, step=progress.frames)
    logger.close()
    outputs = write_run_outputs(run_dir, summary, progress, timer, result.frames, expert,
                                cfg.logger.reward_window, cfg.eval.video_fps)
    return {**outputs, "summary": summary, "episodes": progress.episodes}


def main(overrides: Sequence[str] = (), config_path: str | Path = CONFIG) -> dict[str, Any]:
    """Runs the pipeline the config describes; returns the paths and numbers it produced."""
    cfg = load_config(config_path, list(overrides), schema=DDPGConfig)
    architectures = ["atnet", "tcn"] if cfg.compare else [cfg.embedding.architecture]
    user_video = check_inputs(cfg, architectures)
    base = Path(cfg.run.root) / cfg.run.name
    run_dirs = {name: base / name if cfg.compare else base for name in architectures}
    for run_dir in run_dirs.values():  # a run that cannot resume stops before any work
        TrainingCheckpoint(run_dir).resumable(cfg.population.size, evaluates_in_background(cfg))
    if cfg.num_threads > 0:
        torch.set_num_threads(cfg.num_threads)
    stages, started = StageTimer(), time.perf_counter()
    dataset, expert = ensure_demos_and_expert(cfg, architectures, user_video, stages)
    runs = {}
    for name in architectures:
        with stages.stage(f"embedding_{name}"):
            embedding = ensure_embedding(cfg, name, dataset, ROOT / cfg.embedding.config_dir)
        with stages.stage(f"ddpg_{name}"):
            runs[name] = train_ddpg(cfg, embedding, expert, run_dirs[name])
    result: dict[str, Any] = {"runs": runs, "stages": stages.seconds}
    if cfg.compare:
        result["comparison"] = write_comparison(base, runs, cfg.logger.reward_window)
    result["wall_time_s"] = time.perf_counter() - started
    result["peak_memory"] = peak_memory_bytes()
    print_report(result)
    return result


if __name__ == "__main__":
    run_cli(main, sys.argv[1:], __doc__, CONFIG.relative_to(ROOT))
