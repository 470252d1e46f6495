"""The agent's checkpoint: everything a killed DDPG run needs to continue where it stopped.

One file, written atomically (:func:`atnet_rl.files.torch_save`: temp file + rename), read with
``torch.load(weights_only=True)`` (:func:`atnet_rl.nets.checkpoint.load_weights`).
:class:`atnet_rl.agents.TrainingCheckpoint` puts into it the
learner (actor, critic, both target networks, both optimisers), the exploration noise's annealing
state, the best actor so far, the counters and histories, torch's RNG state and the name of the
replay buffer's directory (storage, priorities and the CER queue: a few hundred bytes per
transition, since it holds embeddings and joint states, not frames).

The recipe checkpoints after the learning of a collector batch. When ``frames_per_batch`` is a
multiple of ``num_workers * max_episode_steps`` (the default) that is an episode boundary, and
since episode ``k`` of a worker is seeded by ``k`` alone (:class:`~atnet_rl.agents.SeededEpisodes`),
a resumed run collects, samples and learns exactly what the uninterrupted run would have.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from atnet_rl.files import torch_save
from atnet_rl.nets.checkpoint import CheckpointError, load_weights

FORMAT_VERSION = 2  # 2: learner/progress/best_actor parts, the replay queue


def save_training_state(path: str | os.PathLike, **state: Any) -> Path:
    """Writes ``state`` (plain containers of tensors and numbers) atomically to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch_save({"format_version": FORMAT_VERSION, **state}, path)
    return path


def load_training_state(path: str | os.PathLike) -> dict[str, Any]:
    """Reads a checkpoint written by :func:`save_training_state`.

    Raises:
        MissingFileError: ``path`` does not exist.
        CheckpointError: the file is not such a checkpoint (unreadable, another format version
            or no version).
    """
    path = Path(path)
    state = load_weights(path, "ddpg_pour agent checkpoint")
    version = state.get("format_version") if isinstance(state, dict) else None
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} is not a ddpg_pour agent checkpoint of format {FORMAT_VERSION} "
            f"(found format_version={version!r})"
        )
    return state
