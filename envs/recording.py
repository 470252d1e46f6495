"""Recording scripted pours as multi-view demos (``atnet_rl.data`` format) and whole datasets.

A demo has two views, like the paper's simulated dataset: ``view0`` = the fixed first-person camera,
``view1`` = one third-person camera (seen set for train/val/test, unseen set for test_unseen). Frame
t is the world after t steps (frame 0 right after reset), so a demo of ``max_episode_steps`` steps
has ``max_episode_steps + 1`` frames, each with its labels (``envs.labels``). Demos are recorded
with ``terminate_on_failure=False``: a toppled target stays in the video until the end.

Splits (``make_dataset``): ``train`` holds expert and failed pours, ``val`` at least one expert
pour per seen third-person camera, ``test`` expert pours from seen cameras, ``test_unseen`` expert
pours from the held-out cameras. Third-person cameras and failure kinds are assigned round-robin.
Every demo's env seed is ``seed * 1_000_003 + k`` with k its index in a fixed job order, and the
expert's jitter seed is the same number, so a dataset is a function of ``seed`` and the preset only,
whatever the number of workers.

Play data (``record_play_demo``, ``DatasetPreset.train_play``): the embedding learns from expert
and scripted failed pours only, so the poses an RL agent visits lie off its training distribution,
and an agent finds poses that the embedding maps next to the expert's frames. Play demos are
multi-view videos of other arm motions, with beads, from the same two cameras (first person + one
seen third-person camera, round-robin after the failed pours), in the same demo format, so
``MultiViewVideos`` and the time-contrastive sampler take them like any other train demo. Two
kinds (``PLAY_KINDS``), alternating in a dataset (play demo i is ``"random"`` for even i):

- ``"random"``: the arm tracks a smooth random joint trajectory: from the start pose, min-jerk
  segments of 8-25 steps to waypoints drawn uniformly in ``HOME_JOINTS +- RANDOM_SPAN * scale``
  (inside the joint limits); a quarter of the segments hold (the arm pauses). Joint 6 spans up
  to +-2.5 rad, so the cup tilts either way and beads spill in many demos. ``scale`` is drawn
  per demo in ``RANDOM_SCALE``: some demos stay near the start pose, some sweep wide.
- ``"perturbed"``: the scripted expert (jitter seed = the motion seed) tracking its own plan plus
  a smooth random joint offset (the same kind of path from 0, waypoints in ``+- PERTURB_SPAN *
  scale``, ``scale`` drawn in ``PERTURB_SCALE``): near-pours, pours beside the target, partial
  pours and spills on the way.

Measured at 30 beads and 100 steps, seeds 0-7 (random) and 0-11 (perturbed): random spilled
beads in 6 of 8 demos (0.43-1.0 of them) and put 10% in the target once; perturbed put >= 90% of
the beads in on 4 of 12, 30-87% on 7 and 3% on 1, and toppled the target on 2.

Both are P-controlled like the expert (``(q_ref(t + 1) - q(t)) * control_hz``, normalised by
``MAX_JOINT_VELOCITY`` and clipped to the action bounds [-1, 1]) and deterministic per seed: the
seed fixes the scene (env reset) and the motion (``PlayMotion``'s generator), so the same seed
gives the same frames and joints. meta.json holds ``"play": true``, ``"play_kind"``,
``"play_scale"``, ``"motion_seed"``, ``"beads_spilled"`` and the keys of other demos
(``"failure"`` is None: tell play demos apart by ``meta.get("play", False)``; demos of other
kinds do not hold the key). In ``make_dataset`` play demo i of ``train_play`` goes to
``train/play_<kind>_<i>`` with env seed ``seed * 1_000_003 + PLAY_SEED_OFFSET + i``, a range no
other demo's seed reaches, so adding play demos to a dataset already recorded changes none of
its demos and reuses none of their seeds.

Replayed episodes (``replay_rollout``): recorded actions from a reset seed (and layout seed) give
the same trajectory again, seen by any cameras; ``atnet_rl.agents.agent_demos`` makes demos of an
RL run's own episodes this way (``"play_kind": "agent"``).
"""

