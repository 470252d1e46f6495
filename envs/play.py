"""Play demos: other arm motions than the scripted pours, recorded as multi-view demos.

Play data (``record_play_demo``, ``envs.dataset.DatasetPreset.train_play``): the embedding
learns from expert and scripted failed pours only, so the poses an RL agent visits lie off its
training distribution, and an agent finds poses that the embedding maps next to the expert's
frames. Play demos are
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
kinds do not hold the key). In ``envs.dataset.make_dataset`` play demo i of ``train_play`` goes to
``train/play_<kind>_<i>`` with env seed ``seed * 1_000_003 + PLAY_SEED_OFFSET + i``, a range no
other demo's seed reaches, so adding play demos to a dataset already recorded changes none of
its demos and reuses none of their seeds.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from envs.expert import ScriptedExpert, _min_jerk
from envs.pour_env import HOME_JOINTS, MAX_JOINT_VELOCITY, PourEnv
from envs.recording import (
    Rollout,
    camera_specs,
    check_camera_names,
    episode_outcome,
    run_episode,
)
from envs.scene import rendering

PLAY_KINDS = ("random", "perturbed")
RANDOM_SPAN = np.array([1.2, 0.7, 0.7, 1.0, 0.8, 2.5])  # rad around HOME_JOINTS, per joint
RANDOM_SCALE = (0.35, 1.0)
PERTURB_SPAN = np.array([0.4, 0.3, 0.3, 0.4, 0.4, 1.2])  # rad of offset, per joint
PERTURB_SCALE = (0.3, 1.0)
SEGMENT_STEPS = (8, 25)
HOLD_PROBABILITY = 0.25
JOINT_MARGIN = 0.05  # rad kept from the URDF limits by random waypoints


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
        >>> from envs.play import PlayMotion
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
    cameras = check_camera_names(cameras, "play data")
    if len(set(cameras)) != len(cameras):
        raise ValueError(f"play data: cameras must be distinct, got {cameras}")
    motion_seed = seed if motion_seed is None else motion_seed
    rollout, motion = run_episode(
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
        **episode_outcome(rollout, num_beads),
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
