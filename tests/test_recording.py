"""Demo recording: the written demo reads back through MultiViewVideos; datasets (play demos
included) are resumable and independent of the worker count."""

import os

import pytest

import envs
from atnet_rl.data import MultiViewVideos, demo_exists
from envs.cameras import camera_spec
from envs.dataset import DatasetPreset, dataset_jobs
from envs.scene import rendering


def test_recorded_demo_reads_back(tmp_path):
    meta = envs.record_demo(
        tmp_path / "train" / "demo0",
        seed=4,
        cameras=[envs.FIRST_PERSON[0], "third_person_5"],
        image_size=32,
        max_episode_steps=12,
    )
    assert meta["seed"] == 4 and meta["cameras"] == ["first_person", "third_person_5"]
    assert meta["failure"] is None and meta["steps"] == 12
    ds = MultiViewVideos(tmp_path, split="train", image_size=32)
    assert ds.names == ["demo0"] and ds.num_views(0) == 2
    views = [ds.frames(0, k) for k in range(2)]
    assert [v.shape for v in views] == [(13, 32, 32, 3)] * 2
    labels = ds.labels(0)
    assert set(labels) == set(envs.LABEL_NAMES)
    assert all(v.shape == (13,) for v in labels.values())
    assert (
        ds.meta(0)["camera_specs"]["third_person_5"]["yaw_deg"]
        == envs.camera_spec("third_person_5").yaw_deg
    )
    # The two views are different cameras, not one image twice.
    assert (views[0].float() - views[1].float()).abs().mean().item() > 10


def test_unknown_camera_is_rejected_before_recording(tmp_path):
    with pytest.raises(KeyError, match="unknown camera"):
        envs.record_demo(tmp_path / "d", seed=0, cameras=["first_person", "side"])
    assert not (tmp_path / "d").exists()


def test_dataset_jobs_cover_the_splits():
    jobs = dataset_jobs("default", seed=0)
    by_split = {}
    for j in jobs:
        by_split.setdefault(j.split, []).append(j)
    assert set(by_split) == {"train", "val", "test", "test_unseen"}
    assert {j.cameras[1] for j in by_split["val"]} == set(envs.SEEN_CAMERAS)
    assert {j.cameras[1] for j in by_split["test_unseen"]} <= set(envs.UNSEEN_CAMERAS)
    assert all(j.cameras[1] in envs.SEEN_CAMERAS for s in ("train", "test") for j in by_split[s])
    assert all(j.cameras[0] == "first_person" for j in jobs)
    failed = [j.failure for j in by_split["train"] if j.failure]
    assert set(failed) == set(envs.FAILURE_KINDS)
    assert len({j.seed for j in jobs}) == len(jobs)
    assert len({(j.split, j.name) for j in jobs}) == len(jobs)
    paper = envs.DATASET_PRESETS["paper"]
    assert (paper.train + paper.val + paper.test, paper.train_failed) == (212, 75)
    assert dataset_jobs("default", seed=1)[0].seed != jobs[0].seed
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        dataset_jobs("huge")


def test_more_third_person_views_per_demo_keep_the_seeds_and_the_round_robin():
    """``third_person_views=k``: each demo seen by the first-person camera and k distinct seen
    (unseen for test_unseen) cameras, the first of them the one-view dataset's; seeds, names
    and order as with one view, so the same episodes are filmed from more cameras."""
    one = dataset_jobs(DatasetPreset(6, 2, 2, 1, 2, train_play=2))
    three = dataset_jobs(DatasetPreset(6, 2, 2, 1, 2, train_play=2, third_person_views=3))
    assert [(j.split, j.name, j.seed) for j in one] == [(j.split, j.name, j.seed) for j in three]
    for a, b in zip(one, three, strict=True):
        assert b.cameras[:2] == a.cameras and len(set(b.cameras)) == 4
        pool = envs.UNSEEN_CAMERAS if b.split == "test_unseen" else envs.SEEN_CAMERAS
        assert set(b.cameras[1:]) <= set(pool)
    for bad in (0, len(envs.SEEN_CAMERAS) + 1):
        with pytest.raises(ValueError, match="third_person_views must be in 1..12"):
            DatasetPreset(1, 0, 0, 0, 0, third_person_views=bad)


def _read_all(root):
    out = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            if f.endswith((".csv", ".json")):
                with open(os.path.join(dirpath, f)) as fh:
                    out[os.path.relpath(os.path.join(dirpath, f), root)] = fh.read()
    return out


def test_make_dataset_resumes_and_ignores_worker_count(tmp_path):
    preset = DatasetPreset(train=1, train_failed=1, val=1, test=0, test_unseen=1, train_play=2)
    kwargs = dict(preset=preset, image_size=16, max_episode_steps=6, progress=False)
    one = envs.make_dataset(tmp_path / "one", workers=1, **kwargs)
    demos = [one / j.split / j.name for j in dataset_jobs(preset)]
    assert all(demo_exists(d) for d in demos) and len(demos) == 6
    stamps = [os.stat(d / "meta.json").st_mtime_ns for d in demos]
    envs.make_dataset(one, workers=1, **kwargs)
    assert [os.stat(d / "meta.json").st_mtime_ns for d in demos] == stamps
    two = envs.make_dataset(tmp_path / "two", workers=2, **kwargs)
    assert _read_all(one) == _read_all(two)
    assert {p.name for p in (one / "train").iterdir()} == {
        "pour_0000", "failed_miss_0000", "play_random_0000", "play_perturbed_0001"
    }


@pytest.mark.parametrize("earlier", ["framing", "drawing"])
def test_make_dataset_records_again_a_demo_seen_by_other_cameras_or_drawn_otherwise(
    tmp_path, earlier
):
    import json

    preset = DatasetPreset(train=2, train_failed=0, val=0, test=0, test_unseen=0)
    kwargs = dict(preset=preset, image_size=16, max_episode_steps=4, progress=False, workers=1)
    root = envs.make_dataset(tmp_path, **kwargs)
    old, current = (root / j.split / j.name for j in dataset_jobs(preset))
    meta = json.loads((old / "meta.json").read_text())
    camera = next(iter(meta["camera_specs"]))
    assert meta["rendering"] == rendering()
    if earlier == "framing":
        meta["camera_specs"][camera]["fov_deg"] = 50.0  # as an earlier framing recorded it
    else:
        del meta["rendering"]  # as recorded before the beads were drawn larger
    (old / "meta.json").write_text(json.dumps(meta))
    stamp = os.stat(current / "meta.json").st_mtime_ns
    envs.make_dataset(root, **kwargs)
    rerecorded = json.loads((old / "meta.json").read_text())
    assert rerecorded["camera_specs"][camera]["fov_deg"] == camera_spec(camera).fov_deg != 50.0
    assert rerecorded["rendering"] == rendering()
    assert os.stat(current / "meta.json").st_mtime_ns == stamp  # the up-to-date demo is kept