from __future__ import annotations

import json
import multiprocessing
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from envs.cameras import CAMERAS, FIRST_PERSON, SEEN_CAMERAS, UNSEEN_CAMERAS, camera_spec
from envs.expert import FAILURE_KINDS, ScriptedExpert, _min_jerk
from envs.pour_env import HOME_JOINTS, MAX_JOINT_VELOCITY, PourEnv
from envs.scene import EARLIER_RENDERING, rendering

SUCCESS_FRACTION = 0.9
DATASET_SEED_STRIDE = 1_000_003
PLAY_SEED_OFFSET = 500_000
PLAY_KINDS = ("random", "perturbed")
RANDOM_SPAN = np.array([1.2, 0.7, 0.7, 1.0, 0.8, 2.5])  # rad around HOME_JOINTS, per joint
RANDOM_SCALE = (0.35, 1.0)
PERTURB_SPAN = np.array([0.4, 0.3, 0.3, 0.4, 0.4, 1.2])  # rad of offset, per joint
PERTURB_SCALE = (0.3, 1.0)
SEGMENT_STEPS = (8, 25)
HOLD_PROBABILITY = 0.25
JOINT_MARGIN = 0.05  # rad kept from the URDF limits by random waypoints


@dataclass(frozen=True)
class DatasetPreset:
    """Demo counts per split; failed pours and play demos go to train on top of ``train``."""

    train: int
    train_failed: int
    val: int
    test: int
    test_unseen: int
    train_play: int = 0
    # third-person cameras per demo beside the first-person one (the paper's dataset: 1); with
    # more, two third-person views of one moment meet in a batch as anchor and positive
    third_person_views: int = 1

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"DatasetPreset.{f.name} must be an integer >= 0, got {value!r}")
        if not 1 <= self.third_person_views <= len(SEEN_CAMERAS):
            raise ValueError(f"DatasetPreset.third_person_views must be in 1..{len(SEEN_CAMERAS)}"
                             f", got {self.third_person_views}")
        if self.train_play > DATASET_SEED_STRIDE - PLAY_SEED_OFFSET:
            raise ValueError(
                f"DatasetPreset.train_play must be at most {DATASET_SEED_STRIDE - PLAY_SEED_OFFSET}"
                f" (its seeds would reach the next dataset seed's), got {self.train_play}"
            )


DATASET_PRESETS: dict[str, DatasetPreset] = {
    # A few minutes on two CPU cores; val covers every seen camera once.
    "default": DatasetPreset(
        train=28, train_failed=8, val=len(SEEN_CAMERAS), test=4, test_unseen=len(UNSEEN_CAMERAS)
    ),
    # The paper's sizes (Section III-A): 212 expert pours (175 / 12 / 25) + 75 failed in train.
    "paper": DatasetPreset(train=175, train_failed=75, val=12, test=25, test_unseen=25),
}


# -- one rollout ---------------------------------------------------------------------------------


@dataclass
class Rollout:
    """One recorded episode: what ``write_demo`` needs, and the arm's trajectory.

    ``frames``: one uint8 [T + 1, H, W, 3] per camera; ``labels``: T + 1 label dicts; ``joints``:
    float64 [T + 1, 6] joint positions; ``actions``: float32 [T, 6]; ``info``: the last step's info;
    ``toppled``: whether the target cup tipped over at any step; ``meta``: the demo's meta.json
    content (before write_demo's own keys); ``fps``: the env's control rate.
    """

    frames: list[np.ndarray]
    labels: list[dict[str, int]]
    joints: np.ndarray
    actions: np.ndarray
    info: dict[str, Any]
    toppled: bool
    meta: dict[str, Any]
    fps: float


