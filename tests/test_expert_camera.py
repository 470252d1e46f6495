"""Where the expert was filmed: ``expert.camera`` of the DDPG recipe, a demo directory's own scene
(``env.layout=expert`` with ``expert.video``), and bench_reward's check across views."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from test_bench_reward import bench_reward
from test_ddpg_recipe import CONFIG, STEPS, tiny

from atnet_rl.agents import record_expert_demo
from atnet_rl.agents.expert_video import ExpertVideoError, demo_seed, expert_scene_seed
from atnet_rl.config import ConfigError, load_config
from atnet_rl.data import write_demo
from atnet_rl.ddpg_recipe.config import DDPGConfig
from atnet_rl.ddpg_recipe.stages import check_inputs, ensure_expert, expert_camera
from atnet_rl.evaluation import reward_check, reward_episodes
from atnet_rl.nets import ATNet
from atnet_rl.transforms import ATNetEmbedding

ROOT = Path(__file__).resolve().parents[1]


def config(tmp_path: Path, *extra: str):
    return load_config(CONFIG, tiny(tmp_path, tmp_path, *extra), schema=DDPGConfig)


def test_the_expert_is_filmed_from_the_named_camera(tmp_path):
    own = ensure_expert(config(tmp_path), set(), None)
    cfg = config(tmp_path, "expert.camera=unseen_1")
    check_inputs(cfg, ["atnet"])
    assert expert_camera(cfg) == "unseen_1" and cfg.env.policy_camera == "third_person_0"
    filmed = ensure_expert(cfg, set(), None)
    meta = json.loads((filmed.source / "meta.json").read_text())
    assert meta["camera"] == "unseen_1" and meta["seed"] == cfg.expert.seed
    assert filmed.frames.shape == own.frames.shape
    assert not np.array_equal(filmed.frames, own.frames)
    # the same episode (the seed fixes scene, start pose and jitter): only the camera differs
    np.testing.assert_array_equal(filmed.joint_pos, own.joint_pos)


def test_an_unknown_expert_camera_lists_the_valid_ones(tmp_path):
    with pytest.raises(ConfigError, match=r"expert.camera must be one of \['first_person', "
                                          r"'third_person_0'.*'unseen_0'.*\] or null, got "
                                          r"'third_person_99'"):
        check_inputs(config(tmp_path, "expert.camera=third_person_99"), ["atnet"])


def test_a_users_video_takes_no_expert_camera(tmp_path):
    with pytest.raises(ConfigError, match="expert.camera films the expert recorded here"):
        check_inputs(config(tmp_path, "expert.camera=unseen_1", "env.layout=random",
                            f"expert.video={tmp_path}/mine.mp4"), ["atnet"])


def test_a_demo_directory_keeps_its_scene_with_the_expert_layout(tmp_path):
    demo = record_expert_demo(tmp_path / "mine", 123, "unseen_4", 32, 6, STEPS)
    assert demo_seed(demo) == 123
    cfg = config(tmp_path, "env.layout=expert", f"expert.video={demo}")
    user_video = check_inputs(cfg, ["atnet"])
    assert expert_scene_seed(cfg.env.layout, cfg.expert.video, cfg.expert.seed) == 123
    assert expert_scene_seed("random", demo, cfg.expert.seed) is None
    assert expert_scene_seed("expert", None, 7) == 7
    assert ensure_expert(cfg, set(), user_video) is user_video
    with pytest.raises(ConfigError, match="recorded with seed 123, the seed of a demo the "
                                          "embedding trained on"):
        ensure_expert(cfg, {123}, user_video)


def test_a_demo_or_video_without_a_seed_is_refused_with_the_expert_layout(tmp_path):
    demo = write_demo(tmp_path / "noseed", [np.zeros((STEPS + 1, 32, 32, 3), np.uint8)],
                      [{"c": 0}] * (STEPS + 1), {})
    assert demo_seed(demo) is None and demo_seed(demo / "view0.mp4") is None
    for video in (demo, demo / "view0.mp4"):
        with pytest.raises(ConfigError, match=r"names its reset seed \(\"seed\"\): set "
                                              "env.layout=random"):
            check_inputs(config(tmp_path, "env.layout=expert", f"expert.video={video}"),
                         ["atnet"])
        with pytest.raises(ExpertVideoError, match="names its reset seed"):
            expert_scene_seed("expert", video, 0)
    check_inputs(config(tmp_path, "env.layout=random", f"expert.video={demo}"), ["atnet"])


SIZE = 16
LAYOUT = 10007


def test_the_reference_filmed_elsewhere_is_what_the_reward_compares_with():
    """Scored against an expert filmed from unseen_1, that camera's own frames are the best
    possible episode (reward 0 at every step) and the agent camera's view of the same pour is
    not: the target is built from the expert camera's frames."""
    torch.manual_seed(0)
    embedding = ATNetEmbedding(ATNet(backbone="small", image_size=SIZE).eval())
    reference = reward_episodes.rollout("expert", None, LAYOUT, "third_person_0", SIZE, 6,
                                     filmed_by="unseen_1")
    assert reference.filmed.shape == reference.pixels.shape
    assert not np.array_equal(reference.filmed, reference.pixels)
    reward = reward_check.make_reward(reward_check.embedding_target(reference, embedding))
    filmed = reward_check.episode_rewards(reference.filmed, embedding, reward)
    seen = reward_check.episode_rewards(reference.pixels, embedding, reward)
    np.testing.assert_allclose(filmed, 0.0, atol=1e-5)
    assert seen.sum() < filmed.sum() - 1e-3
    own = reward_episodes.rollout("expert", None, LAYOUT, "unseen_1", SIZE, 6)
    np.testing.assert_array_equal(own.pixels, reference.filmed)  # the same pour, that camera


