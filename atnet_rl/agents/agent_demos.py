"""Agent demos: a DDPG run's own training episodes, seen again from the views of a demo.

The embedding learns from expert, failed and play demos; an agent then visits states that none of
them show, and the embedding maps some of them next to the expert's frames: the default run's
agent (the shipped embedding, seed 0) knocked the target cup over in 37 of 48 of its training
episodes replayed here, at a return no better or worse than the expert's pours. Replayed as
multi-view demos, such episodes teach the time-contrastive embedding what the agent changes in the
scene (a toppled or dragged target, a cup tilted beside it), so that the reward sees it.

The replay is exact: the pour world is deterministic, an episode ``k`` of a run with one worker
(``collector.backend=single``, ``collector.num_workers=1``) starts from ``reset(seed=cfg.seed +
k)`` in the expert's scene (``env.layout=expert``), and its actions are in the replay buffer that
the run's checkpoint keeps. Each replay is checked against the buffer's joint angles.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tqdm import tqdm

from atnet_rl.transforms import TimeFeature
from envs.cameras import FIRST_PERSON, SEEN_CAMERAS
from envs.recording import replay_rollout

AGENT_DEMO_PREFIX = "agent"
JOINT_TOLERANCE = 1e-4  # rad: a replay that leaves the buffer's joint angles by more is refused


@dataclass(frozen=True)
class RunEpisode:
    """One training episode of a run: its index, reset seed, actions [T, 6] and the joint angles
    [T, 6] the agent saw before each action (from the buffer's observations)."""

    index: int
    seed: int
    actions: np.ndarray
    joint_pos: np.ndarray


def _joint_pos_start(cfg: DictConfig, width: int) -> int:
    """Where ``joint_pos`` starts in a run's ``"observation"`` of ``width`` entries: they are
    ``imitation_env.state_keys``, i.e. embedding or task state, joint_pos, joint_vel[, time]."""
    time = TimeFeature(cfg.env.max_episode_steps, frequencies=cfg.state.time_frequencies)
    return width - 12 - (time.width if cfg.state.time_feature else 0)


def run_episodes(run_dir: str | os.PathLike) -> tuple[DictConfig, list[RunEpisode]]:
    """The run's config and every complete training episode in its last checkpointed buffer.

    Raises:
        FileNotFoundError: ``run_dir`` holds no config.yaml or no replay buffer.
        ValueError: the run's episodes cannot be replayed one by one (several env workers or
            collectors interleave them, or the buffer overwrote its first transitions).
    """
    run_dir = Path(run_dir)
    config = run_dir / "config.yaml"
    if not config.is_file():
        raise FileNotFoundError(f"{run_dir} holds no config.yaml: not a ddpg_pour run directory")
    cfg = OmegaConf.load(config)
    if cfg.collector.backend != "single" or cfg.collector.num_workers != 1:
        raise ValueError(
            f"{run_dir}: episodes of collector.backend={cfg.collector.backend} with "
            f"num_workers={cfg.collector.num_workers} are interleaved in the buffer; agent demos "
            "need a run with collector.backend=single and collector.num_workers=1"
        )
    buffers = sorted(run_dir.glob("replay_buffer_*"), key=lambda p: int(p.name.rsplit("_", 1)[1]))
    if not buffers:
        raise FileNotFoundError(f"{run_dir} holds no replay_buffer_<frames>/ (no checkpoint yet)")
    writer = json.loads((buffers[-1] / "writer" / "metadata.json").read_text())
    count = int(writer["cursor"])
    if int(writer["write_count"]) != count:
        raise ValueError(f"{buffers[-1]}: the buffer overwrote its oldest transitions")
    data = TensorDict.load_memmap(buffers[-1] / "storage")[:count]
    steps = data["step_count"].reshape(-1).numpy()
    done = data["next", "done"].reshape(-1).numpy()
    observations = data["observation"].numpy()
    actions = data["action"].numpy()
    start = _joint_pos_start(cfg, observations.shape[-1])
    starts = np.flatnonzero(steps == 0)
    episodes = []
    for k, first in enumerate(starts):
        last = starts[k + 1] if k + 1 < len(starts) else count
        if not done[last - 1]:
            continue  # cut off by the checkpoint
        episodes.append(RunEpisode(
            index=k, seed=int(cfg.seed) + k, actions=actions[first:last].astype(np.float32),
            joint_pos=observations[first:last, start:start + 6].astype(np.float64),
        ))
    return cfg, episodes


def record_agent_demos(
    run_dir: str | os.PathLike,
    dataset_root: str | os.PathLike,
    count: int,
    prefix: str = AGENT_DEMO_PREFIX,
    progress: bool = True,
) -> list[Path]:
    """Replay ``count`` training episodes of a run as demos ``<dataset_root>/train/<prefix>_<i>``
    (another ``prefix`` per run keeps the demos of several runs apart: a demo already at a name is
    replaced).

    The episodes are spread evenly over the run's learning (the uniformly random first
    ``collector.init_random_frames`` left out); demo ``i`` is seen by the first-person camera and
    seen third-person camera ``i`` round-robin, like the dataset's play demos. meta.json holds
    ``play`` (true), ``play_kind`` (``"agent"``), ``agent_run``, ``agent_episode`` and the keys of
    ``envs.recording.replay_rollout``.

    Raises:
        ValueError: ``count`` is not a positive integer, ``prefix`` is not a plain name, or the
            run has fewer learning episodes.
        RuntimeError: a replay does not reproduce the run's joint angles (the env's code changed).
    """
    from atnet_rl.data import write_demo

    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"count must be a positive integer, got {count!r}")
    if not prefix or Path(prefix).name != prefix:
        raise ValueError(f"prefix must be a plain file name, got {prefix!r}")
    cfg, episodes = run_episodes(run_dir)
    random_episodes = -(-cfg.collector.init_random_frames // cfg.env.max_episode_steps)
    learning = [e for e in episodes if e.index >= random_episodes]
    if len(learning) < count:
        raise ValueError(
            f"{run_dir} holds {len(learning)} complete episodes after its random ones, "
            f"{count} asked for"
        )
    chosen = [learning[i] for i in np.linspace(0, len(learning) - 1, count).round().astype(int)]
    layout_seed = cfg.expert.seed if cfg.env.layout == "expert" else None
    written = []
    for i, episode in enumerate(tqdm(chosen, desc="agent demos", disable=not progress)):
        cameras = [FIRST_PERSON[0], SEEN_CAMERAS[i % len(SEEN_CAMERAS)]]
        rollout = replay_rollout(episode.seed, episode.actions, cameras, layout_seed=layout_seed,
                                 image_size=cfg.env.image_size, num_beads=cfg.env.num_beads)
        error = np.abs(rollout.joints[: len(episode.actions)] - episode.joint_pos).max()
        if error > JOINT_TOLERANCE:
            raise RuntimeError(
                f"replaying episode {episode.index} of {run_dir} leaves its joint angles by "
                f"{error:.3g} rad: the run was made with other env code or settings"
            )
        meta = {**rollout.meta, "agent_run": str(run_dir), "agent_episode": episode.index}
        path = Path(dataset_root) / "train" / f"{prefix}_{i:04d}"
        write_demo(path, rollout.frames, rollout.labels, meta, fps=float(rollout.fps))
        written.append(path)
    return written
