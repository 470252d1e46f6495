"""Play data (issue 11): random and perturbed-expert arm motions recorded as demos of the dataset's
format, deterministic per seed, marked as play, read by MultiViewVideos, and added to a dataset's
train split with seeds no other demo uses."""

import dataclasses
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import envs
from atnet_rl.data import MultiViewVideos, TimeContrastiveSampler, demo_exists
from envs.dataset import DATASET_PRESETS, DatasetPreset, dataset_jobs
from envs.play import PLAY_KINDS, play_rollout, record_play_demo

ROOT = Path(__file__).resolve().parents[1]
CAMERAS = ["first_person", "third_person_4"]
TINY = dict(image_size=16, num_beads=4, max_episode_steps=10)


@pytest.mark.parametrize("kind", PLAY_KINDS)
def test_play_motion_is_deterministic_per_seed(kind):
    a = play_rollout(5, CAMERAS, kind, **TINY)
    b = play_rollout(5, CAMERAS, kind, **TINY)
    c = play_rollout(6, CAMERAS, kind, **TINY)
    assert a.meta == b.meta and a.meta["play"] is True and a.meta["play_kind"] == kind
    np.testing.assert_array_equal(a.joints, b.joints)
    np.testing.assert_array_equal(a.actions, b.actions)
    for fa, fb in zip(a.frames, b.frames, strict=True):
        np.testing.assert_array_equal(fa, fb)
    assert np.abs(a.joints - c.joints).max() > 1e-3
    assert any(not np.array_equal(fa, fc) for fa, fc in zip(a.frames, c.frames, strict=True))
    assert a.joints.shape == (11, 6) and a.actions.shape == (10, 6)
    assert [f.shape for f in a.frames] == [(11, 16, 16, 3)] * 2
    # Within the action bounds, and the arm really moves.
    assert np.abs(a.actions).max() <= 1.0 and np.abs(a.joints[-1] - a.joints[0]).max() > 0.02


def test_perturbed_expert_is_not_the_expert():
    """Same env seed and expert jitter: the smooth offset takes the arm off the expert's path."""
    from envs.recording import run_episode

    expert, _ = run_episode(
        5, CAMERAS, lambda env: envs.ScriptedExpert(env, seed=5), TINY["image_size"],
        TINY["num_beads"], TINY["max_episode_steps"],
    )
    perturbed = play_rollout(5, CAMERAS, "perturbed", **TINY)
    np.testing.assert_array_equal(expert.joints[0], perturbed.joints[0])
    assert np.abs(expert.joints[-1] - perturbed.joints[-1]).max() > 0.02


def test_play_demos_are_marked_and_read_like_other_demos(tmp_path):
    envs.record_demo(tmp_path / "train" / "pour_0000", 1, CAMERAS, **TINY)
    metas = {
        kind: record_play_demo(tmp_path / "train" / f"play_{kind}", 3, CAMERAS, kind=kind, **TINY)
        for kind in PLAY_KINDS
    }
    record_play_demo(tmp_path / "again" / "play_random", 3, CAMERAS, kind="random", **TINY)
    ds = MultiViewVideos(tmp_path, split="train", image_size=16)
    assert ds.names == ["play_perturbed", "play_random", "pour_0000"]
    for i in range(len(ds)):
        views = ds.views(i)
        assert ds.num_views(i) == 2 and [v.shape for v in views] == [(11, 16, 16, 3)] * 2
        assert set(ds.labels(i)) == set(envs.LABEL_NAMES)
    for i, kind in enumerate(("perturbed", "random")):
        meta = ds.meta(i)
        assert meta["play"] is True and meta["play_kind"] == kind and meta["seed"] == 3
        assert meta["cameras"] == CAMERAS and meta["failure"] is None
        assert meta["expert_seed"] == (3 if kind == "perturbed" else None)
        assert 0.0 <= meta["beads_in_target"] <= 1.0 and 0.0 <= meta["beads_spilled"] <= 1.0
        assert {k: meta[k] for k in metas[kind]} == metas[kind]
    assert "play" not in ds.meta(2)
    # The same seed writes the same frames.
    again = MultiViewVideos(tmp_path, split="again", image_size=16)
    for a, b in zip(again.views(0), ds.views(1), strict=True):
        assert (a == b).all()
    # The time-contrastive sampler takes them like any other train demo.
    batch = TimeContrastiveSampler(ds, 3, 4, augment=False, seed=0).batch(0)
    assert batch["anchor"].shape == (12, 3, 16, 16) and set(batch["sequence"].tolist()) == {0, 1, 2}


def test_play_data_with_cameras_the_env_lacks_is_rejected_before_recording(tmp_path):
    with pytest.raises(KeyError, match="play data: unknown camera 'side'.*first_person"):
        record_play_demo(tmp_path / "d", 0, ["first_person", "side"], kind="random")
    with pytest.raises(ValueError, match="play kind must be one of"):
        record_play_demo(tmp_path / "d", 0, CAMERAS, kind="wild")
    with pytest.raises(ValueError, match="distinct"):
        record_play_demo(tmp_path / "d", 0, ["first_person", "first_person"])
    with pytest.raises(ValueError, match="at least one camera"):
        record_play_demo(tmp_path / "d", 0, [])
    assert not (tmp_path / "d").exists()