def test_cross_view_alignment_error_of_identical_views_is_zero():
    torch.manual_seed(1)
    embedding = ATNetEmbedding(ATNet(backbone="small", image_size=SIZE).eval())
    rng = np.random.default_rng(0)  # distinct frames: no two moments tie for nearest
    frames = rng.integers(0, 256, (9, SIZE, SIZE, 3), dtype=np.uint8)
    same = reward_episodes.Episode(frames, np.zeros((9, 6), np.float32),
                                np.zeros((9, 7), np.float32), 0.0, 0)
    assert reward_check.cross_view_alignment_error([same, same], embedding) == 0.0
    filmed = reward_episodes.Episode(frames, same.joint_pos, same.task_state, 0.0, 0,
                                  filmed=frames.copy())
    assert reward_check.cross_view_alignment_error([filmed], embedding) == 0.0
    reversed_view = reward_episodes.Episode(frames, same.joint_pos, same.task_state, 0.0, 0,
                                         filmed=frames[::-1].copy())
    assert reward_check.cross_view_alignment_error([reversed_view], embedding) > 0.3
    other = reward_episodes.rollout("expert", LAYOUT, 5, "third_person_0", SIZE, 8,
                                 filmed_by="first_person")
    error = reward_check.cross_view_alignment_error([other], embedding)
    assert 0.0 < error < 1.0  # a random net does not find every moment across views


def test_bench_reward_across_views_end_to_end(tmp_path, capsys):
    checkpoint = tmp_path / "net.pt"
    ATNet(backbone="small", image_size=32).save(checkpoint)
    out = tmp_path / "out"
    results = bench_reward.main(["--checkpoint", str(checkpoint), "--expert-camera",
                                 "third_person_7", "--steps", "4", "--episodes", "2",
                                 "--out", str(out)])
    written = json.loads((out / "reward_check.json").read_text())
    assert written["expert_camera"] == "third_person_7" and written["camera"] == "third_person_0"
    error = written["scorers"][str(checkpoint)]["cross_view_alignment_error"]
    assert error == results[str(checkpoint)]["cross_view_alignment_error"] and 0 <= error < 1
    printed = capsys.readouterr().out
    assert "filmed from third_person_7 (the agent's camera: third_person_0)" in printed
    assert "alignment error third_person_0 -> third_person_7 on the 2 expert pours" in printed
    with pytest.raises(SystemExit):
        bench_reward.main(["--checkpoint", str(checkpoint), "--expert-camera", "nowhere"])
    assert "--expert-camera 'nowhere' is not a camera" in capsys.readouterr().err


@pytest.mark.parametrize(("overrides", "shipped"), [
    ([], "one_view"),
    (["expert.camera=third_person_0"], "one_view"),  # the policy camera itself
    (["expert.camera=third_person_7"], "multi_view"),
    (["expert.camera=unseen_4", "embedding.shipped=one_view"], "one_view"),
    (["embedding.shipped=multi_view"], "multi_view"),
    (["expert.video=runs/demo", "env.layout=expert"], "multi_view"),  # a demo of its own scene
    (["expert.video=mine.mp4", "env.layout=random"], "multi_scene"),
    (["env.layout=random"], "multi_scene"),
    (["env.layout=random", "embedding.shipped=multi_view"], "multi_view"),
])
def test_an_expert_filmed_elsewhere_starts_from_the_multi_view_embeddings(overrides, shipped):
    from atnet_rl.assets import shipped_checkpoint, shipped_ensemble
    from atnet_rl.ddpg_recipe.stages import embedding_source, ensemble_sources

    cfg = load_config(CONFIG, overrides, schema=DDPGConfig)
    assert embedding_source(cfg, "atnet") == shipped_checkpoint("atnet", shipped)
    assert ensemble_sources(cfg) == shipped_ensemble(shipped)
    assert all(path.is_file() for path in ensemble_sources(cfg))


@pytest.mark.parametrize(("override", "suffix"), [("expert.camera=unseen_1", "_mv3.pt"),
                                                  ("env.layout=random", "_mv3s.pt")])
def test_the_multi_view_embeddings_fit_the_default_env(override, suffix):
    import envs
    from atnet_rl.assets import shipped_checkpoint
    from atnet_rl.ddpg_recipe.stages import embedding_source, ensemble_sources
    from atnet_rl.nets import load_embedding_net
    from atnet_rl.nets.checkpoint import read_checkpoint

    cfg = load_config(CONFIG, [override], schema=DDPGConfig)
    check_inputs(cfg, ["atnet"])  # image size, policy camera and drawing of all three
    paths = [embedding_source(cfg, "atnet"), *ensemble_sources(cfg)]
    one_view = read_checkpoint(shipped_checkpoint("atnet"))
    for path in paths:
        assert path.name.endswith(suffix) and path.stat().st_size < 8 * 2**20
        checkpoint = read_checkpoint(path)
        assert load_embedding_net(checkpoint).image_size == 64
        assert set(envs.SEEN_CAMERAS) <= set(checkpoint["cameras"])
        assert cfg.expert.seed not in set(checkpoint["demo_seeds"])
    # fine-tuned from the one-view one: it keeps the seeds of the demos that one saw
    assert set(one_view["demo_seeds"]) <= set(read_checkpoint(paths[0])["demo_seeds"])


def test_an_unknown_shipped_set_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"embedding.shipped must be one of \['auto', "
                                          r"'one_view', 'multi_view', 'multi_scene'\], got "
                                          r"'both'"):
        check_inputs(config(tmp_path, "embedding.shipped=both"), ["atnet"])