def _check_cameras(cameras: Sequence[str], what: str) -> list[str]:
    """Every camera name is one the pour env renders; raised before any env is built."""
    cameras = list(cameras)
    if not cameras:
        raise ValueError(f"{what}: cameras must name at least one camera")
    for name in cameras:
        if name not in CAMERAS:
            raise KeyError(
                f"{what}: unknown camera {name!r}, the pour env has no such camera; expected "
                f"names from {sorted(CAMERAS)}"
            )
    return cameras


def camera_specs(cameras: Sequence[str]) -> dict[str, dict[str, Any]]:
    """What a demo's meta.json keeps of each camera (eye, target, field of view, orbit yaw and
    distance), by name: two recordings saw the same images only if these are equal."""
    return {
        name: {
            "eye": list(camera_spec(name).eye),
            "target": list(camera_spec(name).target),
            "fov_deg": camera_spec(name).fov_deg,
            "yaw_deg": camera_spec(name).yaw_deg,
            "distance": camera_spec(name).distance,
        }
        for name in cameras
    }


def _rollout(
    seed: int,
    cameras: Sequence[str],
    make_policy: Callable[[PourEnv], Callable[[dict[str, np.ndarray]], np.ndarray]],
    image_size: int,
    num_beads: int,
    max_episode_steps: int,
    layout_seed: int | None = None,
) -> tuple[Rollout, Callable]:
    """Reset a fresh env with ``seed`` (in the scene of ``layout_seed`` if given) and run
    ``make_policy(env)`` for ``max_episode_steps`` steps, rendering every camera at every frame
    (the last one is the env's policy camera)."""
    env = PourEnv(
        image_size=image_size,
        policy_camera=cameras[-1],
        num_beads=num_beads,
        max_episode_steps=max_episode_steps,
        terminate_on_failure=False,
    )
    try:
        policy = make_policy(env)
        options = None if layout_seed is None else {"layout_seed": int(layout_seed)}
        obs, info = env.reset(seed=seed, options=options)
        frames: list[list[np.ndarray]] = [[] for _ in cameras]
        labels: list[dict[str, int]] = []
        joints: list[np.ndarray] = []
        actions: list[np.ndarray] = []
        toppled = False

        def capture(obs: dict[str, np.ndarray], info: dict[str, Any]) -> None:
            for k, name in enumerate(cameras):
                last = k == len(cameras) - 1
                frames[k].append(obs["pixels"] if last else env.render_camera(name))
            labels.append(dict(info["labels"]))
            joints.append(env.joint_state()[0])

        capture(obs, info)
        truncated = False
        while not truncated:
            action = np.asarray(policy(obs), dtype=np.float32)
            actions.append(action)
            obs, _, _, truncated, info = env.step(action)
            toppled = toppled or info["target_toppled"]
            capture(obs, info)
        steps = int(env.step_count)
        fps = float(env.control_hz)
    finally:
        env.close()
    rollout = Rollout(
        frames=[np.stack(view) for view in frames],
        labels=labels,
        joints=np.stack(joints),
        actions=np.stack(actions),
        info=info,
        toppled=bool(toppled),
        meta={"steps": steps},
        fps=fps,
    )
    return rollout, policy


def _outcome(rollout: Rollout, num_beads: int) -> dict[str, Any]:
    beads = float(rollout.info["beads_in_target"])
    return {
        "beads_in_target": beads,
        "success": bool(beads >= SUCCESS_FRACTION and not rollout.toppled),
        "target_toppled": rollout.toppled,
        "steps": rollout.meta["steps"],
        "num_beads": int(num_beads),
    }


