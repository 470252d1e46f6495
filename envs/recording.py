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
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from envs.cameras import FIRST_PERSON, SEEN_CAMERAS, UNSEEN_CAMERAS, camera_spec
from envs.expert import FAILURE_KINDS, ScriptedExpert
from envs.pour_env import PourEnv

SUCCESS_FRACTION = 0.9


@dataclass(frozen=True)
class DatasetPreset:
    """Demo counts per split; failed pours go to train on top of ``train``."""

    train: int
    train_failed: int
    val: int
    test: int
    test_unseen: int


DATASET_PRESETS: dict[str, DatasetPreset] = {
    # A few minutes on two CPU cores; val covers every seen camera once.
    "default": DatasetPreset(
        train=28, train_failed=8, val=len(SEEN_CAMERAS), test=4, test_unseen=len(UNSEEN_CAMERAS)
    ),
    # The paper's sizes (Section III-A): 212 expert pours (175 / 12 / 25) + 75 failed in train.
    "paper": DatasetPreset(train=175, train_failed=75, val=12, test=25, test_unseen=25),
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
    env = PourEnv(
        image_size=image_size,
        policy_camera=cameras[-1],
        num_beads=num_beads,
        max_episode_steps=max_episode_steps,
        terminate_on_failure=False,
    )
    try:
        expert = ScriptedExpert(
            env, failure=failure, seed=seed if expert_seed is None else expert_seed
        )
        obs, info = env.reset(seed=seed)
        frames: list[list[np.ndarray]] = [[] for _ in cameras]
        labels: list[dict[str, int]] = []
        toppled = False

        def capture(obs: dict[str, np.ndarray], info: dict[str, Any]) -> None:
            for k, name in enumerate(cameras):
                last = k == len(cameras) - 1
                frames[k].append(obs["pixels"] if last else env.render_camera(name))
            labels.append(dict(info["labels"]))

        capture(obs, info)
        truncated = False
        while not truncated:
            obs, _, _, truncated, info = env.step(expert(obs))
            toppled = toppled or info["target_toppled"]
            capture(obs, info)
    finally:
        env.close()
    meta = {
        "seed": int(seed),
        "expert_seed": int(seed if expert_seed is None else expert_seed),
        "cameras": list(cameras),
        "camera_specs": {
            name: {
                "eye": list(camera_spec(name).eye),
                "target": list(camera_spec(name).target),
                "fov_deg": camera_spec(name).fov_deg,
                "yaw_deg": camera_spec(name).yaw_deg,
                "distance": camera_spec(name).distance,
            }
            for name in cameras
        },
        "failure": failure,
        "beads_in_target": float(info["beads_in_target"]),
        "success": bool(info["beads_in_target"] >= SUCCESS_FRACTION and not toppled),
        "target_toppled": bool(toppled),
        "steps": int(env.step_count),
        "num_beads": int(num_beads),
    }
    write_demo(
        directory,
        [np.stack(view) for view in frames],
        labels,
        meta,
        fps=float(fps if fps is not None else env.control_hz),
    )
    return meta


@dataclass(frozen=True)
class DemoJob:
    """One demo of a dataset: where it goes and how it is recorded."""

    split: str
    name: str
    seed: int
    cameras: tuple[str, ...]
    failure: str | None


def dataset_jobs(preset: str | DatasetPreset = "default", seed: int = 0) -> list[DemoJob]:
    """Every demo of a dataset in its fixed order (which fixes each demo's seed)."""
    if isinstance(preset, str):
        if preset not in DATASET_PRESETS:
            raise ValueError(
                f"unknown preset {preset!r}; expected one of {sorted(DATASET_PRESETS)}"
            )
        preset = DATASET_PRESETS[preset]
    plan: list[tuple[str, str, str, str | None]] = []
    for i in range(preset.train):
        plan.append(("train", f"pour_{i:04d}", SEEN_CAMERAS[i % len(SEEN_CAMERAS)], None))
    for i in range(preset.train_failed):
        kind = FAILURE_KINDS[i % len(FAILURE_KINDS)]
        camera = SEEN_CAMERAS[(i + preset.train) % len(SEEN_CAMERAS)]
        plan.append(("train", f"failed_{kind}_{i:04d}", camera, kind))
    for split, count, cameras in (
        ("val", preset.val, SEEN_CAMERAS),
        ("test", preset.test, SEEN_CAMERAS),
        ("test_unseen", preset.test_unseen, UNSEEN_CAMERAS),
    ):
        for i in range(count):
            plan.append((split, f"pour_{i:04d}", cameras[i % len(cameras)], None))
    return [
        DemoJob(split, name, seed * 1_000_003 + k, (FIRST_PERSON[0], camera), failure)
        for k, (split, name, camera, failure) in enumerate(plan)
    ]


def _run_job(args: tuple[DemoJob, str, int, int, int]) -> tuple[str, dict[str, Any]]:
    job, root, image_size, num_beads, max_episode_steps = args
    path = Path(root) / job.split / job.name
    meta = record_demo(
        path,
        job.seed,
        job.cameras,
        failure=job.failure,
        image_size=image_size,
        num_beads=num_beads,
        max_episode_steps=max_episode_steps,
    )
    return f"{job.split}/{job.name}", meta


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
    """Record a whole dataset under ``root/<split>/<name>/``; demos already there are skipped.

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
    from atnet_rl.data import demo_exists

    root = Path(root)
    jobs = [j for j in dataset_jobs(preset, seed) if not demo_exists(root / j.split / j.name)]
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
