"""DDPG learns to pour by imitating one expert video through an AT-Net embedding (paper II-C).

    python recipes/ddpg_pour.py                        # the whole pipeline on 2 CPU cores
    python recipes/ddpg_pour.py reward.source=joints   # the ceiling: a perfect reward
    python recipes/ddpg_pour.py compare=true           # AT-Net vs TCN, same seed and budget
    python recipes/ddpg_pour.py preset=paper           # the paper's scale (GPU / a long night)
    python recipes/ddpg_pour.py expert.video=my_pour.mp4 env.layout=random

Config: ``recipes/configs/ddpg_pour.yaml`` (every key commented). Stages, each reused when its
output is under ``runs/``: demos -> expert video -> embedding (``atnet_rl.agents.stages``) -> DDPG
(the loop below) -> evaluation. Outputs in ``runs/ddpg_pour/<run.name>/``: ``config.yaml``,
``metrics.csv``, ``evaluations.csv``, ``eval.json``, ``reward_curve.png``, ``eval_curve.png``,
``eval_side_by_side.mp4``, ``checkpoint.pt`` (+ ``replay_buffer_<frames>/``), ``throughput.json``.
A killed run resumes from ``checkpoint.pt`` when started again with the same ``run.name``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import tqdm
from omegaconf import DictConfig
from torchrl.data.postprocs import MultiStep

from atnet_rl.agents import (
    NOT_FOR_BUFFER,
    BestActor,
    ExpertVideo,
    Learner,
    Progress,
    StageTimer,
    TrainingCheckpoint,
    alignment_target,
    evaluate_policy,
    forced_per_update,
    make_actor,
    make_collector,
    make_critic,
    make_exploration_policy,
    make_pour_env,
    strip_for_buffer,
)
from atnet_rl.agents.ddpg_config import DDPGConfig
from atnet_rl.agents.report import print_report, write_comparison, write_run_outputs
from atnet_rl.agents.stages import (
    LABELS,
    check_inputs,
    ensure_demos,
    ensure_embedding,
    ensure_expert,
)
from atnet_rl.config import load_config, save_config, to_dict
from atnet_rl.logging import RunLogger
from atnet_rl.memory import peak_memory_bytes
from atnet_rl.nets import load_embedding_net
from atnet_rl.replay import make_replay_buffer
from atnet_rl.transforms import ATNetEmbedding

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "recipes" / "configs" / "ddpg_pour.yaml"
EVAL_SEED_OFFSET = 1_000_003  # start poses of the evaluations during training
FINAL_EVAL_SEED_OFFSET = 2_000_003  # other start poses for the final evaluation


def make_envs(cfg: DictConfig, embedding_checkpoint: Path, expert: ExpertVideo, first_episode: int):
    """The train env (``collector.num_workers`` workers) and the eval env, one network for both."""
    net = load_embedding_net(embedding_checkpoint).eval()
    target = alignment_target(cfg.reward.source, expert, ATNetEmbedding(net))
    common = dict(
        image_size=cfg.env.image_size, policy_camera=cfg.env.policy_camera,
        num_beads=cfg.env.num_beads, max_episode_steps=cfg.env.max_episode_steps,
        layout_seed=cfg.expert.seed if cfg.env.layout == "expert" else None,
        time_feature=cfg.state.time_feature, time_frequencies=cfg.state.time_frequencies,
        terminate_on_failure=cfg.env.terminate_on_failure,
        reward_scale=cfg.reward.scale, reward_window=cfg.reward.window,
        reward_normalize=cfg.reward.normalize,
    )
    workers = cfg.collector.num_workers
    train_env = make_pour_env(ATNetEmbedding(net), target, seed=cfg.seed, num_workers=workers,
                              first_episode=first_episode // workers, **common)
    eval_env = make_pour_env(ATNetEmbedding(net, keep_pixels=True), target, **common)
    return net, train_env, eval_env


def train_ddpg(
    cfg: DictConfig, embedding_checkpoint: Path, expert: ExpertVideo, run_dir: Path
) -> dict[str, Any]:
    """Trains and evaluates one DDPG agent; resumes from ``run_dir/checkpoint.pt`` if present."""
    run_dir.mkdir(parents=True, exist_ok=True)
    save_config(cfg, run_dir / "config.yaml")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    checkpoint, progress, best = TrainingCheckpoint(run_dir), Progress(), BestActor()
    first_episode = 0
    if checkpoint.exists():  # the episode count fixes the next episodes' seeds
        first_episode = len(checkpoint.peek()["progress"]["episodes"])
    net, train_env, eval_env = make_envs(cfg, embedding_checkpoint, expert, first_episode)

    observation_dim = train_env.observation_spec["observation"].shape[-1]
    action_spec = train_env.action_spec_unbatched
    net_args = (cfg.network.hidden_sizes, cfg.network.activation, cfg.network.layer_norm)
    actor = make_actor(observation_dim, action_spec, *net_args)
    critic = make_critic(observation_dim, action_spec.shape[-1], *net_args)
    x = cfg.exploration
    policy = make_exploration_policy(
        actor, action_spec, kind=x.kind, sigma=x.sigma, sigma_end=x.sigma_end,
        annealing_frames=x.annealing_frames, theta=x.theta)
    learner = Learner(
        actor, critic, action_spec, kind=cfg.loss.kind, policy_noise=cfg.loss.policy_noise,
        noise_clip=cfg.loss.noise_clip, policy_delay=cfg.loss.policy_delay,
        gamma=cfg.loss.gamma, loss_function=cfg.loss.loss_function,
        target_update_eps=cfg.loss.target_update_eps, lr_actor=cfg.optim.lr_actor,
        lr_critic=cfg.optim.lr_critic, weight_decay=cfg.optim.weight_decay,
        max_grad_norm=cfg.optim.max_grad_norm)
    frames_per_batch = cfg.collector.frames_per_batch
    updates_per_batch = max(round(cfg.optim.utd_ratio * frames_per_batch), 1)
    buffer = make_replay_buffer(
        capacity=cfg.buffer.capacity, batch_size=cfg.buffer.batch_size,
        alpha=cfg.buffer.alpha, beta=cfg.buffer.beta, eps=cfg.buffer.eps,
        num_envs=cfg.collector.num_workers,
        forced_per_batch=forced_per_update(frames_per_batch, updates_per_batch))

    n_steps = cfg.loss.n_steps  # n-step targets: the value estimator reads "steps_to_next_obs"
    nstep = MultiStep(cfg.loss.gamma, n_steps) if n_steps > 1 else None
    state = None
    if checkpoint.exists():
        state = checkpoint.load(buffer, learner=learner, exploration=policy[-1],
                                progress=progress, best_actor=best)
        print(f"{run_dir}: resuming from {checkpoint.path} at {progress.frames} frames")
    logger = RunLogger(run_dir, project=cfg.logger.project, config=to_dict(cfg),
                       use_wandb=cfg.logger.use_wandb,
                       resume_step=progress.frames if state else None)
    total_frames = cfg.collector.total_frames
    collector = None
    if progress.frames < total_frames:
        collector = make_collector(
            train_env, policy, frames_per_batch, total_frames - progress.frames,
            max(cfg.collector.init_random_frames - progress.frames, 0))
    if state is not None:  # after the collector, which draws from torch's RNG when it is built
        torch.set_rng_state(state["torch_rng"])

    def evaluate(episodes: int, seed: int, keep_frames: bool = False):
        return evaluate_policy(eval_env, actor, episodes, cfg.env.max_episode_steps,
                               expert.joint_pos, cfg.eval.success_threshold,
                               keep_frames=keep_frames, seed=seed)

    timer = StageTimer()
    timer.load_state_dict(progress.seconds)
    every, save_every = cfg.eval.every_frames, cfg.run.checkpoint_every_frames
    bar = tqdm.tqdm(total=total_frames, initial=progress.frames, desc="ddpg frames", unit="frame")
    start = time.perf_counter()
    for data in collector or ():
        timer.add("collect", time.perf_counter() - start)
        policy[-1].step(data.numel())
        collector.update_policy_weights_()
        progress.frames += data.numel()
        bar.update(data.numel())
        done = data["next", "done"].squeeze(-1)
        for reward, beads in zip(data["next", "episode_reward"][done].squeeze(-1).tolist(),
                                 data["next", "beads_in_target"][done].tolist(), strict=True):
            progress.episodes.append(
                {"frames": progress.frames, "reward": reward, "beads_in_target": beads})
            logger.log({"episode": len(progress.episodes), "episode_reward": reward,
                        "episode_beads_in_target": beads}, step=progress.frames)
        if nstep is not None:  # batches end at episode ends, so no n-step target is cut short
            data = nstep(data.clone() if data.ndim > 1 else data.unsqueeze(0))
        buffer.extend(strip_for_buffer(data, NOT_FOR_BUFFER))
        metrics: dict[str, float] = {}
        if progress.frames >= cfg.collector.init_random_frames:
            with timer.stage("learning"):
                metrics.update(learner.update(buffer, updates_per_batch))
        if every and progress.frames % every < frames_per_batch:
            with timer.stage("eval"):
                result = evaluate(cfg.eval.episodes, cfg.seed + EVAL_SEED_OFFSET).summary()
            best.offer(actor, result["mean_return"], progress.frames)
            row = {"frames": progress.frames, **{k: result[k] for k in (
                "mean_return", "mean_beads_in_target", "success_rate", "mean_joint_distance")}}
            progress.evaluations.append(row)
            metrics.update({f"eval_{k}": v for k, v in row.items() if k != "frames"})
            bar.set_postfix(success=row["success_rate"], beads=f"{row['mean_beads_in_target']:.2f}")
        logger.log(metrics, step=progress.frames)
        progress.seconds = timer.state_dict()
        if progress.frames % save_every < frames_per_batch or progress.frames >= total_frames:
            checkpoint.save(buffer, progress.frames, learner=learner, exploration=policy[-1],
                            progress=progress, best_actor=best)
        start = time.perf_counter()
    bar.close()
    if collector is not None:
        collector.shutdown()
    train_env.close(raise_if_closed=False)

    # The final evaluation, on start poses no evaluation during training saw, of the actor with
    # the best evaluation return (the reward the agent is trained on; the beads are not used).
    final_actor = "last"
    if cfg.eval.keep_best and best.weights is not None:
        actor.load_state_dict(best.weights)
        final_actor = f"best (evaluation return at {best.frames} frames)"
    with timer.stage("eval"):
        result = evaluate(cfg.eval.final_episodes, cfg.seed + FINAL_EVAL_SEED_OFFSET, True)
    eval_env.close()
    summary = {
        **result.summary(), "architecture": LABELS[net.architecture],
        "reward_source": cfg.reward.source, "actor": final_actor,
        "embedding_checkpoint": str(embedding_checkpoint), "expert_video": str(expert.source),
        "expert_frames": expert.report,
        "frames": progress.frames, "updates": learner.updates,
        "train_episodes": len(progress.episodes), "evaluations": progress.evaluations,
    }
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
    if cfg.num_threads > 0:
        torch.set_num_threads(cfg.num_threads)
    stages, started = StageTimer(), time.perf_counter()
    with stages.stage("demos"):
        dataset = ensure_demos(cfg)
    with stages.stage("expert"):
        expert = ensure_expert(cfg, dataset, user_video)
    base = Path(cfg.run.root) / cfg.run.name
    runs = {}
    for name in architectures:
        with stages.stage(f"embedding_{name}"):
            embedding = ensure_embedding(cfg, name, dataset, ROOT / cfg.embedding.config_dir)
        with stages.stage(f"ddpg_{name}"):
            runs[name] = train_ddpg(cfg, embedding, expert, base / name if cfg.compare else base)
    result: dict[str, Any] = {"runs": runs, "stages": stages.seconds}
    if cfg.compare:
        result["comparison"] = write_comparison(base, runs, cfg.logger.reward_window)
    result["wall_time_s"] = time.perf_counter() - started
    result["peak_memory"] = peak_memory_bytes()
    print_report(result)
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
