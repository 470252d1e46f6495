"""Deterministic evaluation of a policy in the pour env and the side-by-side video.

Metrics of one evaluation (written to ``eval.json`` by the recipe):

- ``mean_return``: the mean over episodes of the accumulated expert-alignment reward.
- ``mean_beads_in_target``: the mean over episodes of the fraction of beads in the target cup
  at the episode's end.
- ``success_rate``: the fraction of episodes that end with at least ``success_threshold`` of
  the beads in the target (the project's target: >= 0.7 on >= 80% of episodes).
- ``mean_joint_distance``: the mean over episodes of
  ``mean_t ||q_agent(t) - q_expert(min(t, T-1))||_2`` (radians, 6 joints), where ``q(0)`` is the
  reset state and ``q(t)`` the state after the ``t``-th action, for both trajectories; ``None``
  when the expert's joint trajectory is unknown (a user's own video).

Examples:
    >>> import numpy as np
    >>> joint_trajectory_distance(np.zeros((3, 6)), np.ones((2, 6)))  # sqrt(6) at every t
    2.449489742783178
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import tqdm
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from atnet_rl.files import atomic_path


def joint_trajectory_distance(agent: np.ndarray, expert: np.ndarray) -> float:
    """``mean_t ||agent[t] - expert[min(t, T_e - 1)]||_2`` over the agent's ``T_a`` steps.

    Args:
        agent: ``[T_a, J]`` joint positions of the agent.
        expert: ``[T_e, J]`` joint positions of the expert.
    """
    agent, expert = np.asarray(agent, np.float64), np.asarray(expert, np.float64)
    if agent.ndim != 2 or expert.ndim != 2 or agent.shape[1] != expert.shape[1]:
        raise ValueError(
            f"joint trajectories must be [T, J] with the same J; got agent {agent.shape}, "
            f"expert {expert.shape}"
        )
    if len(agent) == 0 or len(expert) == 0:
        raise ValueError(f"empty joint trajectory: agent {agent.shape}, expert {expert.shape}")
    index = np.minimum(np.arange(len(agent)), len(expert) - 1)
    return float(np.linalg.norm(agent - expert[index], axis=1).mean())


@dataclass
class EvaluationResult:
    """Per-episode numbers of a deterministic evaluation and the first episode's frames."""

    returns: list[float]
    beads_in_target: list[float]
    joint_distances: list[float] | None
    success_threshold: float
    frames: np.ndarray | None = field(default=None, repr=False)

    def summary(self) -> dict[str, Any]:
        """The JSON-able metrics (see the module docstring)."""
        beads = np.asarray(self.beads_in_target)
        return {
            "episodes": len(self.returns),
            "mean_return": float(np.mean(self.returns)),
            "returns": [float(r) for r in self.returns],
            "mean_beads_in_target": float(beads.mean()),
            "beads_in_target": [float(b) for b in beads],
            "success_threshold": self.success_threshold,
            "success_rate": float((beads >= self.success_threshold).mean()),
            "mean_joint_distance": (
                None if self.joint_distances is None else float(np.mean(self.joint_distances))
            ),
            "joint_distances": self.joint_distances,
        }


def _trajectory(rollout: TensorDictBase, key: str) -> torch.Tensor:
    # the state at reset and after every action: root entries, then the last "next" entry
    return torch.cat([rollout[key], rollout["next", key][-1:]])


def evaluate_policy(
    env: EnvBase,
    actor: torch.nn.Module,
    episodes: int,
    max_steps: int,
    expert_joint_pos: np.ndarray | None = None,
    success_threshold: float = 0.7,
    keep_frames: bool = True,
    pixels_key: str = "pixels",
    seed: int | None = None,
    progress: bool = True,
) -> EvaluationResult:
    """Runs ``episodes`` rollouts with the deterministic (noise-free) ``actor``.

    An unbatched env runs them one after the other. A batched one, ``batch_size [n]`` (a
    :class:`~torchrl.envs.SerialEnv` of ``n`` pour worlds, ``make_pour_env(...,
    serial_workers=True)``), runs ``n`` at a time, its networks at batch size ``n``: with a
    seed, sub-env ``i`` of round ``r`` starts where episode ``r * n + i`` of the unbatched
    evaluation does (:func:`serial_episode_seed`), and each step's embeddings, actions and
    rewards are the unbatched env's up to float rounding (networks at another batch size round
    otherwise). A closed-loop episode can grow that rounding: over a whole episode the returns
    and beads of the two differ as those of one actor and a copy of it with its weights changed
    in the seventh digit do. Each episode ends at its first done; the last round's sub-envs past
    ``episodes`` run too, unused.

    Args:
        env (EnvBase): a pour env, unbatched or batched as above, with ``"beads_in_target"`` and
            ``"joint_pos"`` in its step output (and ``pixels_key`` when ``keep_frames``).
        actor (nn.Module): the policy; exploration modules inside it are switched off by
            ``ExplorationType.DETERMINISTIC``.
        episodes (int): number of rollouts.
        max_steps (int): steps per rollout at most (a done ends it earlier).
        expert_joint_pos (np.ndarray, optional): ``[T_e, J]`` expert joint trajectory for the
            joint distance; ``None`` leaves the distance out.
        success_threshold (float): bead fraction for an episode to count as a success.
        keep_frames (bool): keep the first episode's frames ``uint8 [T+1, H, W, 3]``.
        pixels_key (str): where the frames are.
        seed (int, optional): ``env.set_seed(seed)`` first, so that every evaluation with one
            seed replays the same start poses (an env of
            :class:`~atnet_rl.agents.imitation_env.SeededEpisodes`).
        progress (bool): show a progress bar of the episodes.
    """
    if episodes < 1:
        raise ValueError(f"eval episodes must be >= 1, got {episodes}")
    returns, beads, distances, frames = [], [], [], None

    def record(rollout: TensorDictBase) -> None:
        """Keeps the numbers of one episode's rollout ``[T]``."""
        nonlocal frames
        returns.append(float(rollout["next", "reward"].sum()))
        beads.append(float(rollout["next", "beads_in_target"][-1]))
        if expert_joint_pos is not None:
            joints = _trajectory(rollout, "joint_pos").numpy()
            distances.append(joint_trajectory_distance(joints, expert_joint_pos))
        if keep_frames and frames is None:
            frames = _trajectory(rollout, pixels_key).numpy()

    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        if env.batch_size:
            _evaluate_batched(env, actor, episodes, max_steps, seed, record, progress)
        else:
            if seed is not None:
                env.set_seed(seed)
            for _ in tqdm.trange(episodes, desc="eval", leave=False, disable=not progress):
                record(env.rollout(max_steps, actor, break_when_any_done=True))
    return EvaluationResult(
        returns=returns,
        beads_in_target=beads,
        joint_distances=distances if expert_joint_pos is not None else None,
        success_threshold=success_threshold,
        frames=frames,
    )


