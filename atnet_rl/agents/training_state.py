"""The agent's checkpoint: everything a killed DDPG run needs to continue where it stopped.

One file, written atomically (:func:`atnet_rl.nets.write_atomic`: temp file + rename), read with
``torch.load(weights_only=True)``. It holds the loss module's state (actor, critic and both target
networks), the exploration noise's annealing state, both optimisers, the replay buffer (storage
and priorities: a few hundred bytes per transition, since it holds embeddings and joint states,
not frames), the frame and update counters, the per-episode history and the RNG state.

What a resumed run does not restore: the episode that was running when the checkpoint was
written (the env restarts from a reset; its transitions so far are in the buffer), and the
collector's internal RNG stream, which is reseeded from ``seed + collected_frames``. A resumed
run is therefore the same run up to the checkpoint, not bit-identical afterwards.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from atnet_rl.nets import write_atomic

FORMAT_VERSION = 2  # 2: learner/progress/best_actor parts, the replay queue


def save_training_state(path: str | os.PathLike, **state: Any) -> Path:
    """Writes ``state`` (plain containers of tensors and numbers) atomically to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic({"format_version": FORMAT_VERSION, **state}, path)
    return path


def load_training_state(path: str | os.PathLike) -> dict[str, Any]:
    """Reads a checkpoint written by :func:`save_training_state`.

    Raises:
        ValueError: the file is not such a checkpoint (another format version or no version).
    """
    path = Path(path)
    state = torch.load(path, map_location="cpu", weights_only=True)
    version = state.get("format_version") if isinstance(state, dict) else None
    if version != FORMAT_VERSION:
        raise ValueError(
            f"{path} is not a ddpg_pour agent checkpoint of format {FORMAT_VERSION} "
            f"(found format_version={version!r})"
        )
    return state
