"""DDPG learns to pour by imitating one expert video through an AT-Net embedding (paper II-C).

    python recipes/ddpg_pour.py                        # the whole pipeline on 2 CPU cores
    python recipes/ddpg_pour.py reward.source=joints   # the ceiling: a perfect reward
    python recipes/ddpg_pour.py compare=true           # AT-Net vs TCN, same seed and budget
    python recipes/ddpg_pour.py preset=paper           # the paper's scale (GPU / a long night)
    python recipes/ddpg_pour.py refresh.every_frames=4000  # beyond the paper: refresh the reward
    python recipes/ddpg_pour.py expert.video=my_pour.mp4 env.layout=random

Config: ``recipes/configs/ddpg_pour.yaml`` (every key commented). Stages, each reused when its
output is under ``runs/``: demos -> expert video -> embedding (``atnet_rl.agents.stages``) -> DDPG
(the loop below) -> evaluation. Outputs in ``runs/ddpg_pour/<run.name>/``: ``config.yaml``,
``metrics.csv``, ``evaluations.csv``, ``eval.json``, ``reward_curve.png``, ``eval_curve.png``,
``eval_side_by_side.mp4``, ``checkpoint.pt`` (+ ``replay_buffer_<frames>/``), ``throughput.json``,
and with ``refresh.every_frames`` the refreshed reward network, ``reward_embedding.pt``.
A killed run resumes from ``checkpoint.pt`` when started again with the same ``run.name``.
"""

from __future__ import annotations

import copy
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import tqdm
from omegaconf import DictConfig
from torchrl.envs import EnvBase

from atnet_rl.agents import (
    NOT_FOR_BUFFER,
    BestActor,
    ExpertVideo,
    PipelinedCollector,
    Progress,
    StageTimer,
    TrainingCheckpoint,
    evaluate_policy,
    make_collector,
    strip_for_buffer,
)
from atnet_rl.agents.background_eval import EvaluationRequest, EvaluationSettings
from atnet_rl.agents.ddpg_config import DDPGConfig
from atnet_rl.agents.factories import (
    evaluates_in_background,
    make_background_eval,
    make_buffer,
    make_cluster,
    make_envs,
    make_nstep,
    make_population,
    make_refresh,
    make_selection,
)
from atnet_rl.agents.imitation_env import view_keys
from atnet_rl.agents.refresh import FRAME_INDEX_KEY
from atnet_rl.agents.report import print_report, write_comparison, write_run_outputs
from atnet_rl.agents.stages import (
    LABELS,
    check_inputs,
    checkpoint_seeds,
    dataset_seeds,
    embedding_source,
    ensemble_sources,
    ensure_demos,
    ensure_embedding,
    ensure_expert,
)
from atnet_rl.config import ConfigError, load_config, run_cli, save_config, to_dict
from atnet_rl.files import file_digest, torch_save
from atnet_rl.logging import RunLogger
from atnet_rl.memory import peak_memory_bytes
from atnet_rl.nets.checkpoint import read_checkpoint

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "recipes" / "configs" / "ddpg_pour.yaml"
EVAL_SEED_OFFSET = 1_000_003  # start poses of the evaluations during training
FINAL_EVAL_SEED_OFFSET = 2_000_003  # other start poses for the final evaluation


def check_resume(cfg: DictConfig, checkpoint: TrainingCheckpoint) -> dict[str, Any] | None:
    """The state of the run ``checkpoint`` holds, once checked to be one that ``cfg`` can
    continue (a readable checkpoint naming a buffer of data inside its run directory, the same
    population, an evaluation under way only where one can run); None for a new run. Reads only.
    """
    if not checkpoint.exists():
        return None
    stored = checkpoint.peek()
    checkpoint.buffer_dir(stored)
    stored_size = 1 + sum(key.startswith("learner_") for key in stored)
    if stored_size != cfg.population.size:
        raise ConfigError(f"{checkpoint.path} holds a population of {stored_size}, the config "
                          f"asks for population.size={cfg.population.size}: use another "
                          "run.name")
    if stored.get("pending_evaluation") is not None and not evaluates_in_background(cfg):
        raise ConfigError(f"{checkpoint.path} holds an evaluation that was running in the "
                          "background: resume with eval.background=true (and neither "
                          "refresh.every_frames nor eval.select_cameras)")
    return stored