def record_demo(
    directory: str | os.PathLike,
    seed: int,
    cameras: Sequence[str],
    failure: str | None = None,
    image_size: int = 64,
    num_beads: int = 30,
    max_episode_steps: int = 100,
    expert_seed: int | None = None,
    fps: float | None = None,
) -> dict[str, Any]:
    """Roll out the scripted expert once and write the demo with ``atnet_rl.data.write_demo``.

    Args:
        directory: the demo directory to write (replaced if it already holds a demo).
        seed: the env's reset seed.
        cameras: one camera name per view (e.g. ``["first_person", "third_person_3"]``).
        failure: None for an expert pour, else one of ``envs.FAILURE_KINDS``.
        image_size: side of the square frames.
        num_beads: beads in the source cup.
        max_episode_steps: steps recorded (frames = steps + 1).
        expert_seed: the expert's jitter seed; defaults to ``seed``.
        fps: video frame rate; defaults to the env's control rate.

    Returns:
        The meta dict written to meta.json (before write_demo's own keys): seed, expert_seed,
        cameras, camera specs, failure, beads_in_target, success, target_toppled, steps.
    """
    from atnet_rl.data import write_demo

    if not cameras:
        raise ValueError("cameras must name at least one camera")
    for name in cameras:
        camera_spec(name)
    expert_seed = seed if expert_seed is None else expert_seed
    rollout, _ = _rollout(
        seed,
        cameras,
        lambda env: ScriptedExpert(env, failure=failure, seed=expert_seed),
        image_size,
        num_beads,
        max_episode_steps,
    )
    meta = {
        "seed": int(seed),
        "expert_seed": int(expert_seed),
        "cameras": list(cameras),
        "camera_specs": camera_specs(cameras),
        "rendering": rendering(),
        "failure": failure,
        **_outcome(rollout, num_beads),
    }
    write_demo(
        directory, rollout.frames, rollout.labels, meta,
        fps=float(fps if fps is not None else rollout.fps),
    )
    return meta


# -- play data -----------------------------------------------------------------------------------


def _smooth_path(
    rng: np.random.Generator, steps: int, start: np.ndarray, draw: Callable[[], np.ndarray]
) -> np.ndarray:
    """[steps + 1, 6]: from ``start``, min-jerk segments of ``SEGMENT_STEPS`` steps to waypoints
    ``draw()``; with probability ``HOLD_PROBABILITY`` a segment holds the previous waypoint."""
    path = np.empty((steps + 1, len(start)))
    path[0] = current = np.asarray(start, dtype=float)
    t = 0
    while t < steps:
        length = int(rng.integers(SEGMENT_STEPS[0], SEGMENT_STEPS[1] + 1))
        goal = current if rng.random() < HOLD_PROBABILITY else np.asarray(draw(), dtype=float)
        for i in range(1, min(length, steps - t) + 1):
            path[t + i] = current + _min_jerk(i / length) * (goal - current)
        t += length
        current = goal
    return path