def test_make_dataset_adds_play_demos_to_train_with_unused_seeds(tmp_path):
    base = DatasetPreset(train=1, train_failed=0, val=1, test=0, test_unseen=0)
    kwargs = dict(image_size=16, max_episode_steps=6, num_beads=4, progress=False, workers=1)
    root = envs.make_dataset(tmp_path, preset=base, **kwargs)
    recorded = [root / j.split / j.name / "meta.json" for j in dataset_jobs(base)]
    stamps = [os.stat(p).st_mtime_ns for p in recorded]
    # Adding play demos to a recorded dataset records only them and moves no other demo's seed.
    preset = dataclasses.replace(base, train_play=2)
    envs.make_dataset(root, preset=preset, **kwargs)
    assert [os.stat(p).st_mtime_ns for p in recorded] == stamps
    jobs = dataset_jobs(preset)
    assert [j for j in jobs if j.play is None] == dataset_jobs(base)
    names = {p.name for p in (root / "train").iterdir()}
    assert names == {"pour_0000", "play_random_0000", "play_perturbed_0001"}
    ds = MultiViewVideos(root, split="train", image_size=16)
    metas = {ds.names[i]: ds.meta(i) for i in range(len(ds))}
    play = {n: m for n, m in metas.items() if m.get("play")}
    assert {m["play_kind"] for m in play.values()} == set(PLAY_KINDS)
    seeds = [m["seed"] for m in metas.values()]
    seeds += [MultiViewVideos(root, split="val", image_size=16).meta(0)["seed"]]
    assert len(set(seeds)) == len(seeds) == 4
    assert all(m["cameras"][0] == "first_person" for m in play.values())
    assert all(m["cameras"][1] in envs.SEEN_CAMERAS for m in play.values())
    assert all(ds.num_views(i) == 2 and ds.length(i) == 7 for i in range(len(ds)))
    assert all(demo_exists(root / "train" / n) for n in play)


@settings(max_examples=60, deadline=None)
@given(
    counts=st.tuples(*[st.integers(0, 30)] * 5),
    train_play=st.integers(0, 40),
    seed=st.integers(0, 1000),
)
def test_play_jobs_are_train_seen_half_each_and_never_reuse_a_seed(counts, train_play, seed):
    assume(train_play > 0)
    base = DatasetPreset(*counts)
    jobs = dataset_jobs(dataclasses.replace(base, train_play=train_play), seed=seed)
    play = [j for j in jobs if j.play is not None]
    assert [j for j in jobs if j.play is None] == dataset_jobs(base, seed=seed)
    assert len(play) == train_play and all(j.split == "train" for j in play)
    kinds = [j.play for j in play]
    assert abs(kinds.count("random") - kinds.count("perturbed")) <= 1
    assert all(j.cameras[0] == "first_person" and j.cameras[1] in envs.SEEN_CAMERAS for j in play)
    assert len({j.seed for j in jobs}) == len(jobs) and len({j.name for j in play}) == len(play)
    # Nor a seed of the neighbouring dataset seeds' demos.
    for other in [s for s in (seed - 1, seed + 1) if s >= 0]:
        assert not {j.seed for j in play} & {j.seed for j in dataset_jobs(base, seed=other)}


def test_bad_counts_are_rejected():
    with pytest.raises(ValueError, match="train_play must be an integer >= 0"):
        DatasetPreset(train=1, train_failed=0, val=1, test=0, test_unseen=0, train_play=-1)
    with pytest.raises(ValueError, match="train must be an integer >= 0"):
        DatasetPreset(train=1.5, train_failed=0, val=1, test=0, test_unseen=0)
    assert DATASET_PRESETS["default"].train_play == 0 == DATASET_PRESETS["paper"].train_play


def test_make_demos_takes_the_play_count():
    sys.path.insert(0, str(ROOT / "recipes"))
    try:
        import make_demos
    finally:
        sys.path.remove(str(ROOT / "recipes"))
    kwargs = make_demos.parse(["train_play=6", "seed=2"])
    assert kwargs["preset"] == dataclasses.replace(DATASET_PRESETS["default"], train_play=6)
    assert kwargs["seed"] == 2
    paper = make_demos.parse(["preset=paper", "train_play=4", "val=3"])["preset"]
    assert paper == dataclasses.replace(DATASET_PRESETS["paper"], train_play=4, val=3)
    assert make_demos.parse(["preset=paper"])["preset"] == "paper"
    with pytest.raises(SystemExit, match="train_play must be an integer >= 0"):
        make_demos.parse(["train_play=-2"])
    with pytest.raises(SystemExit, match="train_play must be an integer"):
        make_demos.parse(["train_play=many"])
    with pytest.raises(SystemExit, match="unknown preset 'huge'"):
        make_demos.parse(["preset=huge", "train_play=1"])
    with pytest.raises(SystemExit, match="bad argument 'play=1'"):
        make_demos.parse(["play=1"])


def test_ddpg_recipe_counts_build_a_preset_with_its_play_demos():
    cfg = yaml.safe_load((ROOT / "recipes" / "configs" / "ddpg_pour.yaml").read_text())
    counts = cfg["demos"]["counts"]
    assert counts["train_play"] == 24
    assert DatasetPreset(**{k: int(v) for k, v in counts.items()}).train_play == 24
