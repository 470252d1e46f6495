"""The DDPG recipe's components built from its config (``recipes/configs/ddpg_pour.yaml``).

One ``make_*`` per component, each reading only its blocks of the config, in the manner of
TorchRL's sota-implementations: the recipe's ``main`` composes them and holds the loop.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictSequential
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.postprocs import MultiStep
from torchrl.envs import TransformedEnv

from atnet_rl.agents.actor_critic import make_actor, make_critic, make_exploration_policy
from atnet_rl.agents.background_eval import BackgroundEvaluator, EvaluationSettings
from atnet_rl.agents.collectors import RayCluster
from atnet_rl.agents.ddpg import Learner, forced_per_update
from atnet_rl.agents.expert_video import ExpertVideo, expert_scene_seed
from atnet_rl.agents.imitation_env import (
    WORKER_SEED_STRIDE,
    make_pour_env,
    make_worker_env,
    view_keys,
)
from atnet_rl.agents.population import Population
from atnet_rl.agents.refresh import EmbeddingRefresh
from atnet_rl.agents.reward_sources import (
    ENSEMBLE_KEY_PREFIX,
    REWARD_EMBEDDING_KEY,
    AlignmentTarget,
    alignment_target,
)
from atnet_rl.agents.selection import ViewReturn
from atnet_rl.data import open_split
from atnet_rl.distributed import resolve_device
from atnet_rl.nets import EmbeddingNet, load_embedding_net
from atnet_rl.replay import make_replay_buffer
from atnet_rl.train import load_embedding_config
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward


@dataclass
class Envs:
    """What :func:`make_envs` builds: the state's embedding ``net``, the ``train`` env (or the
    collector processes' factories), the ``eval`` env, with ``refresh`` the ``reward_net``
    that embeds for the reward alone (shared by both envs; ``None`` without refresh), and
    without it ``eval_factory``, a picklable factory of the eval env for another process
    (without the ``eval.select_cameras``)."""

    net: EmbeddingNet
    train: TransformedEnv | list[Callable[[], TransformedEnv]]
    eval: TransformedEnv
    reward_net: EmbeddingNet | None = None
    eval_factory: Callable[[], TransformedEnv] | None = None


def make_envs(
    cfg: DictConfig, embedding_checkpoint: Path, expert: ExpertVideo, first_episode: int = 0,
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

    With ``refresh.every_frames`` set, the reward embeds with a copy of the net (the one a
    refresh trains) and the train env keeps its pixels and renders ``refresh.camera`` too.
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
    refresh = cfg.refresh.every_frames is not None
    reward_net = copy.deepcopy(net).eval() if refresh else None
    cameras = tuple(cfg.reward.cameras)
    target = alignment_target(cfg.reward.source, expert,
                              ATNetEmbedding(reward_net or net, device=device), cameras)
    if refresh:
        target = dataclasses.replace(target, key=REWARD_EMBEDDING_KEY)
    common = dict(
        image_size=cfg.env.image_size, policy_camera=cfg.env.policy_camera,
        num_beads=cfg.env.num_beads, max_episode_steps=cfg.env.max_episode_steps,
        layout_seed=expert_scene_seed(cfg.env.layout, cfg.expert.video, cfg.expert.seed),
        time_feature=cfg.state.time_feature, time_frequencies=cfg.state.time_frequencies,
        terminate_on_failure=cfg.env.terminate_on_failure,
        reward_scale=cfg.reward.scale, reward_window=cfg.reward.window,
        reward_normalize=cfg.reward.normalize, reward_cameras=cameras,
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
            ATNetEmbedding(net, keep_pixels=refresh, device=device), target, seed=cfg.seed,
            num_workers=workers,
            first_episode=first_episode // workers, reward_net=reward_net,
            extra_cameras=(cfg.refresh.camera,) if refresh else (), **common)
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
                             reward_net=reward_net, extra_cameras=tuple(cfg.eval.select_cameras),
                             **batch, **common)
    eval_factory = None if refresh else functools.partial(
        make_worker_env, net.checkpoint(), target, seed=None, num_threads=cfg.num_threads,
        **batch, **elsewhere)
    return Envs(net, train_env, eval_env, reward_net, eval_factory)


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


def make_selection(cfg: DictConfig, envs: Envs, expert: ExpertVideo) -> dict[str, ViewReturn]:
    """The evaluation's return from each of ``eval.select_cameras`` (the eval env renders them),
    with the state's network and the env's reward rule; empty when there are none."""
    r = cfg.reward
    device = resolve_device(cfg.env.embedding_device)
    return {camera: ViewReturn(ATNetEmbedding(envs.net, device=device), expert.views[camera],
                               view_keys(camera)[0], scale=r.scale, window=r.window,
                               normalize=r.normalize)
            for camera in cfg.eval.select_cameras}


def make_refresh(cfg: DictConfig, envs: Envs, expert: ExpertVideo, dataset: Path | None,
                 config_dir: Path, architecture: str) -> EmbeddingRefresh | None:
    """The refresh of the reward's network (``refresh`` block; ``None`` when it is off), on the
    demo dataset's train split and the train env's episodes seen from ``refresh.camera``; the
    batches and the loss's regulariser are the embedding trainer's (``config_dir``)."""
    if envs.reward_net is None:
        return None
    if dataset is None:
        raise ValueError("refresh.every_frames is set: the refresh needs the demo dataset "
                         "(stages.ensure_demos)")
    r, e = cfg.refresh, cfg.embedding
    defaults = load_embedding_config(config_dir, architecture)
    demos = open_split(dataset, defaults.data.train_split, cfg.env.image_size,
                       "the refresh's demos")
    rewards = [t for env in (envs.train, envs.eval) for t in env.transform
               if isinstance(t, ExpertAlignmentReward)]
    batches = -(-cfg.collector.total_frames // cfg.collector.frames_per_batch)
    return EmbeddingRefresh(
        envs.reward_net, rewards, expert.frames, demos, pixels_key="pixels",
        view_key=view_keys(r.camera)[0], capacity=batches * cfg.collector.frames_per_batch,
        iterations=r.iterations, episodes=r.episodes,
        sequences_per_batch=e.sequences_per_batch or defaults.data.sequences_per_batch,
        steps_per_sequence=e.steps_per_sequence or defaults.data.steps_per_sequence,
        lr=r.lr, reg_lambda=defaults.loss.reg_lambda, gamma=cfg.loss.gamma, seed=cfg.seed,
        align_successes=r.align_successes)


def make_background_eval(cfg: DictConfig, envs: Envs, actor: torch.nn.Module,
                         settings: EvaluationSettings) -> BackgroundEvaluator | None:
    """The evaluations during training in a second process (``eval.background``); ``None``
    when they run in the learner's process: background off, no evaluations during training,
    or a reward they cannot see from there (``refresh.every_frames``, which changes it during
    the run, and ``eval.select_cameras``, whose scores need the learner's networks)."""
    if not evaluates_in_background(cfg) or envs.eval_factory is None:
        return None
    return BackgroundEvaluator(envs.eval_factory, actor, settings, num_threads=cfg.num_threads)


def evaluates_in_background(cfg: DictConfig) -> bool:
    """Whether the run's evaluations during training run in a second process
    (:func:`make_background_eval`)."""
    e = cfg.eval
    return bool(e.background and e.every_frames and not e.select_cameras
                and cfg.refresh.every_frames is None)


def make_cluster(cfg: DictConfig) -> RayCluster:
    """Where the ``ray`` backend's collectors run (``collector.ray``); each actor reserves a CPU
    per env worker."""
    return RayCluster(cfg.collector.ray.address, cfg.collector.ray.num_cpus,
                      cpus_per_collector=cfg.collector.num_workers,
                      sync_timeout_s=cfg.collector.ray.sync_timeout_s)


def make_agent(
    cfg: DictConfig, env: TransformedEnv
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


def make_population(cfg: DictConfig, env: TransformedEnv) -> Population:
    """``population.size`` agents of :func:`make_agent`, collecting in turns with member 0's
    exploration noise (:class:`~atnet_rl.agents.population.Population`)."""
    agents = [make_agent(cfg, env) for _ in range(cfg.population.size)]
    return Population.around([actor for actor, _, _ in agents],
                             [learner for _, _, learner in agents], agents[0][1])


def updates_per_batch(cfg: DictConfig) -> int:
    """Gradient updates after each collector batch (``optim.utd_ratio`` per frame, at least 1)."""
    return max(round(cfg.optim.utd_ratio * cfg.collector.frames_per_batch), 1)


def total_updates(cfg: DictConfig) -> int:
    """The updates of the whole run, as the recipe's loop makes them: one batch's worth after
    every batch that ends at or past ``collector.init_random_frames`` (the collector rounds
    ``total_frames`` up to whole batches)."""
    c = cfg.collector
    batches = -(-c.total_frames // c.frames_per_batch)
    learning = sum(1 for k in range(1, batches + 1)
                   if k * c.frames_per_batch >= c.init_random_frames)
    return updates_per_batch(cfg) * learning


def make_buffer(cfg: DictConfig) -> tuple[TensorDictReplayBuffer, int]:
    """The prioritised combined replay buffer and the number of updates per collector batch;
    each new transition is forced into exactly one of those updates."""
    frames, updates = cfg.collector.frames_per_batch, updates_per_batch(cfg)
    buffer = make_replay_buffer(
        capacity=cfg.buffer.capacity, batch_size=cfg.buffer.batch_size, alpha=cfg.buffer.alpha,
        beta=cfg.buffer.beta, eps=cfg.buffer.eps,
        num_envs=cfg.collector.num_workers * cfg.collector.num_collectors,
        forced_per_batch=forced_per_update(frames, updates))
    return buffer, updates


def make_nstep(cfg: DictConfig) -> MultiStep | None:
    """``loss.n_steps``-step targets for the buffer (``None`` for 1): TorchRL's ``MultiStep``
    writes ``steps_to_next_obs``, which the value estimator turns into ``gamma ** n``."""
    return MultiStep(cfg.loss.gamma, cfg.loss.n_steps) if cfg.loss.n_steps > 1 else None