class PlayMotion:
    """A callable ``obs -> action`` that moves the arm for play data (see the module docstring).

    Args:
        env: a ``PourEnv`` or a gymnasium wrapper around one.
        kind: one of ``PLAY_KINDS``: ``"random"`` or ``"perturbed"`` (the scripted expert plus a
            smooth joint offset).
        seed: seeds the motion (the path and its scale, drawn again at every episode).
        expert_seed: the perturbed expert's jitter seed; defaults to ``seed``.

    Attributes:
        scale: the current episode's amplitude factor (None before the first action).

    Examples:
        >>> import envs
        >>> from envs.recording import PlayMotion
        >>> env = envs.PourEnv(image_size=16, num_beads=3)
        >>> motion = PlayMotion(env, "random", seed=0)
        >>> obs, info = env.reset(seed=0)
        >>> action = motion(obs)
        >>> action.shape, action.dtype.name, bool(abs(action).max() <= 1)
        ((6,), 'float32', True)
        >>> env.close()
    """

    def __init__(self, env, kind: str, seed: int = 0, expert_seed: int | None = None) -> None:
        base = getattr(env, "unwrapped", env)
        if not isinstance(base, PourEnv):
            raise TypeError(f"PlayMotion needs a PourEnv, got {type(base).__name__}")
        if kind not in PLAY_KINDS:
            raise ValueError(f"play kind must be one of {PLAY_KINDS}, got {kind!r}")
        self.env = base
        self.kind = kind
        # Its own stream: the perturbed expert's jitter generator is seeded with the seed itself.
        self._rng = np.random.default_rng([int(seed), PLAY_KINDS.index(kind), 0x9A7])
        self.expert = (
            ScriptedExpert(base, seed=seed if expert_seed is None else expert_seed)
            if kind == "perturbed"
            else None
        )
        self.scale: float | None = None
        self._episode = -1
        self._first_step = 0
        self._path = np.zeros((1, 6))

    def _start_episode(self, q_now: np.ndarray) -> None:
        env, rng = self.env, self._rng
        self._episode = env.episode_index
        self._first_step = env.step_count
        steps = max(env.max_episode_steps - env.step_count, 1)
        if self.kind == "random":
            self.scale = float(rng.uniform(*RANDOM_SCALE))
            low = env.observation_space["joint_pos"].low + 0.2 + JOINT_MARGIN
            high = env.observation_space["joint_pos"].high - 0.2 - JOINT_MARGIN
            span = RANDOM_SPAN * self.scale
            self._path = _smooth_path(
                rng, steps, q_now,
                lambda: np.clip(HOME_JOINTS + rng.uniform(-1.0, 1.0, 6) * span, low, high),
            )
        else:
            self.scale = float(rng.uniform(*PERTURB_SCALE))
            span = PERTURB_SPAN * self.scale
            self._path = _smooth_path(
                rng, steps, np.zeros(6), lambda: rng.uniform(-1.0, 1.0, 6) * span
            )

    def __call__(self, obs) -> np.ndarray:
        env = self.env
        q_now = np.asarray(obs["joint_pos"], dtype=float)
        if self._episode != env.episode_index:
            self._start_episode(q_now)
        t = min(env.step_count - self._first_step + 1, len(self._path) - 1)
        if self.expert is None:
            velocity = (self._path[t] - q_now) * env.control_hz
            return np.clip(velocity / MAX_JOINT_VELOCITY, -1.0, 1.0).astype(np.float32)
        # The expert drives q(t) to q_desired(t + 1): shown q(t) - offset(t + 1), it drives q(t)
        # to q_desired(t + 1) + offset(t + 1), so the arm follows the expert's plan, offset.
        shown = dict(obs)
        shown["joint_pos"] = (q_now - self._path[t]).astype(np.float32)
        return self.expert(shown)


def play_rollout(
    seed: int,
    cameras: Sequence[str],
    kind: str,
    image_size: int = 64,
    num_beads: int = 30,
    max_episode_steps: int = 100,
    motion_seed: int | None = None,
) -> Rollout:
    """Roll out one play episode (``PlayMotion``) without writing it; ``record_play_demo`` writes
    one. Same arguments (and checks) as ``record_play_demo``; ``Rollout.meta`` is its meta.json."""
    if kind not in PLAY_KINDS:
        raise ValueError(f"play kind must be one of {PLAY_KINDS}, got {kind!r}")
    cameras = _check_cameras(cameras, "play data")
    if len(set(cameras)) != len(cameras):
        raise ValueError(f"play data: cameras must be distinct, got {cameras}")
    motion_seed = seed if motion_seed is None else motion_seed
    rollout, motion = _rollout(
        seed,
        cameras,
        lambda env: PlayMotion(env, kind, seed=motion_seed),
        image_size,
        num_beads,
        max_episode_steps,
    )
    spilled = float(rollout.info["task_state"][6])
    rollout.meta = {
        "seed": int(seed),
        "motion_seed": int(motion_seed),
        "expert_seed": int(motion_seed) if kind == "perturbed" else None,
        "cameras": list(cameras),
        "camera_specs": camera_specs(cameras),
        "rendering": rendering(),
        "failure": None,
        "play": True,
        "play_kind": kind,
        "play_scale": float(motion.scale),
        "beads_spilled": spilled,
        **_outcome(rollout, num_beads),
    }
    return rollout