def serial_episode_seed(seed: int, episode: int) -> int:
    """The reset seed of episode ``episode`` of an unbatched evaluation with ``seed``: TorchRL's
    ``set_seed`` resets the env once with the seed itself (``SeededEpisodes``' episode 0), so
    the evaluation's episodes are the ones after it."""
    return seed + 1 + episode


def _evaluate_batched(env: EnvBase, actor: torch.nn.Module, episodes: int, max_steps: int,
                      seed: int | None, record: Callable[[TensorDictBase], None],
                      progress: bool) -> None:
    """:func:`evaluate_policy`'s rounds on a batched env: ``record`` gets each episode's
    rollout, in episode order."""
    if len(env.batch_size) != 1:
        raise ValueError(f"a batched eval env has one batch dimension; got {env.batch_size}")
    width = env.batch_size[0]
    rounds = range(0, episodes, width)
    for first in tqdm.tqdm(rounds, desc="eval", leave=False, disable=not progress):
        # each sub-env reset with its episode's seed, as the unbatched evaluation resets it
        start = env.reset() if seed is None else env.reset(list_of_kwargs=[
            {"seed": serial_episode_seed(seed, first + i)} for i in range(width)])
        # done sub-envs wait for the others (partial steps), unreset
        rollout = env.rollout(max_steps, actor, auto_reset=False, tensordict=start,
                              break_when_any_done=False, break_when_all_done=True)
        done = rollout["next", "done"].reshape(width, -1)
        for i in range(min(width, episodes - first)):
            ends = done[i].nonzero()
            length = int(ends[0]) + 1 if len(ends) else done.shape[1]
            record(rollout[i, :length])


def _resize(frames: np.ndarray, height: int) -> np.ndarray:
    if frames.shape[1] == height:
        return frames
    width = round(frames.shape[2] * height / frames.shape[1])
    interpolation = cv2.INTER_AREA if height < frames.shape[1] else cv2.INTER_NEAREST
    return np.stack([cv2.resize(f, (width, height), interpolation=interpolation) for f in frames])


def write_side_by_side_video(
    agent_frames: np.ndarray,
    expert_frames: np.ndarray,
    path: str | os.PathLike,
    fps: float = 20.0,
    labels: Sequence[str] = ("agent", "expert"),
    min_height: int = 256,
) -> Path:
    """Writes an mp4 (OpenCV, mp4v) of the agent's frames left of the expert's, time-aligned.

    Frame ``t`` shows agent frame ``t`` next to expert frame ``min(t, T_e - 1)``, as the reward
    compares them; the video lasts the agent's episode. Both are scaled to the agent's height,
    or up to ``min_height`` (nearest neighbour, so small frames stay sharp).
    The file is written under a temporary name and renamed when complete.

    Args:
        agent_frames: ``uint8 [T, H, W, 3]`` RGB.
        expert_frames: ``uint8 [T_e, H', W', 3]`` RGB.
        path: the ``.mp4`` to write.
        fps: frame rate of the video.
        labels: captions drawn on the left and right halves.
        min_height: smallest height of the video in px.
    """
    for name, frames in (("agent_frames", agent_frames), ("expert_frames", expert_frames)):
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3 or not len(frames):
            raise ValueError(
                f"{name} must be non-empty uint8 [T, H, W, 3]; got {frames.dtype} {frames.shape}"
            )
    height = max(agent_frames.shape[1], min_height)
    agent_frames = _resize(agent_frames, height)
    expert_frames = _resize(expert_frames, height)
    index = np.minimum(np.arange(len(agent_frames)), len(expert_frames) - 1)
    video = np.concatenate([agent_frames, expert_frames[index]], axis=2)
    path = Path(path)
    scale = 0.6 * height / 256
    with atomic_path(path) as tmp:
        writer = cv2.VideoWriter(
            str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (video.shape[2], video.shape[1])
        )
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV cannot open an mp4v writer for {tmp}")
        for frame in video:
            bgr = np.ascontiguousarray(frame[..., ::-1])
            for k, label in enumerate(labels):
                x = k * agent_frames.shape[2]
                cv2.putText(bgr, label, (x + 4, int(22 * height / 256)), cv2.FONT_HERSHEY_SIMPLEX,
                            scale, (255, 255, 255), 1, cv2.LINE_AA)
            writer.write(bgr)
        writer.release()
    return path
