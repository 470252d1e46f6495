"""What the expert-alignment reward compares: the embedding (the paper's), or one of two ceilings.

``reward.source`` of the DDPG recipe picks one; all three go through one
:class:`~atnet_rl.transforms.ExpertAlignmentReward`, so ``scale``, ``normalize`` and ``window`` mean
the same for each:

===============  ==================  =============================================================
source           entry compared      expert trajectory
===============  ==================  =============================================================
``embedding``    ``atnet_embedding``  the embedding of every frame of the expert video (paper)
``joints``       ``joint_pos``        the expert demo's joint angles (``meta.json`` ``joint_pos``)
``state``        ``task_state``       the expert demo's task state (``meta.json`` ``task_state``):
                                      source cup middle (x, y from the target cup), its tilt,
                                      fractions of beads in the source cup, in the target,
                                      spilled; each part divided by
                                      ``envs.TASK_STATE_SCALE`` so that 5 cm, 20 degrees and a
                                      quarter of the beads count alike
===============  ==================  =============================================================

``joints`` and ``state`` are what a perfect embedding could give: one that maps a frame to exactly
the arm's pose, or to exactly the task's progress. They say what the RL side can reach at all, and
need an expert that this project recorded (a user's video has neither trajectory). In scenes that
change per episode (``env.layout=random``) only ``state`` is one: its positions are taken from the
target cup, while the expert's joint angles pour into the expert's own target.

Examples:
    >>> import numpy as np
    >>> from pathlib import Path
    >>> from atnet_rl.agents import ExpertVideo
    >>> video = ExpertVideo(np.zeros((3, 8, 8, 3), np.uint8), np.ones((3, 6)), Path("demo"))
    >>> target = alignment_target("joints", video)
    >>> target.key, tuple(target.trajectory.shape)
    ('joint_pos', (3, 6))
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import torch

from atnet_rl.agents.expert_video import ExpertVideo, ExpertVideoError
from atnet_rl.agents.keys import SOURCE_KEYS
from atnet_rl.transforms import ATNetEmbedding, embed_trajectory

REWARD_SOURCES = ("embedding", "joints", "state")


@dataclass(frozen=True)
class AlignmentTarget:
    """The entry the reward reads (``key``), the expert's ``[T, D]`` trajectory of it, weights."""

    source: str
    key: str
    trajectory: torch.Tensor
    weights: torch.Tensor | None = None


def check_reward_source(source: object, user_video: bool) -> None:
    """Raises ``ValueError`` for an unknown source, or a ceiling asked for with a user's video."""
    if source not in REWARD_SOURCES:
        raise ValueError(f"reward.source must be one of {list(REWARD_SOURCES)}, got {source!r}")
    if source != "embedding" and user_video:
        raise ValueError(
            f"reward.source={source} compares the agent with the expert's recorded "
            f"{'joint angles' if source == 'joints' else 'task state'}, which a user's "
            "expert.video does not have; use reward.source=embedding, or expert.video=null to "
            "record an expert here"
        )


def expert_task_state(expert: ExpertVideo) -> np.ndarray:
    """The expert demo's ``[T, 7]`` task state from its ``meta.json``.

    Raises:
        ExpertVideoError: the expert is not a demo directory with a ``task_state`` of one row
            per frame.
    """
    meta_path = expert.source / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    if "task_state" not in meta:
        raise ExpertVideoError(
            f"{meta_path} has no task_state: reward.source=state needs an expert demo recorded "
            "by atnet_rl.agents.record_expert_demo"
        )
    import envs  # the task state's definition lives with the env that measures it

    if meta.get("task_state_version", 1) != envs.TASK_STATE_VERSION:
        raise ExpertVideoError(
            f"{meta_path} has a task_state of version {meta.get('task_state_version', 1)}, the "
            f"env measures version {envs.TASK_STATE_VERSION}: record the expert demo again"
        )
    state = np.asarray(meta["task_state"], dtype=np.float64)
    timing = expert.timing
    if timing is not None and state.ndim == 2 and len(state) > timing.source_indices.max():
        state = state[timing.source_indices]  # the rows of the frames kept (resampled in time)
    if state.ndim != 2 or len(state) != len(expert.frames):
        raise ExpertVideoError(
            f"{meta_path}: task_state has shape {state.shape}, expected one row per video frame "
            f"({len(expert.frames)})"
        )
    return state


def alignment_target(
    source: str, expert: ExpertVideo, embedding: ATNetEmbedding | None = None,
) -> AlignmentTarget:
    """The reward's target for ``source`` (see the module docstring).

    Args:
        source: ``"embedding"``, ``"joints"`` or ``"state"``.
        expert: the expert video (for ``joints`` / ``state``: a demo this project recorded).
        embedding: the embedding transform, needed for ``"embedding"`` (the expert frames go
            through it exactly as the env's observations do).
    """
    check_reward_source(source, user_video=False)
    if source == "embedding":
        if embedding is None:
            raise ValueError("reward.source=embedding needs the embedding transform")
        trajectory = embed_trajectory(expert.frames, embedding)
        return AlignmentTarget(source, SOURCE_KEYS[source], trajectory)
    if source == "joints":
        if expert.joint_pos is None:
            raise ExpertVideoError(
                f"{expert.source} has no joint_pos in its meta.json: reward.source=joints needs "
                "an expert demo recorded by atnet_rl.agents.record_expert_demo"
            )
        trajectory = torch.as_tensor(expert.joint_pos, dtype=torch.float32)
        return AlignmentTarget(source, SOURCE_KEYS[source], trajectory)
    import envs  # the scale of each task-state part lives with the env that measures it

    trajectory = torch.as_tensor(expert_task_state(expert), dtype=torch.float32)
    weights = torch.as_tensor(1.0 / envs.TASK_STATE_SCALE, dtype=torch.float32)
    return AlignmentTarget(source, SOURCE_KEYS[source], trajectory, weights)
