"""The DDPG recipe's components built from its config (``recipes/configs/ddpg_pour.yaml``).

One ``make_*`` per component, each reading only its blocks of the config, in the manner of
TorchRL's sota-implementations: the recipe's ``main`` composes them and holds the loop.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import BaseCollector
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.postprocs import MultiStep
from torchrl.envs import TransformedEnv

from atnet_rl.agents.actor_critic import make_actor, make_critic, make_exploration_policy
from atnet_rl.agents.background_eval import BackgroundEvaluator, EvaluationSettings
from atnet_rl.agents.collectors import PipelinedCollector, RayCluster, make_collector
from atnet_rl.agents.ddpg import Learner, Progress, forced_per_update
from atnet_rl.agents.evaluator import Evaluator
from atnet_rl.agents.expert_video import ExpertVideo, expert_scene_seed
from atnet_rl.agents.imitation_env import WORKER_SEED_STRIDE, make_pour_env, make_worker_env
from atnet_rl.agents.keys import ENSEMBLE_KEY_PREFIX
from atnet_rl.agents.population import Population
from atnet_rl.agents.reward_sources import AlignmentTarget, alignment_target
from atnet_rl.agents.throughput import StageTimer
from atnet_rl.ddpg_recipe.config import DDPGConfig
from atnet_rl.distributed import resolve_device
from atnet_rl.nets import EmbeddingNet, load_embedding_net
from atnet_rl.replay import make_replay_buffer
from atnet_rl.transforms import ATNetEmbedding


@dataclass
class Envs:
    """What :func:`make_envs` builds: the state's embedding ``net``, the ``train`` env (or the
    collector processes' factories), the ``eval`` env and ``eval_factory``, a picklable factory
    of the eval env for another process."""

    net: EmbeddingNet
    train: TransformedEnv | list[Callable[[], TransformedEnv]]
    eval: TransformedEnv
    eval_factory: Callable[[], TransformedEnv]


def make_envs(
    cfg: DDPGConfig, embedding_checkpoint: Path, expert: ExpertVideo, first_episode: int = 0,
    ensemble: Sequence[Path] = (),
) -> Envs:
    """The embedding net, the train env and the eval env (pixels kept for the video).

    The train env (``collector.backend=single``) holds ``collector.num_workers`` workers and
    shares the net with the eval env. For ``multi_sync`` and ``ray`` it is one picklable
    factory per collector instead (:func:`~atnet_rl.agents.make_worker_env`, the net's weights
    inside), each building ``num_workers`` workers in its own process. Episodes start from
    ``first_episode`` (all workers together); env ``g`` of all of them (collector ``i``, worker
    ``j``: ``g = i * num_workers + j``) is seeded ``seed + g * WORKER_SEED_STRIDE``, as worker
    ``g`` of one ParallelEnv would be.

    With ``ensemble`` (the members ``stages.ensemble_sources`` names), both envs pay the worst
    case of the net's reward and each member's (:func:`make_reward_ensemble`).

    With ``eval.batched`` the eval env (and ``eval_factory``'s) is a batched env of
    ``eval.episodes`` pour worlds in one process (:func:`~atnet_rl.agents.evaluate_policy`
    steps an evaluation's episodes together).

    Every embedding network runs on ``env.embedding_device`` (the expert video's embedding
    included), in this process and in the collector and evaluation processes; the agent's
    state and reward come back to the CPU, where the learner is.
    """
    device = resolve_device(cfg.env.embedding_device)
    net = load_embedding_net(embedding_checkpoint).eval()
    target = alignment_target(cfg.reward.source, expert, ATNetEmbedding(net, device=device))
    common = dict(
        image_size=cfg.env.image_size, policy_camera=cfg.env.policy_camera,
        num_beads=cfg.env.num_beads, max_episode_steps=cfg.env.max_episode_steps,
        layout_seed=expert_scene_seed(cfg.env.layout, cfg.expert.video, cfg.expert.seed),
        time_feature=cfg.state.time_feature, time_frequencies=cfg.state.time_frequencies,
        target_cup=cfg.state.target_cup, terminate_on_failure=cfg.env.terminate_on_failure,
        reward_scale=cfg.reward.scale, reward_window=cfg.reward.window,
        reward_normalize=cfg.reward.normalize,
        reward_ensemble=make_reward_ensemble(ensemble, expert, device),
        fuse_embeddings=cfg.env.fuse_embeddings,
    )
    # The other processes' factories get the ensemble's nets on the CPU (they are pickled,
    # and each process moves its own copy to the device).
    elsewhere = dict(common, device=str(device), reward_ensemble=tuple(
        (copy.deepcopy(member).cpu(), member_target)
        for member, member_target in common["reward_ensemble"]))
    workers, collectors = cfg.collector.num_workers, cfg.collector.num_collectors
    if cfg.collector.backend == "single":
        train_env = make_pour_env(
            ATNetEmbedding(net, device=device), target, seed=cfg.seed, num_workers=workers,
            first_episode=first_episode // workers, **common)
    else:
        train_env = [
            functools.partial(
                make_worker_env, net.checkpoint(), target,
                seed=cfg.seed + i * workers * WORKER_SEED_STRIDE,
                first_episode=first_episode // (workers * collectors),
                num_threads=cfg.num_threads, num_workers=workers, **elsewhere)
            for i in range(collectors)
        ]
    # eval.batched: one pour world per episode of an evaluation, stepped together
    batch = dict(num_workers=cfg.eval.episodes, serial_workers=True) if cfg.eval.batched else {}
    eval_env = make_pour_env(ATNetEmbedding(net, keep_pixels=True, device=device), target,
                             **batch, **common)
    eval_factory = functools.partial(
        make_worker_env, net.checkpoint(), target, seed=None, num_threads=cfg.num_threads,
        **batch, **elsewhere)
    return Envs(net, train_env, eval_env, eval_factory)


def make_reward_ensemble(
    paths: Sequence[Path], expert: ExpertVideo, device: torch.device | str | None = None,
) -> tuple[tuple[EmbeddingNet, AlignmentTarget], ...]:
    """Each reward-ensemble checkpoint's net and its embedding of the expert video (made on
    ``device``), on entry ``ENSEMBLE_KEY_PREFIX + k`` (checked by
    ``stages.check_reward_ensemble``)."""
    members = []
    for k, path in enumerate(paths):
        # building a net draws its initial weights: the run draws what a plain run draws
        with torch.random.fork_rng():
            net = load_embedding_net(Path(path)).eval()
        target = alignment_target("embedding", expert, ATNetEmbedding(net, device=device))
        members.append((net, dataclasses.replace(target, key=f"{ENSEMBLE_KEY_PREFIX}{k}")))
    return tuple(members)


EVAL_SEED_OFFSET = 1_000_003  # start poses of the evaluations during training


def make_evaluator(cfg: DDPGConfig, envs: Envs, population: Population, expert: ExpertVideo,
                   progress: Progress, timer: StageTimer) -> Evaluator:
    """The run's evaluations (``eval`` block) and its kept actor: during training in a second
    process with ``eval.background`` (and evaluations during training), else in this one."""
    settings = EvaluationSettings(cfg.eval.episodes, cfg.env.max_episode_steps,
                                  cfg.seed + EVAL_SEED_OFFSET, cfg.eval.success_threshold,
                                  expert.joint_pos)
    background = BackgroundEvaluator(envs.eval_factory, population.actors[0], settings,
                                     num_threads=cfg.num_threads) \
        if evaluates_in_background(cfg) else None
    return Evaluator(envs.eval, population.actors, settings, progress, timer,
                     cfg.eval.every_frames, cfg.collector.frames_per_batch, background,
                     cfg.eval.keep_tolerance)


def evaluates_in_background(cfg: DDPGConfig) -> bool:
    """Whether the run's evaluations during training run in a second process
    (:func:`make_evaluator`)."""
    return bool(cfg.eval.background and cfg.eval.every_frames)


def make_cluster(cfg: DDPGConfig) -> RayCluster:
    """Where the ``ray`` backend's collectors run (``collector.ray``); each actor reserves a CPU
    per env worker."""
    return RayCluster(cfg.collector.ray.address, cfg.collector.ray.num_cpus,
                      cpus_per_collector=cfg.collector.num_workers,
                      sync_timeout_s=cfg.collector.ray.sync_timeout_s)


def make_agent(
    cfg: DDPGConfig, env: TransformedEnv
) -> tuple[TensorDictSequential, TensorDictSequential, Learner]:
    """The actor, the exploration policy around it and the learner (``network``,
    ``exploration``, ``loss`` and ``optim`` blocks)."""
    observation_dim = env.observation_spec["observation"].shape[-1]
    action_spec = env.action_spec_unbatched
    net_args = (cfg.network.hidden_sizes, cfg.network.activation, cfg.network.layer_norm)
    actor = make_actor(observation_dim, action_spec, *net_args)
    critic = make_critic(observation_dim, action_spec.shape[-1], *net_args)
    x = cfg.exploration
    policy = make_exploration_policy(
        actor, action_spec, kind=x.kind, sigma=x.sigma, sigma_end=x.sigma_end,
        annealing_frames=x.annealing_frames, theta=x.theta, dt=x.dt)
    learner = Learner(
        actor, critic, action_spec, kind=cfg.loss.kind, policy_noise=cfg.loss.policy_noise,
        noise_clip=cfg.loss.noise_clip, policy_delay=cfg.loss.policy_delay,
        gamma=cfg.loss.gamma, loss_function=cfg.loss.loss_function,
        target_update_eps=cfg.loss.target_update_eps, lr_actor=cfg.optim.lr_actor,
        lr_critic=cfg.optim.lr_critic, weight_decay=cfg.optim.weight_decay,
        max_grad_norm=cfg.optim.max_grad_norm, lr_decay_to=cfg.optim.lr_decay_to,
        total_updates=total_updates(cfg),
        horizon=None if cfg.loss.bootstrap_time_limit else cfg.env.max_episode_steps)
    return actor, policy, learner


def make_population(cfg: DDPGConfig, env: TransformedEnv) -> Population:
    """``population.size`` agents of :func:`make_agent`, collecting in turns with member 0's
    exploration noise (:class:`~atnet_rl.agents.population.Population`)."""
    agents = [make_agent(cfg, env) for _ in range(cfg.population.size)]
    return Population.around([actor for actor, _, _ in agents],
                             [learner for _, _, learner in agents], agents[0][1],
                             cfg.collector.frames_per_batch)


def make_train_collector(
    cfg: DDPGConfig, envs: Envs, population: Population, frames: int, in_flight: dict | None,
    timer: StageTimer,
) -> BaseCollector | PipelinedCollector | None:
    """The collector of ``collector.backend`` for the run's frames after ``frames`` (those a
    resumed run has; None when there are none left), running the population's policy;
    ``in_flight``: the pipelined backend's stored next batch."""
    c = cfg.collector
    if frames >= c.total_frames:
        return None
    return make_collector(
        envs.train, population.policy, c.frames_per_batch, c.total_frames - frames,
        max(c.init_random_frames - frames, 0), backend=c.backend, cluster=make_cluster(cfg),
        seed=cfg.seed, first_batch=frames // c.frames_per_batch, in_flight=in_flight,
        prepare=population.ready, timer=timer)