def record_play_demo(
    directory: str | os.PathLike,
    seed: int,
    cameras: Sequence[str],
    kind: str = "random",
    image_size: int = 64,
    num_beads: int = 30,
    max_episode_steps: int = 100,
    motion_seed: int | None = None,
    fps: float | None = None,
) -> dict[str, Any]:
    """Record one play demo (random or perturbed-expert arm motion, see the module docstring) and
    write it with ``atnet_rl.data.write_demo``, in the format of ``record_demo``'s demos.

    Args:
        directory: the demo directory to write (replaced if it already holds a demo).
        seed: the env's reset seed.
        cameras: one camera name per view, all distinct, each one the pour env has (checked before
            anything is built or written); a dataset uses ``["first_person", <a seen camera>]``.
        kind: ``"random"`` or ``"perturbed"`` (``PLAY_KINDS``).
        image_size: side of the square frames.
        num_beads: beads in the source cup.
        max_episode_steps: steps recorded (frames = steps + 1).
        motion_seed: seeds the motion (and the perturbed expert's jitter); defaults to ``seed``.
        fps: video frame rate; defaults to the env's control rate.

    Returns:
        The meta dict written to meta.json (before write_demo's own keys): ``play`` (True),
        ``play_kind``, ``play_scale``, ``seed``, ``motion_seed``, ``expert_seed`` (None for random),
        cameras, camera specs, ``failure`` (None), beads_in_target, beads_spilled, success,
        target_toppled, steps, num_beads.
    """
    from atnet_rl.data import write_demo

    rollout = play_rollout(
        seed, cameras, kind, image_size=image_size, num_beads=num_beads,
        max_episode_steps=max_episode_steps, motion_seed=motion_seed,
    )
    write_demo(
        directory, rollout.frames, rollout.labels, rollout.meta,
        fps=float(fps if fps is not None else rollout.fps),
    )
    return rollout.meta


# -- replayed episodes ---------------------------------------------------------------------------

REPLAY_KIND = "agent"


def replay_rollout(
    seed: int,
    actions: np.ndarray,
    cameras: Sequence[str],
    layout_seed: int | None = None,
    image_size: int = 64,
    num_beads: int = 30,
) -> Rollout:
    """Replay recorded actions (an RL agent's episode) from ``reset(seed)``, seen by ``cameras``.

    The pour world is deterministic: the same reset seed, layout seed and actions give the same
    trajectory whatever the cameras render, so an episode collected through the agent's one policy
    camera can be seen again from the views of a multi-view demo. ``Rollout.meta`` marks it as a
    play demo of kind ``REPLAY_KIND`` (``"agent"``), readable like any other train demo.

    Args:
        seed: the episode's reset seed.
        actions: float [T, 6] in [-1, 1], one per step; the rollout has T steps (T + 1 frames).
        cameras: distinct camera names, each one the pour env has.
        layout_seed: the scene (``PourEnv.reset``'s ``layout_seed`` option); None: the seed's own.
        image_size: side of the square frames.
        num_beads: beads in the source cup.
    """
    actions = np.asarray(actions, dtype=np.float32)
    if actions.ndim != 2 or actions.shape[0] == 0 or actions.shape[1] != len(HOME_JOINTS):
        raise ValueError(f"actions must be [T >= 1, {len(HOME_JOINTS)}], got {actions.shape}")
    cameras = _check_cameras(cameras, "replayed episode")
    if len(set(cameras)) != len(cameras):
        raise ValueError(f"replayed episode: cameras must be distinct, got {cameras}")
    steps = iter(actions)
    rollout, _ = _rollout(
        seed, cameras, lambda env: lambda obs: next(steps), image_size, num_beads, len(actions),
        layout_seed=layout_seed,
    )
    rollout.meta = {
        "seed": int(seed),
        "layout_seed": None if layout_seed is None else int(layout_seed),
        "cameras": list(cameras),
        "camera_specs": camera_specs(cameras),
        "rendering": rendering(),
        "failure": None,
        "play": True,
        "play_kind": REPLAY_KIND,
        "beads_spilled": float(rollout.info["task_state"][6]),
        **_outcome(rollout, num_beads),
    }
    return rollout


