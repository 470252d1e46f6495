"""Agent demos: a DDPG run's own training episodes, seen again from the views of a demo.

The embedding learns from expert, failed and play demos; an agent then visits states that none of
them show, and the embedding maps some of them next to the expert's frames: the default run's
agent (the shipped embedding, seed 0) knocked the target cup over in 37 of 48 of its training
episodes replayed here, at a return no better or worse than the expert's pours. Replayed as
multi-view demos, such episodes teach the time-contrastive embedding what the agent changes in the
scene (a toppled or dragged target, a cup tilted beside it), so that the reward sees it.

Which episodes: spread evenly over the run's learning (``count``), or chosen by outcome (``pours``
and ``near_pours``): the episodes that poured (at least the run's ``eval.success_threshold`` of the
beads in the target) and those that nearly did. With ``data.align_successes``, the pours among
them that the recording calls successful are the embedding's positives at each step, the
near-pours its negatives; measured in docs/results.md ("Successful demos aligned by step").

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

from atnet_rl.agents.ddpg import TrainingCheckpoint
from atnet_rl.agents.expert_video import expert_scene_seed
from atnet_rl.agents.imitation_env import TASK_STATE_WIDTH, state_keys
from atnet_rl.agents.keys import (
    EMBEDDING_KEY,
    JOINT_POS_KEY,
    JOINT_VEL_KEY,
    SOURCE_KEYS,
    TARGET_OFFSET_KEY,
    TASK_STATE_KEY,
    TIME_KEY,
)
from atnet_rl.transforms import TimeFeature
from envs.cameras import SEEN_CAMERAS, demo_cameras
from envs.recording import replay_rollout

AGENT_DEMO_PREFIX = "agent"
JOINT_TOLERANCE = 1e-4  # rad: a replay that leaves the buffer's joint angles by more is refused
# A near-pour put at least this fraction of the beads in (and fewer than a pour): a few beads in
# tell an episode that reached the target from one that spilled everything beside it.
NEAR_POUR_FRACTION = 0.05
BEADS_TOLERANCE = 1e-6  # a replay whose beads in the target differ from the run's log is refused


@dataclass(frozen=True)
class RunEpisode:
    """One training episode of a run: its index, reset seed, actions [T, 6], the joint angles
    [T, 6] the agent saw before each action (from the buffer's observations) and the fraction of
    the beads in the target at its end (from the checkpoint's episode list)."""

    index: int
    seed: int
    actions: np.ndarray
    joint_pos: np.ndarray
    beads_in_target: float


def _joint_pos_start(cfg: DictConfig, width: int) -> int:
    """Where ``joint_pos`` starts in a run's ``"observation"`` of ``width`` entries, its
    ``imitation_env.state_keys`` concatenated."""
    time = TimeFeature(cfg.env.max_episode_steps, frequencies=cfg.state.time_frequencies)
    keys = state_keys(cfg.state.time_feature, SOURCE_KEYS[cfg.reward.source],
                      cfg.state.get("target_cup", False))
    widths = {JOINT_POS_KEY: 6, JOINT_VEL_KEY: 6, TASK_STATE_KEY: TASK_STATE_WIDTH,
              TARGET_OFFSET_KEY: 2, TIME_KEY: time.width}
    embedding = width - sum(widths[key] for key in keys if key != EMBEDDING_KEY)
    return sum(widths.get(key, embedding) for key in keys[:keys.index(JOINT_POS_KEY)])


def run_episodes(run_dir: str | os.PathLike) -> tuple[DictConfig, list[RunEpisode]]:
    """The run's config and every complete training episode in its last checkpointed buffer.

    Raises:
        FileNotFoundError: ``run_dir`` holds no config.yaml or no checkpoint.pt.
        ValueError: the run's episodes cannot be replayed one by one (several env workers or
            collectors interleave them, or the buffer overwrote its first transitions).
        atnet_rl.replay.UnsafeDataError: the buffer directory the checkpoint names lies outside
            ``run_dir`` or holds what is not data (a pickle: nothing is unpickled).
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
    checkpoint = TrainingCheckpoint(run_dir)
    if not checkpoint.exists():
        raise FileNotFoundError(f"{run_dir} holds no {checkpoint.name} (no checkpoint yet)")
    state = checkpoint.peek()
    buffer = checkpoint.buffer_dir(state)  # inside run_dir, only data: nothing is unpickled
    logged = state["progress"]["episodes"]
    writer = json.loads((buffer / "writer" / "metadata.json").read_text())
    count = int(writer["cursor"])
    if int(writer["write_count"]) != count:
        raise ValueError(f"{buffer}: the buffer overwrote its oldest transitions")
    data = TensorDict.load_memmap(buffer / "storage", allow_pickle=False)[:count]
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
        if k >= len(logged):
            raise ValueError(f"{run_dir}: the buffer holds episode {k}, the checkpoint's log "
                             f"only {len(logged)} episodes")
        episodes.append(RunEpisode(
            index=k, seed=int(cfg.seed) + k, actions=actions[first:last].astype(np.float32),
            joint_pos=observations[first:last, start:start + 6].astype(np.float64),
            beads_in_target=float(logged[k]["beads_in_target"]),
        ))
    return cfg, episodes


def _spread(episodes: list[RunEpisode], count: int) -> list[RunEpisode]:
    """``count`` of ``episodes`` at evenly spaced positions, first and last included."""
    return [episodes[i] for i in np.linspace(0, len(episodes) - 1, count).round().astype(int)]


def choose_episodes(
    episodes: list[RunEpisode],
    count: int | None = None,
    pours: int = 0,
    near_pours: int = 0,
    pour_fraction: float = 0.7,
) -> list[RunEpisode]:
    """The episodes to replay: ``count`` spread evenly over ``episodes``, or by outcome, ``pours``
    spread evenly over those with at least ``pour_fraction`` of the beads in the target, then
    ``near_pours`` over those with at least :data:`NEAR_POUR_FRACTION` and fewer than a pour.

    Raises:
        ValueError: both or neither of ``count`` and ``pours``/``near_pours`` are given, a number
            is not a non-negative integer (``count`` positive), or fewer episodes qualify.
    """
    for name, value in (("count", count), ("pours", pours), ("near_pours", near_pours)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or value < (1 if name == "count" else 0)):
            kind = "a positive" if name == "count" else "a non-negative"
            raise ValueError(f"{name} must be {kind} integer, got {value!r}")
    by_outcome = pours + near_pours > 0
    if (count is None) != by_outcome:
        raise ValueError("give either count (episodes spread over the learning) or pours and "
                         f"near_pours (episodes by outcome), got count={count!r}, "
                         f"pours={pours!r}, near_pours={near_pours!r}")
    if count is not None:
        groups = [("", episodes, count)]
    else:
        groups = [
            (f" with >= {pour_fraction:g} of the beads in",
             [e for e in episodes if e.beads_in_target >= pour_fraction], pours),
            (f" with {NEAR_POUR_FRACTION:g} to {pour_fraction:g} of the beads in",
             [e for e in episodes if NEAR_POUR_FRACTION <= e.beads_in_target < pour_fraction],
             near_pours),
        ]
    chosen = []
    for what, group, wanted in groups:
        if len(group) < wanted:
            raise ValueError(
                f"{len(group)} episodes{what} after the random ones, {wanted} asked for")
        if wanted:
            chosen += _spread(group, wanted)
    return chosen


def record_agent_demos(
    run_dir: str | os.PathLike,
    dataset_root: str | os.PathLike,
    count: int | None = None,
    prefix: str = AGENT_DEMO_PREFIX,
    progress: bool = True,
    pours: int = 0,
    near_pours: int = 0,
    third_person_views: int = 1,
) -> list[Path]:
    """Replay training episodes of a run as demos ``<dataset_root>/train/<prefix>_<i>`` (another
    ``prefix`` per run keeps the demos of several runs apart: a demo already at a name is
    replaced).

    The episodes (:func:`choose_episodes`) are of the run's learning (the uniformly random first
    ``collector.init_random_frames`` left out): ``count`` spread evenly over it, or ``pours`` and
    ``near_pours`` by the fraction of beads they put in the target (a pour: at least the run's
    ``eval.success_threshold``). Demo ``i`` is seen by the first-person camera and
    ``third_person_views`` seen third-person cameras (``envs.cameras.demo_cameras``: the first
    ``i`` round-robin, like the dataset's play demos, the others drawn), so that a multi-view
    embedding learns the agent's states across views too. meta.json holds
    ``play`` (true), ``play_kind`` (``"agent"``), ``agent_run``, ``agent_episode``, and the keys
    of ``envs.recording.replay_rollout``, whose ``success`` (beads and an upright target, the
    recording's rule) is what ``data.align_successes`` reads.

    Raises:
        ValueError: the episode numbers are not as :func:`choose_episodes` needs them, ``prefix``
            is not a plain name, ``third_person_views`` is not in 1..12, or the run has fewer
            such episodes.
        RuntimeError: a replay does not reproduce the run's joint angles or beads (the env's code
            changed).
    """
    from atnet_rl.data import write_demo

    if not prefix or Path(prefix).name != prefix:
        raise ValueError(f"prefix must be a plain file name, got {prefix!r}")
    if isinstance(third_person_views, bool) or not isinstance(third_person_views, int) \
            or not 1 <= third_person_views <= len(SEEN_CAMERAS):
        raise ValueError(f"third_person_views must be in 1..{len(SEEN_CAMERAS)}, got "
                         f"{third_person_views!r}")
    cfg, episodes = run_episodes(run_dir)
    random_episodes = -(-cfg.collector.init_random_frames // cfg.env.max_episode_steps)
    learning = [e for e in episodes if e.index >= random_episodes]
    try:
        chosen = choose_episodes(learning, count, pours, near_pours,
                                 pour_fraction=float(cfg.eval.success_threshold))
    except ValueError as error:
        raise ValueError(f"{run_dir}: {error}") from None
    layout_seed = expert_scene_seed(cfg.env.layout, cfg.expert.video, cfg.expert.seed)
    written = []
    for i, episode in enumerate(tqdm(chosen, desc="agent demos", disable=not progress)):
        cameras = list(demo_cameras(SEEN_CAMERAS, i, third_person_views))
        rollout = replay_rollout(episode.seed, episode.actions, cameras, layout_seed=layout_seed,
                                 image_size=cfg.env.image_size, num_beads=cfg.env.num_beads)
        error = np.abs(rollout.joints[: len(episode.actions)] - episode.joint_pos).max()
        beads_error = abs(rollout.meta["beads_in_target"] - episode.beads_in_target)
        if error > JOINT_TOLERANCE or beads_error > BEADS_TOLERANCE:
            raise RuntimeError(
                f"replaying episode {episode.index} of {run_dir} leaves its joint angles by "
                f"{error:.3g} rad and its beads in the target by {beads_error:.3g}: the run was "
                "made with other env code or settings"
            )
        meta = {**rollout.meta, "agent_run": str(run_dir), "agent_episode": episode.index}
        path = Path(dataset_root) / "train" / f"{prefix}_{i:04d}"
        write_demo(path, rollout.frames, rollout.labels, meta, fps=float(rollout.fps))
        written.append(path)
    return written