def updates_per_batch(cfg: DDPGConfig) -> int:
    """Gradient updates after each collector batch (``optim.utd_ratio`` per frame, at least 1)."""
    return max(round(cfg.optim.utd_ratio * cfg.collector.frames_per_batch), 1)


def total_updates(cfg: DDPGConfig) -> int:
    """The updates of the whole run, as the recipe's loop makes them: one batch's worth after
    every batch that ends at or past ``collector.init_random_frames`` (the collector rounds
    ``total_frames`` up to whole batches)."""
    c = cfg.collector
    batches = math.ceil(c.total_frames / c.frames_per_batch)
    learning = sum(1 for k in range(1, batches + 1)
                   if k * c.frames_per_batch >= c.init_random_frames)
    return updates_per_batch(cfg) * learning


def make_buffer(cfg: DDPGConfig) -> tuple[TensorDictReplayBuffer, int]:
    """The prioritised combined replay buffer and the number of updates per collector batch;
    each new transition is forced into exactly one of those updates."""
    frames, updates = cfg.collector.frames_per_batch, updates_per_batch(cfg)
    buffer = make_replay_buffer(
        capacity=cfg.buffer.capacity, batch_size=cfg.buffer.batch_size, alpha=cfg.buffer.alpha,
        beta=cfg.buffer.beta, eps=cfg.buffer.eps,
        num_envs=cfg.collector.num_workers * cfg.collector.num_collectors,
        forced_per_batch=forced_per_update(frames, updates))
    return buffer, updates


def make_nstep(cfg: DDPGConfig) -> MultiStep | None:
    """``loss.n_steps``-step targets for the buffer (``None`` for 1): TorchRL's ``MultiStep``
    writes ``steps_to_next_obs``, which the value estimator turns into ``gamma ** n``."""
    return MultiStep(cfg.loss.gamma, cfg.loss.n_steps) if cfg.loss.n_steps > 1 else None