# -- datasets ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DemoJob:
    """One demo of a dataset: where it goes and how it is recorded (``play``: a play kind, or None
    for a scripted pour)."""

    split: str
    name: str
    seed: int
    cameras: tuple[str, ...]
    failure: str | None
    play: str | None = None


def demo_cameras(cameras: Sequence[str], index: int, count: int) -> tuple[str, ...]:
    """The first-person camera and ``count`` of ``cameras`` for demo ``index``: the first one
    round-robin (``cameras[index % len(cameras)]``), the others drawn without repeats from the
    rest by a generator seeded with ``index``, so that over a dataset cameras of all yaws and
    distances meet as anchor and positive (with a fixed stride, cameras of different residues
    would never meet).

    Examples:
        >>> demo_cameras(["a", "b", "c", "d"], 1, 1)
        ('first_person', 'b')
        >>> len(set(demo_cameras(["a", "b", "c", "d"], 3, 3)))
        4
    """
    count = min(count, len(cameras))
    first = index % len(cameras)
    rest = [c for k, c in enumerate(cameras) if k != first]
    drawn = np.random.default_rng(index).choice(len(rest), count - 1, replace=False)
    return (FIRST_PERSON[0], cameras[first], *(rest[k] for k in drawn))


def dataset_jobs(preset: str | DatasetPreset = "default", seed: int = 0) -> list[DemoJob]:
    """Every demo of a dataset in its fixed order (which fixes each demo's seed)."""
    if isinstance(preset, str):
        if preset not in DATASET_PRESETS:
            raise ValueError(
                f"unknown preset {preset!r}; expected one of {sorted(DATASET_PRESETS)}"
            )
        preset = DATASET_PRESETS[preset]
    views = preset.third_person_views
    plan: list[tuple[str, str, tuple[str, ...], str | None]] = []
    for i in range(preset.train):
        plan.append(("train", f"pour_{i:04d}", demo_cameras(SEEN_CAMERAS, i, views), None))
    for i in range(preset.train_failed):
        kind = FAILURE_KINDS[i % len(FAILURE_KINDS)]
        cameras = demo_cameras(SEEN_CAMERAS, i + preset.train, views)
        plan.append(("train", f"failed_{kind}_{i:04d}", cameras, kind))
    for split, count, seen_by in (
        ("val", preset.val, SEEN_CAMERAS),
        ("test", preset.test, SEEN_CAMERAS),
        ("test_unseen", preset.test_unseen, UNSEEN_CAMERAS),
    ):
        for i in range(count):
            plan.append((split, f"pour_{i:04d}", demo_cameras(seen_by, i, views), None))
    if len(plan) > PLAY_SEED_OFFSET:
        raise ValueError(
            f"a dataset holds at most {PLAY_SEED_OFFSET} demos besides play demos, got {len(plan)}"
        )
    jobs = [
        DemoJob(split, name, seed * DATASET_SEED_STRIDE + k, cameras, failure)
        for k, (split, name, cameras, failure) in enumerate(plan)
    ]
    # Play demos: their own seed range, so they never move or reuse another demo's seed.
    for i in range(preset.train_play):
        kind = PLAY_KINDS[i % len(PLAY_KINDS)]
        cameras = demo_cameras(SEEN_CAMERAS, i + preset.train + preset.train_failed, views)
        jobs.append(DemoJob(
            "train", f"play_{kind}_{i:04d}", seed * DATASET_SEED_STRIDE + PLAY_SEED_OFFSET + i,
            cameras, None, kind,
        ))
    return jobs