def train_ddpg(
    cfg: DictConfig, embedding_checkpoint: Path, expert: ExpertVideo, run_dir: Path,
    dataset: Path | None = None, architecture: str = "atnet",
) -> dict[str, Any]:
    """Trains and evaluates one DDPG agent; resumes from ``run_dir/checkpoint.pt`` if present.
    ``dataset``: the demos a refresh trains on (``refresh.every_frames`` set)."""
    checkpoint, progress, best = TrainingCheckpoint(run_dir), Progress(), BestActor()
    first_episode = 0
    ensemble = ensemble_sources(cfg)
    embedding_digest = "+".join(file_digest(p) for p in [embedding_checkpoint, *ensemble])
    stored = check_resume(cfg, checkpoint)
    if stored is not None:
        if stored.get("embedding_digest", embedding_digest) != embedding_digest:
            raise ConfigError(
                f"{checkpoint.path} was trained with another embedding than {embedding_checkpoint}"
                + (f" with the reward ensemble {[str(p) for p in ensemble]}" if ensemble
                   else "")
                + " (its states and rewards would not match): use another run.name"
            )
        first_episode = len(stored["progress"]["episodes"])  # fixes the next episodes' seeds
    # Accepted: only now is the run directory written (a refused resume leaves it as it was).
    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoint.clean()
    save_config(cfg, run_dir / "config.yaml")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    envs = make_envs(cfg, embedding_checkpoint, expert, first_episode, ensemble)
    net, train_env, eval_env = envs.net, envs.train, envs.eval
    refresh = make_refresh(cfg, envs, expert, dataset, ROOT / cfg.embedding.config_dir,
                           architecture)
    parts = {"refresh": refresh} if refresh is not None else {}
    not_for_buffer = NOT_FOR_BUFFER + (("pixels", view_keys(cfg.refresh.camera)[0])
                                       if refresh is not None else ())

    scorers = make_selection(cfg, envs, expert)
    population = make_population(cfg, eval_env)
    actor, policy = population.actors[0], population.policy
    settings = EvaluationSettings(cfg.eval.episodes, cfg.env.max_episode_steps,
                                  cfg.seed + EVAL_SEED_OFFSET, cfg.eval.success_threshold,
                                  expert.joint_pos)
    background = make_background_eval(cfg, envs, actor, settings)
    buffer, updates_per_batch = make_buffer(cfg)
    nstep = make_nstep(cfg)
    frames_per_batch = cfg.collector.frames_per_batch
    state = None
    if checkpoint.exists():
        state = checkpoint.load(buffer, exploration=policy[-1], progress=progress,
                                best_actor=best, **population.learner_parts(), **parts)
        population.collect_with(population.member_of_batch(progress.frames // frames_per_batch))
        pending = state.get("pending_evaluation")
        if pending is not None:  # due before the checkpoint, its result not yet kept
            background.submit(EvaluationRequest.from_state_dict(pending))
        print(f"{run_dir}: resuming from {checkpoint.path} at {progress.frames} frames")
    logger = RunLogger(run_dir, project=cfg.logger.project, config=to_dict(cfg),
                       use_wandb=cfg.logger.use_wandb,
                       resume_step=progress.frames if state else None)
    total_frames = cfg.collector.total_frames
    collector, threads = None, torch.get_num_threads()
    timer = StageTimer()
    timer.load_state_dict(progress.seconds)
    if progress.frames < total_frames:
        with timer.stage("collector_start"):
            collector = make_collector(
                train_env, policy, frames_per_batch, total_frames - progress.frames,
                max(cfg.collector.init_random_frames - progress.frames, 0),
                backend=cfg.collector.backend, cluster=make_cluster(cfg), seed=cfg.seed,
                first_batch=progress.frames // frames_per_batch,
                in_flight=state.get("collector_in_flight") if state is not None else None)
    if state is not None:  # after the collector, which draws from torch's RNG when it is built
        torch.set_rng_state(state["torch_rng"])

    def evaluate(episodes: int = settings.episodes, seed: int = settings.seed,
                 keep_frames: bool = False, member: int = 0):
        return evaluate_policy(eval_env, population.actors[member], episodes,
                               settings.max_steps, settings.expert_joint_pos,
                               settings.success_threshold,
                               keep_frames=keep_frames, seed=seed, scorers=scorers)

    def keep(request: EvaluationRequest, members: list[dict[str, Any]]) -> dict[str, float]:
        """Keeps an evaluation's results (each member's summary) and the best actor."""
        top = max(range(population.size), key=lambda k: members[k]["selection_score"])
        if best.offer(request.weights[top], members[top]["selection_score"], request.frames,
                      member=top) and refresh is not None:
            best.reward_version = refresh.count
        bar.set_postfix(success=members[top]["success_rate"],
                        beads=f"{members[top]['mean_beads_in_target']:.2f}")
        return progress.add_evaluation(members, top, frames=request.frames)

    def collect_background() -> dict[str, float]:
        request, members, seconds = background.collect()
        timer.add("eval_worker", seconds)
        return keep(request, members)

    def save() -> None:
        pending = background.pending if background is not None else None
        checkpoint.save(buffer, progress.frames, exploration=policy[-1], progress=progress,
                        best_actor=best, embedding_digest=embedding_digest,
                        pending_evaluation=None if pending is None else pending.state_dict(),
                        collector_in_flight=collector.state_dict() if ahead else None,
                        **population.learner_parts(), **parts)

    def rescore(weights: dict[str, torch.Tensor]) -> float:
        """The evaluation score of ``weights`` under the reward as it is now."""
        current = copy.deepcopy(actor.state_dict())
        actor.load_state_dict(weights)
        score = evaluate().summary()["selection_score"]
        actor.load_state_dict(current)
        return score

    every, save_every = cfg.eval.every_frames, cfg.run.checkpoint_every_frames
    refresh_every = cfg.refresh.every_frames
    bar = tqdm.tqdm(total=total_frames, initial=progress.frames, desc="ddpg frames", unit="frame")
    start = time.perf_counter()
    # Not `collector or ()`: truth-testing calls len(collector), which TorchRL 0.14.1's
    # RayCollector cannot answer (it never sets requested_frames_per_batch).
    ahead = isinstance(collector, PipelinedCollector)
    for data in collector if collector is not None else ():
        timer.add("collect", time.perf_counter() - start)
        policy[-1].step(data.numel())
        member = population.member_of_batch(progress.frames // frames_per_batch)
        if ahead:  # the next batch now, collected while this one is learned from
            timer.add("collect_worker", collector.batch_seconds)
            population.collect_with(population.member_of_batch(
                progress.frames // frames_per_batch + 1))
            collector.update_policy_weights_()
        bar.update(data.numel())
        for episode in progress.add_batch(data, member if population.size > 1 else None):
            logger.log(episode, step=progress.frames)
        if refresh is not None:
            data.set(FRAME_INDEX_KEY, refresh.add_batch(data))
        if nstep is not None:  # batches end at episode ends, so no n-step target is cut short
            data = nstep(data.clone() if data.ndim > 1 else data.unsqueeze(0))
        buffer.extend(strip_for_buffer(data, not_for_buffer))
        metrics: dict[str, float] = {}
        if progress.frames >= cfg.collector.init_random_frames:
            with timer.stage("learning"):
                metrics.update(population.update(buffer, updates_per_batch))
            if refresh is not None and progress.frames % refresh_every < frames_per_batch:
                with timer.stage("refresh"):
                    metrics.update(refresh.refresh(buffer))
        # The next batch is collected with the weights just learned, of the member whose turn
        # it is (the single backend runs this very policy; multi_sync and ray get a copy of its
        # weights now, a cost of collection; pipelined got its copy above).
        if not ahead:
            with timer.stage("collect"):
                population.collect_with(population.member_of_batch(progress.frames
                                                                   // frames_per_batch))
                collector.update_policy_weights_()
        if every and progress.frames % every < frames_per_batch:
            with timer.stage("eval"):
                request = EvaluationRequest.of(progress.frames, population.actors)
                if background is not None:  # the last one's result now, this one's at the next
                    if background.pending is not None:
                        logger.log(collect_background(), step=progress.frames)
                    background.submit(request)
                else:
                    # Returns under two refreshes' rewards do not compare: score the kept one
                    # again.
                    if refresh is not None and best.weights is not None \
                            and best.reward_version != refresh.count:
                        best.score, best.reward_version = rescore(best.weights), refresh.count
                    metrics.update(keep(request, [evaluate(member=k).summary()
                                                  for k in range(population.size)]))
        if background is not None and background.pending is not None \
                and progress.frames >= total_frames:  # so that the last checkpoint holds its result
            with timer.stage("eval"):
                logger.log(collect_background(), step=progress.frames)
        logger.log(metrics, step=progress.frames)
        progress.seconds = timer.state_dict()
        if progress.frames % save_every < frames_per_batch or progress.frames >= total_frames:
            save()
        start = time.perf_counter()
    bar.close()
    if background is not None:
        if background.pending is not None:  # resumed with a budget that ended at the checkpoint
            with timer.stage("eval"):
                logger.log(collect_background(), step=progress.frames)
            progress.seconds = timer.state_dict()
            save()
        background.close()
    if collector is not None:
        collector.shutdown()
    torch.set_num_threads(threads)  # MultiSyncCollector's shutdown raises this process's count
    if isinstance(train_env, EnvBase):  # the other backends' envs lived in their workers
        train_env.close(raise_if_closed=False)

    # The final evaluation, on start poses no evaluation during training saw, of the actor with
    # the best evaluation score (the reward the agent is trained on, seen from the policy camera
    # and each eval.select_cameras; the beads are not used).
    final_actor = "last"
    if cfg.eval.keep_best and best.weights is not None:
        actor.load_state_dict(best.weights)
        final_actor = (f"best (evaluation {'score' if scorers else 'return'} at {best.frames} "
                       "frames" + (f", member {best.member}" if population.size > 1 else "")
                       + ")")
    with timer.stage("eval"):
        result = evaluate(cfg.eval.final_episodes, cfg.seed + FINAL_EVAL_SEED_OFFSET, True)
    eval_env.close()
    summary = {
        **result.summary(), "architecture": LABELS[net.architecture],
        "reward_source": cfg.reward.source, "actor": final_actor,
        "embedding_checkpoint": str(embedding_checkpoint), "expert_video": str(expert.source),
        "expert_frames": expert.report,
        "frames": progress.frames, "updates": population.learners[0].updates,
        "population": population.size,
        "train_episodes": len(progress.episodes), "evaluations": progress.evaluations,
    }
    logger.log({"final_mean_return": summary["mean_return"],
                "final_success_rate": summary["success_rate"]}, step=progress.frames)
    logger.close()
    outputs = write_run_outputs(run_dir, summary, progress, timer, result.frames, expert,
                                cfg.logger.reward_window, cfg.eval.video_fps)
    if refresh is not None:  # the reward's network as it ended, for bench_reward.py
        outputs["reward_embedding"] = run_dir / "reward_embedding.pt"
        torch_save(refresh.checkpoint(read_checkpoint(embedding_checkpoint)),
                   outputs["reward_embedding"])
    return {**outputs, "summary": summary, "episodes": progress.episodes}


def main(overrides: Sequence[str] = (), config_path: str | Path = CONFIG) -> dict[str, Any]:
    """Runs the pipeline the config describes; returns the paths and numbers it produced."""
    cfg = load_config(config_path, list(overrides), schema=DDPGConfig)
    architectures = ["atnet", "tcn"] if cfg.compare else [cfg.embedding.architecture]
    user_video = check_inputs(cfg, architectures)
    base = Path(cfg.run.root) / cfg.run.name
    run_dirs = {name: base / name if cfg.compare else base for name in architectures}
    for run_dir in run_dirs.values():  # a run that cannot resume stops before any work
        check_resume(cfg, TrainingCheckpoint(run_dir))
    if cfg.num_threads > 0:
        torch.set_num_threads(cfg.num_threads)
    stages, started = StageTimer(), time.perf_counter()
    sources = {name: embedding_source(cfg, name) for name in architectures}
    dataset = None
    demo_seeds = set().union(*(checkpoint_seeds(s) for s in sources.values() if s is not None),
                             *(checkpoint_seeds(p) for p in ensemble_sources(cfg)))
    if None in sources.values() or cfg.refresh.every_frames is not None:
        with stages.stage("demos"):
            dataset = ensure_demos(cfg)
        demo_seeds |= dataset_seeds(dataset)
    with stages.stage("expert"):
        expert = ensure_expert(cfg, demo_seeds, user_video)
    runs = {}
    for name in architectures:
        with stages.stage(f"embedding_{name}"):
            embedding = ensure_embedding(cfg, name, dataset, ROOT / cfg.embedding.config_dir)
        with stages.stage(f"ddpg_{name}"):
            runs[name] = train_ddpg(cfg, embedding, expert, run_dirs[name], dataset, name)
    result: dict[str, Any] = {"runs": runs, "stages": stages.seconds}
    if cfg.compare:
        result["comparison"] = write_comparison(base, runs, cfg.logger.reward_window)
    result["wall_time_s"] = time.perf_counter() - started
    result["peak_memory"] = peak_memory_bytes()
    print_report(result)
    return result


if __name__ == "__main__":
    run_cli(main, sys.argv[1:], __doc__, CONFIG.relative_to(ROOT))
