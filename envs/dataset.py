"""Whole demo datasets: which demos, with which seeds and cameras, recorded in parallel.

Splits (``make_dataset``): ``train`` holds expert and failed pours, ``val`` at least one expert
pour per seen third-person camera, ``test`` expert pours from seen cameras, ``test_unseen`` expert
pours from the held-out cameras. Third-person cameras and failure kinds are assigned round-robin.
Every demo's env seed is ``seed * 1_000_003 + k`` with k its index in a fixed job order, and the
expert's jitter seed is the same number, so a dataset is a function of ``seed`` and the preset only,
whatever the number of workers.
"""

from __future__ import annotations

import json
import multiprocessing
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from tqdm import tqdm

from envs.cameras import (
    SEEN_CAMERAS,
    UNSEEN_CAMERAS,
    demo_cameras,
)
from envs.expert import FAILURE_KINDS
from envs.play import PLAY_KINDS, record_play_demo
from envs.recording import camera_specs, record_demo, same_rendering

DATASET_SEED_STRIDE = 1_000_003
PLAY_SEED_OFFSET = 500_000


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