def _run_job(args: tuple[DemoJob, str, int, int, int]) -> tuple[str, dict[str, Any]]:
    job, root, image_size, num_beads, max_episode_steps = args
    path = Path(root) / job.split / job.name
    common = dict(image_size=image_size, num_beads=num_beads, max_episode_steps=max_episode_steps)
    if job.play is not None:
        meta = record_play_demo(path, job.seed, job.cameras, kind=job.play, **common)
    else:
        meta = record_demo(path, job.seed, job.cameras, failure=job.failure, **common)
    return f"{job.split}/{job.name}", meta


def _recorded(path: Path, job: DemoJob) -> bool:
    """Whether ``job``'s demo is complete at ``path`` and was seen by today's cameras in today's
    rendering (a demo of an earlier camera framing or bead drawing is recorded again)."""
    from atnet_rl.data import demo_exists

    if not demo_exists(path):
        return False
    meta = json.loads((path / "meta.json").read_text())
    return meta.get("camera_specs") == camera_specs(job.cameras) and same_rendering(meta)


def drawn_as(record: dict[str, Any]) -> dict[str, Any]:
    """How a demo's meta.json or a checkpoint says it was drawn (``record["rendering"]``; absent
    or None: made before the drawing was kept, so ``envs.scene.EARLIER_RENDERING``)."""
    return record.get("rendering") or EARLIER_RENDERING


def same_rendering(record: dict[str, Any]) -> bool:
    """Whether ``record`` (see :func:`drawn_as`) was drawn as the scene is drawn today."""
    return drawn_as(record) == rendering()


def make_dataset(
    root: str | os.PathLike,
    preset: str | DatasetPreset = "default",
    seed: int = 0,
    image_size: int = 64,
    workers: int = 2,
    num_beads: int = 30,
    max_episode_steps: int = 100,
    progress: bool = True,
) -> Path:
    """Record a whole dataset under ``root/<split>/<name>/``; demos already there are skipped
    (unless recorded with other camera specs: those are recorded again).

    Each demo is written to a temporary name and renamed when complete (``write_demo``), so a killed
    run leaves no half-written demo and a rerun finishes the rest.

    Args:
        root: dataset directory.
        preset: a key of ``DATASET_PRESETS`` ("default" or "paper") or a ``DatasetPreset``.
        seed: dataset seed (see the module docstring).
        image_size: side of the square frames.
        workers: processes recording in parallel (1 = in this process).
        num_beads: beads per pour.
        max_episode_steps: steps per demo.
        progress: show a tqdm bar.

    Returns:
        ``root`` as a Path.
    """
    root = Path(root)
    jobs = [j for j in dataset_jobs(preset, seed) if not _recorded(root / j.split / j.name, j)]
    args = [(j, str(root), image_size, num_beads, max_episode_steps) for j in jobs]
    bar = tqdm(total=len(args), desc=f"demos -> {root}", disable=not progress, unit="demo")
    try:
        if workers <= 1 or len(args) <= 1:
            for a in args:
                _run_job(a)
                bar.update()
        else:
            # spawn: a fresh interpreter per worker, no pybullet or torch state inherited by fork.
            with multiprocessing.get_context("spawn").Pool(workers) as pool:
                for _ in pool.imap_unordered(_run_job, args):
                    bar.update()
    finally:
        bar.close()
    return root


def record_dataset_if_missing(
    root: str | os.PathLike, preset: str | None, seed: int = 0, image_size: int = 64
) -> Path:
    """Record the pour dataset at ``root`` unless that folder exists (a user's own videos there are
    never touched); ``preset=None`` never records. Returns ``root`` as a Path."""
    root = Path(root)
    if preset is not None and not root.exists():
        print(f"{root} does not exist: recording the '{preset}' pour dataset there")
        make_dataset(root, preset=preset, seed=seed, image_size=image_size)
    return root
