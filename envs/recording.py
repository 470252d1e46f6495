"""One episode recorded as a multi-view demo (``atnet_rl.data`` format): a scripted pour, or
recorded actions replayed.

A demo has two views, like the paper's simulated dataset: ``view0`` = the fixed first-person camera,
``view1`` = one third-person camera (seen set for train/val/test, unseen set for test_unseen). Frame
t is the world after t steps (frame 0 right after reset), so a demo of ``max_episode_steps`` steps
has ``max_episode_steps + 1`` frames, each with its labels (``envs.labels``). Demos are recorded
with ``terminate_on_failure=False``: a toppled target stays in the video until the end.

Replayed episodes (``replay_rollout``): recorded actions from a reset seed (and layout seed) give
the same trajectory again, seen by any cameras; ``atnet_rl.agents.agent_demos`` makes demos of an
RL run's own episodes this way (``"play_kind": "agent"``).

Play demos: :mod:`envs.play`; whole datasets: :mod:`envs.dataset`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from envs.cameras import CAMERAS, camera_spec
from envs.expert import ScriptedExpert
from envs.pour_env import HOME_JOINTS, PourEnv
from envs.scene import EARLIER_RENDERING, rendering

SUCCESS_FRACTION = 0.9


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


def check_camera_names(cameras: Sequence[str], what: str) -> list[str]:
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


def run_episode(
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


def episode_outcome(rollout: Rollout, num_beads: int) -> dict[str, Any]:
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
    rollout, _ = run_episode(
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
        **episode_outcome(rollout, num_beads),
    }
    write_demo(
        directory, rollout.frames, rollout.labels, meta,
        fps=float(fps if fps is not None else rollout.fps),
    )
    return meta


def drawn_as(record: dict[str, Any]) -> dict[str, Any]:
    """How a demo's meta.json or a checkpoint says it was drawn (``record["rendering"]``; absent
    or None: made before the drawing was kept, so ``envs.scene.EARLIER_RENDERING``)."""
    return record.get("rendering") or EARLIER_RENDERING


def same_rendering(record: dict[str, Any]) -> bool:
    """Whether ``record`` (see :func:`drawn_as`) was drawn as the scene is drawn today."""
    return drawn_as(record) == rendering()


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
    cameras = check_camera_names(cameras, "replayed episode")
    if len(set(cameras)) != len(cameras):
        raise ValueError(f"replayed episode: cameras must be distinct, got {cameras}")
    steps = iter(actions)
    rollout, _ = run_episode(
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
        **episode_outcome(rollout, num_beads),
    }
    return rollout
