"""The agent's env: the pour world wrapped for TorchRL, with the AT-Net state and reward.

One env step, in order::

    envs.PourEnv (pixels, joint_pos, joint_vel; info: beads_in_target)       in each worker
      -> TimedPourEnv: fixed layout, per-step render / step wall times in info
      -> GymWrapper (TorchRL)                       [ParallelEnv of n workers when n > 1]
    TransformedEnv(Compose(                                                  in the main process
      InitTracker,             "is_init" for the Ornstein-Uhlenbeck noise
      StepCounter(N),          "step_count", truncation after N steps
      ATNetEmbedding,          pixels -> "atnet_embedding" (pixels dropped unless kept)
      ExpertAlignmentReward,   "reward" = -||E_env(t) - E_expert(t)||
      CatTensors,              ("atnet_embedding", "joint_pos", "joint_vel") -> "observation"
      RewardSum))              "episode_reward"

The paper's MDP state (Section II-C) is exactly the ``"observation"`` vector: the image embedding
plus the joint angles and velocities. The embedding transform sits outside the
:class:`~torchrl.envs.ParallelEnv`, so one network embeds the frames of every worker in one batch
(REFERENCE 7); the workers only simulate and render.

Layouts: ``layout_seed=s`` builds every episode in the scene of the expert video recorded with seed
``s`` (its robot base offset and target cup), from a start pose that differs per episode (the
env's seeded generator, +-``envs.pour_env.START_JOINT_JITTER`` rad per joint), so that evaluation
episodes are not copies of one another; ``None`` draws a new layout per episode.

Examples:
    >>> env = make_base_env(image_size=32, max_episode_steps=5, layout_seed=3)  # doctest: +SKIP
    >>> env.rollout(3)["next", "render_s"].shape  # doctest: +SKIP
    torch.Size([3])
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np
import torch
from torchrl.data import Unbounded
from torchrl.envs import (
    CatTensors,
    Compose,
    EnvBase,
    GymWrapper,
    InitTracker,
    ParallelEnv,
    RewardSum,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.gym_like import default_info_dict_reader

from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward

EMBEDDING_KEY = "atnet_embedding"
STATE_KEYS = (EMBEDDING_KEY, "joint_pos", "joint_vel")
INFO_KEYS = ("beads_in_target", "render_s", "step_s")
# Per-step bookkeeping the replay buffer does not need (the state is in "observation").
NOT_FOR_BUFFER = ("render_s", "step_s", "beads_in_target", *STATE_KEYS)


class TimedPourEnv(gymnasium.Wrapper):
    """Fixes the scene layout, and reports each step's render and total wall time in ``info``.

    Rendering is timed by wrapping the env's ``render_camera`` method on the instance (the
    env's observation calls it through ``self``), so ``info["render_s"]`` is the camera time of
    the step and ``info["step_s"] - info["render_s"]`` the physics and bookkeeping time. The info
    values are numpy ``float32`` scalars, which TorchRL's info reader needs.

    Args:
        env (gymnasium.Env): an ``envs.PourEnv`` (possibly wrapped).
        layout_seed (int, optional): every reset builds the scene (robot base offset, target
            cup) of ``reset(seed=layout_seed)``, from a start pose of the env's own generator
            (``PourEnv``'s ``layout_seed`` option); ``None``: a new layout per reset.
    """

    def __init__(self, env: gymnasium.Env, layout_seed: int | None = None) -> None:
        super().__init__(env)
        self.layout_seed = layout_seed
        self._render_s = 0.0
        base = env.unwrapped
        render = base.render_camera

        @functools.wraps(render)
        def timed_render(*args: Any, **kwargs: Any) -> np.ndarray:
            start = time.perf_counter()
            try:
                return render(*args, **kwargs)
            finally:
                self._render_s += time.perf_counter() - start

        base.render_camera = timed_render

    def _info(self, info: dict[str, Any], start: float) -> dict[str, Any]:
        return {
            "beads_in_target": np.float32(info["beads_in_target"]),
            "render_s": np.float32(self._render_s),
            "step_s": np.float32(time.perf_counter() - start),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        start, self._render_s = time.perf_counter(), 0.0
        if self.layout_seed is not None:
            options = {**(options or {}), "layout_seed": self.layout_seed}
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, self._info(info, start)

    def step(self, action):
        start, self._render_s = time.perf_counter(), 0.0
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._info(info, start)


def make_base_env(
    image_size: int = 64,
    policy_camera: str = "third_person_0",
    num_beads: int = 30,
    max_episode_steps: int = 100,
    layout_seed: int | None = None,
    terminate_on_failure: bool = False,
) -> GymWrapper:
    """One pour world as a TorchRL env: ``pixels``, ``joint_pos``, ``joint_vel`` and the info
    entries ``beads_in_target``, ``render_s``, ``step_s`` (float32 scalars) in every step.

    Module level and keyword-only in use so that ``functools.partial(make_base_env, ...)``
    pickles into :class:`~torchrl.envs.ParallelEnv` workers.

    ``terminate_on_failure`` defaults to ``False`` here (PourEnv's default is ``True``): the
    expert-alignment reward is negative at every step, so an episode that ends when the target
    cup is knocked over would pay the agent for knocking it over early. Fixed-length episodes
    compare the agent with the whole expert video instead.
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
    wrapped = GymWrapper(TimedPourEnv(env, layout_seed), from_pixels=False, pixels_only=False)
    spec = {key: Unbounded(shape=(), dtype=torch.float32) for key in INFO_KEYS}
    return wrapped.set_info_dict_reader(default_info_dict_reader(list(INFO_KEYS), spec=spec))


def make_pour_env(
    embedding: ATNetEmbedding,
    expert: torch.Tensor,
    *,
    image_size: int,
    policy_camera: str,
    num_beads: int,
    max_episode_steps: int,
    layout_seed: int | None,
    terminate_on_failure: bool = False,
    num_workers: int = 1,
    reward_scale: float = 1.0,
    reward_window: int = 0,
    reward_normalize: bool = False,
) -> TransformedEnv:
    """The agent's env (see the module docstring): pixels in, ``"observation"`` and reward out.

    Args:
        embedding (ATNetEmbedding): the embedding transform; one instance per env (a transform
            belongs to one env), several may share one network.
        expert (Tensor): the expert trajectory ``[T, D]`` for :class:`ExpertAlignmentReward`.
        image_size, policy_camera, num_beads, max_episode_steps, layout_seed,
            terminate_on_failure: see :func:`make_base_env`.
        num_workers (int): ``1``: the env in this process; ``n > 1``: a
            :class:`~torchrl.envs.ParallelEnv` of ``n`` worker processes (batch size ``[n]``)
            with every transform in this process.
        reward_scale, reward_window, reward_normalize: ``scale``, ``window``, ``normalize`` of
            :class:`ExpertAlignmentReward`.

    Raises:
        ValueError: the embedding network's image size is not the camera's ``image_size``.
    """
    if embedding.image_size != image_size:
        raise ValueError(
            f"the embedding network takes {embedding.image_size} px images but the env camera "
            f"renders {image_size} px (env.image_size); train or pick an embedding for "
            f"{image_size} px, or set env.image_size={embedding.image_size}"
        )
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers}")
    make: Callable[[], EnvBase] = functools.partial(
        make_base_env,
        image_size=image_size,
        policy_camera=policy_camera,
        num_beads=num_beads,
        max_episode_steps=max_episode_steps,
        layout_seed=layout_seed,
        terminate_on_failure=terminate_on_failure,
    )
    base = make() if num_workers == 1 else ParallelEnv(num_workers, make)
    transforms = Compose(
        InitTracker(),
        StepCounter(max_episode_steps),
        embedding,
        ExpertAlignmentReward(
            expert,
            in_key=EMBEDDING_KEY,
            scale=reward_scale,
            window=reward_window,
            normalize=reward_normalize,
        ),
        CatTensors(list(STATE_KEYS), out_key="observation", del_keys=False),
        RewardSum(),
    )
    return TransformedEnv(base, transforms)
