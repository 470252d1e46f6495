"""The one expert video the agent imitates: reading (with checks), recording, its joint trajectory.

An expert video is either a plain video file (``.mp4``, ``.mov``, ... anything OpenCV reads;
a user's own demonstration) or a demo directory of :mod:`atnet_rl.data` whose ``view0.mp4`` is
the policy camera. A demo this module records also keeps the expert's joint trajectory in
``meta.json`` (``"joint_pos"``: ``[T, 6]``, the reset state then the state after each action), so
the evaluation can measure how close the agent's joints come to the expert's.

Frame convention (the reward's, :class:`atnet_rl.transforms.ExpertAlignmentReward`): frame 0 is
the reset frame, frame ``k`` the one after the ``k``-th action, so an episode of ``N`` steps
needs ``N + 1`` frames. A shorter video is accepted with a warning: the reward then compares
every later step with its last frame.

Examples:
    >>> import numpy as np, tempfile, os
    >>> from atnet_rl.data import write_demo
    >>> root = tempfile.mkdtemp()
    >>> _ = write_demo(os.path.join(root, "expert"), [np.zeros((4, 32, 32, 3), np.uint8)],
    ...                [{"contact": 0}] * 4, {"joint_pos": np.zeros((4, 6)).tolist()})
    >>> expert = load_expert_video(os.path.join(root, "expert"), episode_steps=3)
    >>> expert.frames.shape, expert.joint_pos.shape
    ((4, 32, 32, 3), (4, 6))
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from atnet_rl.config import InputError
from atnet_rl.data import demo_exists, read_video, write_demo
from atnet_rl.data.video_decode import CropMode, VideoTiming, decode_video

EXPERT_VIEW_FILE = "view0.mp4"


class ExpertVideoError(InputError):
    """The expert video is missing, unreadable or unusable; the message names the file."""


class ShortExpertVideoWarning(UserWarning):
    """The expert video has fewer frames than an episode needs; its last frame is reused."""


@dataclass
class ExpertVideo:
    """Frames ``uint8 [T, H, W, 3]`` (RGB) of the expert video, its joints if known, its source.

    ``timing`` says which source frames were kept (resampling to the env's rate) and ``report``
    says it in one line, with the span of the video that one episode uses.
    """

    frames: np.ndarray
    joint_pos: np.ndarray | None
    source: Path
    timing: VideoTiming | None = None
    report: str = ""


def read_video_frames(path: str | os.PathLike) -> np.ndarray:
    """All frames of a video file as ``uint8 [T, H, W, 3]`` RGB.

    Raises:
        ExpertVideoError: the file does not exist, OpenCV cannot open it, or it has no frames.
    """
    try:
        return read_video(path)
    except (FileNotFoundError, ValueError) as err:
        raise ExpertVideoError(f"expert video: {err}") from err


def load_expert_video(
    path: str | os.PathLike,
    episode_steps: int,
    image_size: int | None = None,
    *,
    fps: float | None = None,
    control_hz: float | None = None,
    crop: CropMode = "center",
    side_pad: int = 200,
) -> ExpertVideo:
    """Reads, checks and resamples the expert video for episodes of ``episode_steps`` steps.

    Frames are decoded one at a time and squared and resized as they are read, exactly as the
    dataset reader does (:func:`atnet_rl.data.video_decode.decode_video`), so the embedding sees
    the expert the way it saw its training videos, and memory holds only the output frames. The
    video is resampled in time to the env's control rate: frame ``k`` is the one nearest to
    ``k / control_hz`` seconds, so the expert moves at the speed it was filmed at whatever the
    camera's frame rate; a demo's ``joint_pos`` is resampled with it.

    Args:
        path: a video file, or a demo directory (its ``view0.mp4`` and ``meta.json``).
        episode_steps: the env's episode length in steps; ``episode_steps + 1`` frames are
            needed (reset frame + one per step).
        image_size: side of the square frames; ``None`` keeps the frames' own size and shape
            (full-size frames: only for small videos).
        fps: the video's frame rate, overriding the container's (needed when it reports none).
        control_hz: the env's actions per second; ``None``: the pour world's default rate
            (``envs.PourEnv``, 20 Hz), at which the recorded expert demos are written.
        crop: how non-square frames become square (``"center"``, the reader's default,
            ``"pad"`` or ``"stretch"``); used with ``image_size``.
        side_pad: the black side padding of ``crop="center"``.

    Raises:
        ExpertVideoError: see :func:`read_video_frames`; a demo directory that is incomplete;
            a ``joint_pos`` in ``meta.json`` whose length differs from the video's; frames
            smaller than the crop; ``fps`` not positive; no ``fps`` and a container that
            reports none. Each message names the file.

    Warns:
        ShortExpertVideoWarning: fewer than ``episode_steps + 1`` frames after resampling.
    """
    path = Path(path)
    if control_hz is None:
        import envs  # the pour world's rate; imported here like record_expert_demo does

        control_hz = float(envs.PourEnv.metadata["render_fps"])
    joint_pos = None
    video = path
    if path.is_dir():
        if not demo_exists(path):
            raise ExpertVideoError(
                f"expert demo directory {path} is incomplete (expected {EXPERT_VIEW_FILE}, "
                "labels.csv and meta.json written by atnet_rl.data.write_demo)"
            )
        video = path / EXPERT_VIEW_FILE
    try:
        frames, timing = decode_video(video, image_size, crop, side_pad, fps=fps,
                                      target_fps=control_hz, allow_upscale=False)
    except (FileNotFoundError, ValueError) as err:
        raise ExpertVideoError(f"expert video: {err}") from err
    if path.is_dir():
        meta = json.loads((path / "meta.json").read_text())
        if "joint_pos" in meta:
            joint_pos = np.asarray(meta["joint_pos"], dtype=np.float64)
            if len(joint_pos) != timing.source_frames:
                raise ExpertVideoError(
                    f"{path / 'meta.json'}: joint_pos has {len(joint_pos)} rows, the video "
                    f"{video} has {timing.source_frames} frames; they must match"
                )
            joint_pos = joint_pos[timing.source_indices]
    needed = episode_steps + 1
    if len(frames) < needed:
        warnings.warn(
            f"expert video {path} has {len(frames)} frames at {control_hz:g} Hz, an episode of "
            f"{episode_steps} steps needs {needed}; steps past frame {len(frames) - 1} are "
            "compared with its last frame",
            ShortExpertVideoWarning,
            stacklevel=2,
        )
    report = f"expert video {timing.describe(used=needed)} (episode of {episode_steps} steps)"
    return ExpertVideo(frames=frames, joint_pos=joint_pos, source=path, timing=timing,
                       report=report)


def demo_seed(path: str | os.PathLike) -> int | None:
    """The reset seed a demo directory's ``meta.json`` names (``"seed"``), which fixes its scene;
    None for a video file or a demo that names none."""
    meta = Path(path) / "meta.json"
    if not meta.is_file():
        return None
    try:
        seed = json.loads(meta.read_text()).get("seed")
    except (json.JSONDecodeError, AttributeError):
        raise ExpertVideoError(f"{meta} is not a JSON object") from None
    return None if seed is None else int(seed)


def expert_scene_seed(layout: str, video: str | os.PathLike | None, seed: int) -> int | None:
    """The seed of the scene every episode is built in (``env.layout=expert``): the recorded
    expert's ``seed``, or the seed a demo directory given as the expert ``video`` names
    (:func:`demo_seed`); None with ``layout="random"`` (a new scene each episode).

    Raises:
        ExpertVideoError: ``layout="expert"`` with a video whose scene is unknown.
    """
    if layout != "expert":
        return None
    if video is None:
        return seed
    scene = demo_seed(video)
    if scene is None:
        raise ExpertVideoError(
            f"env.layout=expert starts every episode in the scene of the expert video, and "
            f"{video} is not a demo directory whose meta.json names its reset seed (\"seed\"): "
            "set env.layout=random"
        )
    return scene


def write_expert_demo(
    directory: str | os.PathLike,
    frames: np.ndarray,
    joint_pos: np.ndarray,
    labels: list[dict[str, int]],
    meta: dict,
    fps: float = 20.0,
) -> Path:
    """Writes a recorded expert episode as a one-view demo with its joint trajectory in meta."""
    if len(joint_pos) != len(frames) or len(labels) != len(frames):
        raise ValueError(
            f"frames ({len(frames)}), joint_pos ({len(joint_pos)}) and labels ({len(labels)}) "
            "must have one entry per frame"
        )
    meta = {**meta, "joint_pos": np.asarray(joint_pos, dtype=np.float64).tolist()}
    return write_demo(directory, [np.asarray(frames, np.uint8)], labels, meta, fps=fps)


def record_expert_demo(
    directory: str | os.PathLike,
    seed: int,
    camera: str,
    image_size: int,
    num_beads: int,
    episode_steps: int,
    failure: str | None = None,
) -> Path:
    """Records one scripted-expert episode from ``camera`` as a one-view demo with its joints.

    The env is reset with ``seed`` (which fixes the scene layout) and stepped ``episode_steps``
    times with ``envs.ScriptedExpert`` (failures do not end the episode), giving
    ``episode_steps + 1`` frames and joint states. ``meta.json`` holds ``seed``, ``camera``,
    ``camera_specs`` and ``rendering`` (so that a later camera framing or bead drawing records it
    again), ``failure``,
    ``beads_in_target`` (at the end), ``joint_pos`` and ``task_state`` (the env's
    ``info["task_state"]`` per frame, for the ``state`` reward) with its ``task_state_version``.

    Args:
        directory: the demo directory to write (atomically, by :func:`atnet_rl.data.write_demo`).
        seed: reset seed; pick one the embedding's dataset does not use.
        camera: the camera to record, normally the agent's policy camera.
        image_size: frame size in px.
        num_beads: beads in the source cup.
        episode_steps: number of expert actions.
        failure: ``None`` for a successful pour, or an ``envs.ScriptedExpert`` failure mode.
    """
    import envs  # the pybullet world; only this function needs it
    from envs.recording import camera_specs
    from envs.scene import rendering

    env = envs.PourEnv(
        image_size=image_size,
        policy_camera=camera,
        num_beads=num_beads,
        max_episode_steps=episode_steps,
        terminate_on_failure=False,
    )
    try:
        expert = envs.ScriptedExpert(env, failure=failure, seed=seed)
        obs, info = env.reset(seed=seed)
        frames, joints, labels = [obs["pixels"]], [obs["joint_pos"]], [info["labels"]]
        task_state = [info["task_state"]]
        for _ in range(episode_steps):
            obs, _, _, _, info = env.step(expert(obs))
            frames.append(obs["pixels"])
            joints.append(obs["joint_pos"])
            labels.append(info["labels"])
            task_state.append(info["task_state"])
    finally:
        env.close()
    meta = {
        "seed": int(seed),
        "camera": camera,
        "camera_specs": camera_specs([camera]),
        "rendering": rendering(),
        "failure": failure,
        "beads_in_target": float(info["beads_in_target"]),
        "role": "expert video for ddpg_pour (not in any embedding dataset)",
        "task_state": np.stack(task_state).astype(np.float64).tolist(),
        "task_state_version": envs.TASK_STATE_VERSION,
    }
    return write_expert_demo(
        directory, np.stack(frames), np.stack(joints), labels, meta, fps=env.metadata["render_fps"]
    )
