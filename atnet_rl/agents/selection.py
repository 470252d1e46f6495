"""Which actor the DDPG recipe keeps: its evaluation return seen from more cameras than the agent's.

With ``eval.keep_best`` the recipe's final evaluation uses the actor whose evaluation scored best
so far. The plain score is the evaluation's mean return: the agent's own reward, from the policy
camera, the very quantity the agent was trained to raise, so an actor that found the reward's
trick scores as high as one that pours (docs/results.md: a cup set down on the target's rim with
its beads still in looks, from the policy camera, like the expert's poured beads).

``eval.select_cameras`` (beyond the paper) scores every evaluation episode from other seen cameras
as well, with the same embedding and the expert video recorded from each
(:class:`ViewReturn`); the kept actor is the one with the best :func:`selection_score`, the mean
over the policy camera and those cameras of their mean returns. A trick that fools one view
rarely fools another. Training, the reward and the agent's state are unchanged: the other views
are rendered in the evaluation env only.

Examples:
    >>> selection_score(-30.0, {"third_person_11": -50.0})
    -40.0
    >>> selection_score(-30.0, {})
    -30.0
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward, embed_trajectory


class ViewReturn:
    """The expert-alignment return of one episode seen from another camera.

    ``sum_t R_t`` with :class:`~atnet_rl.transforms.ExpertAlignmentReward`'s rule (``scale``,
    ``window``, ``normalize`` as the env's reward), on the embeddings of the episode's
    ``("next", pixels_key)`` frames and of ``expert_frames``, the expert video from that camera.

    Args:
        embedding (ATNetEmbedding): the embedding of the frames (the state's network).
        expert_frames: ``uint8 [T, H, W, 3]``, the expert seen from the camera.
        pixels_key (str): the rollout's entry of the camera's frames (``pixels_<camera>``).
        scale, window, normalize: as the env's reward.
    """

    def __init__(self, embedding: ATNetEmbedding, expert_frames: np.ndarray | torch.Tensor,
                 pixels_key: str, *, scale: float, window: int, normalize: bool):
        self.embedding = embedding
        self.pixels_key = pixels_key
        self.reward = ExpertAlignmentReward(
            embed_trajectory(expert_frames, embedding), in_key="view_embedding",
            scale=scale, window=window, normalize=normalize)

    def __call__(self, rollout: TensorDictBase) -> float:
        """The return of ``rollout`` (one env's ``[T]`` steps, as ``env.rollout`` gives them)."""
        step = rollout["next"]
        if self.pixels_key not in step.keys():
            raise KeyError(f"ViewReturn: the rollout has no ('next', {self.pixels_key!r}) "
                           "frames: render the camera in the env (extra_cameras)")
        views = TensorDict(
            next=TensorDict(view_embedding=embed_trajectory(step[self.pixels_key], self.embedding),
                            step_count=step["step_count"], batch_size=rollout.batch_size),
            batch_size=rollout.batch_size)
        return float(self.reward(views)["next", "reward"].sum())


def selection_score(mean_return: float, view_returns: Mapping[str, float]) -> float:
    """The mean of the policy camera's mean return and each other camera's."""
    return float(np.mean([mean_return, *view_returns.values()]))
