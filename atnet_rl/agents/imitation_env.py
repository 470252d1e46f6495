"""The agent's env: the pour world wrapped for TorchRL, with the imitation state and reward.

One env step, in order::

    envs.PourEnv (pixels, joint_pos, joint_vel; info: beads_in_target, task_state,  in each worker
                  target_offset = task_state[:2])
      -> SeededEpisodes: episode k from seed + k, every episode in one scene (or not)
      -> GymWrapper (TorchRL)                       [ParallelEnv of n workers when n > 1]
    TransformedEnv(Compose(                                                  in the main process
      InitTracker,             "is_init" for the Ornstein-Uhlenbeck noise
      StepCounter(N),          "step_count", truncation after N steps
      ATNetEmbedding,          pixels -> "atnet_embedding" (pixels dropped unless kept)
      TimeFeature(N),          "time_feature" = t / N          (state.time_feature=true)
      ExpertAlignmentReward,   "reward" = -||x(t) - X_expert(t)||, x the reward source's entry
                               [WorstCaseReward of it and one per reward_ensemble member, each
                               member's embedding made by its own ATNetEmbedding before the
                               state's, or all of them by one FusedEmbedding (fuse_embeddings);
                               min_k R^k_t]
      CatTensors,              (embedding, joint_pos, joint_vel[, target_offset][, time_feature])
                               -> "observation"
      RewardSum))              "episode_reward"

The paper's MDP state (Section II-C) is the image embedding plus the joint angles and velocities;
the time feature is ours and on by default, because the reward is indexed by time
(:class:`~atnet_rl.transforms.TimeFeature` says why). The target cup's offset (``target_cup``) is
ours too and off by default: in scenes that change per episode it says where the target is, as a
cup detector would, where the embedding alone may not. The embedding transform sits outside the
:class:`~torchrl.envs.ParallelEnv`, so one network embeds the frames of every worker in one batch;
the workers only simulate and render.

Layouts: ``layout_seed=s`` builds every episode in the scene of the expert video recorded with seed
``s`` (its robot base offset and target cup), from a start pose that differs per episode (the
env's seeded generator, +-``envs.pour_env.START_JOINT_JITTER`` rad per joint), so that evaluation
episodes are not copies of one another; ``None`` draws a new layout per episode.

"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium
import numpy as np
import torch
from torchrl.data import Unbounded
from torchrl.envs import (
    CatTensors,
    Compose,
    ExcludeTransform,
    GymWrapper,
    InitTracker,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.gym_like import default_info_dict_reader

from atnet_rl.agents.keys import (
    EMBEDDING_KEY,
    OBSERVATION_KEY,
    PAPER_STATE_KEYS,
    TARGET_OFFSET_KEY,
    TASK_STATE_KEY,
    TIME_KEY,
)
from atnet_rl.agents.reward_sources import AlignmentTarget
from atnet_rl.nets import EmbeddingNet, check_image_size, load_embedding_net
from atnet_rl.nets.fused import fusable
from atnet_rl.transforms import (
    ATNetEmbedding,
    ExpertAlignmentReward,
    FusedEmbedding,
    TimeFeature,
    WorstCaseReward,
)

TASK_STATE_WIDTH = 7  # envs.TASK_STATE_NAMES
WORKER_SEED_STRIDE = 1_000_000  # episode seeds of ParallelEnv worker i: seed + i * stride + k


def state_keys(time_feature: bool, reward_key: str = EMBEDDING_KEY,
               target_cup: bool = False) -> tuple[str, ...]:
    """The entries concatenated into the agent's ``"observation"``, in their order there (by name,
    as :class:`~torchrl.envs.CatTensors` sorts them): the embedding (or the task state), the joint
    angles and velocities, the target cup's offset if ``target_cup``, the time feature if
    ``time_feature``.

    With the ``state`` ceiling (``reward_key="task_state"``) the task state takes the embedding's
    place: a perfect embedding is in the state as well as in the reward, and without it the bead
    fractions the reward pays for could not be observed. With ``joints`` the joint angles the
    reward compares are in the state already, and the embedding stays.
    """
    first = TASK_STATE_KEY if reward_key == TASK_STATE_KEY else EMBEDDING_KEY
    keys = (first, *PAPER_STATE_KEYS[1:], *([TARGET_OFFSET_KEY] if target_cup else []),
            *([TIME_KEY] if time_feature else []))
    return tuple(sorted(keys))


class SeededEpisodes(gymnasium.Wrapper):
    """Episode ``k`` is ``reset(seed=seed + k)``; every episode in one scene if ``layout_seed``.

    Why: with one seed per episode index, episode ``k`` starts from the same pose whatever came
    before it, so a run resumed at an episode boundary (``first_episode=k``) collects exactly the
    episodes of an uninterrupted one, and every evaluation can replay the same start poses. A
    reset with an explicit seed (TorchRL's ``set_seed``) restarts the sequence there.

    ``layout_seed=s`` builds every episode in the scene of ``reset(seed=s)``, from the start pose of
    its own seed (``PourEnv``'s ``layout_seed`` option). It also casts the info entries that
    TorchRL's info reader keeps (``beads_in_target``, ``task_state``) to float32 and adds
    ``target_offset``, the task state's first two entries.

    Args:
        env: an ``envs.PourEnv`` (possibly wrapped).
        seed: seed of episode 0; ``None``: the env's own generator goes on from reset to reset.
        layout_seed: the scene of every episode; ``None``: the scene of each episode's seed.
        first_episode: the index of the first episode (a resumed run's episodes so far).
    """

    def __init__(
        self,
        env: gymnasium.Env,
        seed: int | None = None,
        layout_seed: int | None = None,
        first_episode: int = 0,
    ) -> None:
        super().__init__(env)
        self.seed = seed
        self.layout_seed = layout_seed
        self.episode = first_episode

    @staticmethod
    def _info(info: dict[str, Any]) -> dict[str, Any]:
        task_state = np.asarray(info["task_state"], dtype=np.float32)
        return {
            "beads_in_target": np.float32(info["beads_in_target"]),
            "task_state": task_state,
            "target_offset": task_state[:2].copy(),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self.seed, self.episode = int(seed), 0
        if self.seed is not None:
            seed = self.seed + self.episode
        self.episode += 1
        if self.layout_seed is not None:
            options = {**(options or {}), "layout_seed": self.layout_seed}
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, self._info(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._info(info)


def make_base_env(
    image_size: int = 64,
    policy_camera: str = "third_person_0",
    num_beads: int = 30,
    max_episode_steps: int = 100,
    layout_seed: int | None = None,
    terminate_on_failure: bool = False,
    seed: int | None = None,
    first_episode: int = 0,
) -> GymWrapper:
    """One pour world as a TorchRL env: ``pixels``, ``joint_pos``, ``joint_vel`` and the info
    entries ``beads_in_target`` (float32 scalar), ``task_state`` (float32 [7]) and
    ``target_offset`` (float32 [2]) in every step.

    Module level and keyword-only in use so that ``functools.partial(make_base_env, ...)``
    pickles into :class:`~torchrl.envs.ParallelEnv` workers.

    ``terminate_on_failure`` defaults to ``False`` here (PourEnv's default is ``True``): the
    expert-alignment reward is negative at every step, so an episode that ends when the target
    cup is knocked over would pay the agent for knocking it over early. Fixed-length episodes
    compare the agent with the whole expert video instead. ``seed``, ``layout_seed`` and
    ``first_episode``: see :class:`SeededEpisodes`.
    """
    import envs  # the pybullet world; imported here so that workers import it themselves

    env = envs.PourEnv(
        image_size=image_size,
        policy_camera=policy_camera,
        num_beads=num_beads,
        max_episode_steps=max_episode_steps,
        render_mode="rgb_array",
        terminate_on_failure=terminate_on_failure,
    )
    episodes = SeededEpisodes(env, seed, layout_seed, first_episode)
    wrapped = GymWrapper(episodes, from_pixels=False, pixels_only=False)
    spec = {
        "beads_in_target": Unbounded(shape=(), dtype=torch.float32),
        "task_state": Unbounded(shape=(TASK_STATE_WIDTH,), dtype=torch.float32),
        "target_offset": Unbounded(shape=(2,), dtype=torch.float32),
    }
    return wrapped.set_info_dict_reader(default_info_dict_reader(list(spec), spec=spec))


def make_pour_env(
    embedding: ATNetEmbedding,
    target: AlignmentTarget,
    *,
    image_size: int,
    policy_camera: str,
    num_beads: int,
    max_episode_steps: int,
    layout_seed: int | None,
    seed: int | None = None,
    first_episode: int = 0,
    time_feature: bool = True,
    time_frequencies: int = 0,
    target_cup: bool = False,
    terminate_on_failure: bool = False,
    num_workers: int = 1,
    reward_scale: float = 1.0,
    reward_window: int = 0,
    reward_normalize: bool = False,
    reward_ensemble: tuple[tuple[EmbeddingNet, AlignmentTarget], ...] = (),
    fuse_embeddings: bool = False,
    serial_workers: bool = False,
) -> TransformedEnv:
    """The agent's env (see the module docstring): pixels in, ``"observation"`` and reward out.

    Args:
        embedding (ATNetEmbedding): the embedding transform; one instance per env (a transform
            belongs to one env), several may share one network. The env's other networks
            (``reward_ensemble``'s) run on its
            :attr:`~atnet_rl.transforms.ATNetEmbedding.device` too.
        target (AlignmentTarget): what the reward compares (the entry and the expert's
            trajectory of it, :func:`atnet_rl.agents.alignment_target`).
        image_size, policy_camera, num_beads, max_episode_steps, layout_seed,
            terminate_on_failure: see :func:`make_base_env`.
        seed (int, optional): seed of episode 0 (:class:`SeededEpisodes`); worker ``i`` of a
            ParallelEnv starts at ``seed + i * WORKER_SEED_STRIDE``.
        first_episode (int): the index of each worker's first episode (resume).
        time_feature (bool): put ``t / max_episode_steps`` in the state. Defaults to ``True``;
            ``False`` is the paper's state exactly.
        time_frequencies (int): sin/cos pairs of the time feature
            (:class:`~atnet_rl.transforms.TimeFeature`'s ``frequencies``).
        target_cup (bool): put ``target_offset`` (the source cup's middle from the target cup's
            centre, x and y in m) in the state. Defaults to ``False``.
        num_workers (int): ``1``: the env in this process; ``n > 1``: a
            :class:`~torchrl.envs.ParallelEnv` of ``n`` worker processes (batch size ``[n]``)
            with every transform in this process.
        reward_scale, reward_window, reward_normalize: ``scale``, ``window``, ``normalize`` of
            :class:`ExpertAlignmentReward`.
        reward_ensemble (tuple of (EmbeddingNet, AlignmentTarget)): other embeddings of the
            policy camera, each with its expert trajectory on its own entry; the reward is then
            the worst case of ``target``'s and theirs (:class:`WorstCaseReward`, the DDPG
            recipe's ``reward.ensemble``). Their entries do not leave the env.
        fuse_embeddings (bool): with a ``reward_ensemble``, embed each frame with the state's
            network and the members' in one forward (:class:`~atnet_rl.transforms.FusedEmbedding`)
            where they are fusable (:func:`~atnet_rl.nets.fused.fusable`) and ``embedding`` is a
            plain one (one in key, no attention maps, not fine-tuned); otherwise, and by
            default, one transform per network.
        serial_workers (bool): the ``num_workers`` pour worlds as a
            :class:`~torchrl.envs.SerialEnv` in this process instead of worker processes: the
            batched evaluation's env (:func:`~atnet_rl.agents.evaluate_policy`), whose episodes
            step together so that the networks run at batch size ``num_workers``.

    Raises:
        atnet_rl.nets.ImageSizeError: the embedding network's image size is not the camera's.
    """
    check_image_size(embedding.image_size, image_size, "the env camera", "env.image_size")
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers}")
    reward_ensemble = tuple(reward_ensemble)
    member_keys = [member.key for _, member in reward_ensemble]
    if len({target.key, *member_keys}) != len(member_keys) + 1:
        raise ValueError(f"the reward_ensemble's entries {member_keys} must be distinct and "
                         f"differ from the target's {target.key!r}")
    make = functools.partial(
        make_base_env,
        image_size=image_size,
        policy_camera=policy_camera,
        num_beads=num_beads,
        max_episode_steps=max_episode_steps,
        layout_seed=layout_seed,
        terminate_on_failure=terminate_on_failure,
        first_episode=first_episode,
    )
    seeds = [None if seed is None else seed + i * WORKER_SEED_STRIDE for i in range(num_workers)]
    if num_workers == 1:
        base = make(seed=seeds[0])
    else:
        batched = SerialEnv if serial_workers else ParallelEnv
        base = batched(num_workers, make, create_env_kwargs=[{"seed": s} for s in seeds])
    # the other networks run where the state's does
    nets = [embedding.model, *[net for net, _ in reward_ensemble]]
    if fuse_embeddings and reward_ensemble and fusable(nets) and len(embedding.in_keys) == 1 \
            and not embedding.attention_keys and not embedding.fine_tune:
        embeddings = [FusedEmbedding(nets, in_key=embedding.in_keys[0],
                                     out_keys=[*embedding.embedding_keys, *member_keys],
                                     keep_pixels=embedding.keep_pixels, device=embedding.device)]
    else:
        embeddings = [*[ATNetEmbedding(net, out_keys=[member.key], keep_pixels=True,
                                       device=embedding.device)
                        for net, member in reward_ensemble], embedding]
    rule = dict(scale=reward_scale, window=reward_window, normalize=reward_normalize)
    reward = ExpertAlignmentReward(target.trajectory, in_key=target.key, weights=target.weights,
                                   **rule)
    if reward_ensemble:
        reward = WorstCaseReward([reward, *[
            ExpertAlignmentReward(member.trajectory, in_key=member.key, **rule)
            for _, member in reward_ensemble]])
    transforms = Compose(
        InitTracker(),
        StepCounter(max_episode_steps),
        *embeddings,
        *([TimeFeature(max_episode_steps, out_key=TIME_KEY, frequencies=time_frequencies)]
          if time_feature else []),
        reward,
        *([ExcludeTransform(*member_keys)] if member_keys else []),
        CatTensors(list(state_keys(time_feature, target.key, target_cup)), out_key=OBSERVATION_KEY,
                   del_keys=False),
        RewardSum(),
    )
    return TransformedEnv(base, transforms)


def make_worker_env(
    embedding: dict[str, Any],
    target: AlignmentTarget,
    *,
    seed: int | None,
    first_episode: int = 0,
    num_threads: int = 0,
    device: str | None = None,
    **env_kwargs: Any,
) -> TransformedEnv:
    """The env of one collector process (``collector.backend=multi_sync`` or ``ray``), built in
    that process, with its own copy of the embedding network.

    Module level, with the checkpoint's contents rather than its path, so that
    ``functools.partial(make_worker_env, ...)`` pickles into a subprocess or a Ray actor on a
    machine that has no copy of the checkpoint file.

    The process's torch generator is seeded here from ``seed`` and ``first_episode``: the
    collector in this process draws the exploration noise and the random first actions from it,
    and a forked or spawned process would otherwise start from its parent's state or from
    torch's fixed default, the same in every collector.

    Args:
        embedding: an embedding checkpoint dict (:meth:`atnet_rl.nets.EmbeddingNet.checkpoint`).
        target: what the reward compares (:func:`atnet_rl.agents.alignment_target`).
        seed: this worker's episode-0 seed (:class:`SeededEpisodes`); ``None``: unseeded.
        first_episode: this worker's first episode index (resume).
        num_threads: torch intra-op threads of this process; 0: torch's default.
        device: where this process runs the embedding networks (``ATNetEmbedding``'s
            ``device``); ``None``: the CPU, unpinned.
        **env_kwargs: the other keyword arguments of :func:`make_pour_env` (one env worker).
    """
    if num_threads > 0:
        torch.set_num_threads(num_threads)
    if seed is not None:
        torch.manual_seed(seed + first_episode)
    net = load_embedding_net(embedding).eval()
    return make_pour_env(ATNetEmbedding(net, device=device), target, seed=seed,
                         first_episode=first_episode, **env_kwargs)
