"""recipes/ddpg_pour.py end to end at a tiny budget, its resume, scale-out and input checks.

The pipeline test runs the recipe in-process on a handful of 32 px demos, two embedding
iterations and 48 env frames per agent, then resumes it; the other tests need no pipeline.
"""

import csv
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))

import ddpg_pour  # noqa: E402

from atnet_rl.agents import (  # noqa: E402
    ExpertVideoError,
    ShortExpertVideoWarning,
    joint_trajectory_distance,
    load_expert_video,
    load_training_state,
    make_pour_env,
)
from atnet_rl.config import ConfigError, load_config  # noqa: E402
from atnet_rl.data import write_demo  # noqa: E402
from atnet_rl.nets import ATNet  # noqa: E402
from atnet_rl.transforms import ATNetEmbedding  # noqa: E402

STEPS = 12


def tiny(tmp: Path, *extra: str) -> list[str]:
    """Overrides for a run of a few seconds (everything under ``tmp``)."""
    return [
        "env.image_size=32", "env.num_beads=6", f"env.max_episode_steps={STEPS}",
        "demos.counts.train=2", "demos.counts.train_failed=0", "demos.counts.val=1",
        "demos.workers=1",
        "embedding.iterations=2", "embedding.eval_every=2",
        "embedding.overrides=[data.steps_per_sequence=4,data.window=12,train.progress=false]",
        f"collector.total_frames={4 * STEPS}", f"collector.frames_per_batch={STEPS}",
        f"collector.init_random_frames={STEPS}", "buffer.batch_size=8", "buffer.capacity=500",
        "network.hidden_sizes=[16,16]", "exploration.annealing_frames=100",
        "eval.episodes=1", "logger.use_wandb=false", f"run.checkpoint_every_frames={2 * STEPS}",
        f"run.root={tmp}/runs", f"demos.root={tmp}/demos", f"embedding.output_root={tmp}/emb",
        *extra,
    ]  # fmt: skip


@pytest.fixture
def workdir(tmp_path):
    return tmp_path


def check_run_outputs(run: Path, label: str, frames: int) -> dict:
    for output in ("config.yaml", "metrics.csv", "reward_curve.png", "eval.json",
                   "eval_side_by_side.mp4", "checkpoint.pt", "throughput.json"):
        assert (run / output).is_file(), f"{run / output} missing"
    summary = json.loads((run / "eval.json").read_text())
    assert summary["episodes"] == 1 and summary["frames"] == frames
    assert summary["architecture"] == label
    assert 0.0 <= summary["mean_beads_in_target"] <= 1.0
    assert summary["success_rate"] in (0.0, 1.0)
    assert summary["mean_return"] < 0  # minus a distance, never zero for a real rollout
    assert summary["mean_joint_distance"] >= 0
    # one metrics row per finished episode, with its accumulated reward
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len([r for r in rows if r["episode"]]) == frames // STEPS
    state = load_training_state(run / "checkpoint.pt")
    assert state["frames"] == frames
    assert (run / state["replay_buffer"]).is_dir()
    assert len(list(run.glob("replay_buffer_*"))) == 1
    return state


def test_pipeline_compare_then_resume(workdir):
    """The whole recipe, both embeddings (compare mode), then a resumed, longer run."""
    out = ddpg_pour.main(tiny(workdir, "compare=true", "run.name=cmp"))
    base = workdir / "runs" / "cmp"
    for name in ("atnet", "tcn"):
        check_run_outputs(base / name, ddpg_pour.LABELS[name], 4 * STEPS)
    for output in ("reward_curves.png", "comparison.md", "comparison.json"):
        assert (base / output).is_file()
    table = json.loads((base / "comparison.json").read_text())
    assert sorted(table) == ["AT-Net", "TCN"]
    assert "| mean return |" in (base / "comparison.md").read_text()
    # one expert video for both agents
    assert table["AT-Net"]["expert_video"] == table["TCN"]["expert_video"]

    # overrides reached the components
    run = base / "atnet"
    cfg = OmegaConf.load(run / "config.yaml")
    assert cfg.env.image_size == 32 and cfg.network.hidden_sizes == [16, 16]
    saved = load_training_state(run / "checkpoint.pt")
    # actor MLP 16-16 on 32 (embedding) + 6 (joint_pos) + 6 (joint_vel); critic also sees the action
    shapes = {tuple(v.shape) for k, v in saved["loss"].items() if k.endswith("weight")}
    assert {(16, 44), (16, 50)} <= shapes
    # utd 0.5: STEPS / 2 updates per batch, from the first (random-action) batch on
    assert saved["updates"] == 4 * STEPS // 2
    assert out["runs"]["atnet"]["throughput"]["frames"] == 4 * STEPS

    # the side-by-side video: reset frame + one per step, two square views
    capture = cv2.VideoCapture(str(run / "eval_side_by_side.mp4"))
    shapes = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        shapes.append(frame.shape)
    assert len(shapes) == STEPS + 1 and shapes[0][1] == 2 * shapes[0][0]

    # resume: the same run with a larger budget continues at the saved frame count
    longer = f"collector.total_frames={6 * STEPS}"
    more = ddpg_pour.main(tiny(workdir, "run.name=cmp/atnet", longer))
    state = check_run_outputs(run, "AT-Net", 6 * STEPS)
    assert state["updates"] == saved["updates"] + STEPS  # two more batches at utd 0.5
    assert state["episodes"][:4] == saved["episodes"]
    assert len(more["runs"]["atnet"]["episodes"]) == 6
    with open(run / "metrics.csv") as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == sorted(steps) and STEPS * 5 in steps


def test_two_env_workers():
    """collector.num_workers=2: a ParallelEnv with the embedding outside, for a few steps."""
    net = ATNet(backbone="small", image_size=32)
    env = make_pour_env(ATNetEmbedding(net), torch.randn(STEPS + 1, 32), image_size=32,
                        policy_camera="third_person_0", num_beads=4, max_episode_steps=4,
                        layout_seed=5, num_workers=2)
    try:
        assert env.batch_size == torch.Size([2])
        assert isinstance(env.transform[2], ATNetEmbedding)  # in this process, not the workers
        rollout = env.rollout(4)
    finally:
        env.close(raise_if_closed=False)
    assert rollout["next", "observation"].shape == (2, 4, 44)
    assert "pixels" not in rollout.keys(True, True)
    assert (rollout["next", "step_count"][:, -1] == 4).all()
    assert rollout["next", "truncated"][:, -1].all()
    # same layout, each worker's own start pose
    assert not torch.equal(rollout["joint_pos"][0, 0], rollout["joint_pos"][1, 0])
    assert (rollout["next", "render_s"] > 0).all() and (rollout["next", "reward"] < 0).all()


def test_unknown_key_is_named(workdir):
    with pytest.raises(ConfigError, match="collector.total_frames"):
        ddpg_pour.main(tiny(workdir, "collector.total_framez=10"))


def test_missing_expert_video(workdir):
    with pytest.raises(ExpertVideoError, match="does not exist"):
        ddpg_pour.main(tiny(workdir, "env.layout=random", f"expert.video={workdir}/nope.mp4"))


def test_unreadable_expert_video(workdir):
    bad = workdir / "garbage.mp4"
    bad.write_bytes(b"this is not a video" * 10)
    with pytest.raises(ExpertVideoError, match="garbage.mp4"):
        ddpg_pour.main(tiny(workdir, "env.layout=random", f"expert.video={bad}"))


def test_own_video_needs_a_random_layout(workdir):
    with pytest.raises(ConfigError, match="env.layout=random"):
        ddpg_pour.main(tiny(workdir, f"expert.video={workdir}/any.mp4"))


def test_embedding_of_another_image_size(workdir):
    path = workdir / "net48.pt"
    ATNet(backbone="small", image_size=48).save(path)
    with pytest.raises(ddpg_pour.EmbeddingMismatchError, match="48 px.*32 px"):
        ddpg_pour.main(tiny(workdir, f"embedding.checkpoints.atnet={path}"))


def test_short_expert_video_warns_and_uses_its_last_frame(workdir):
    demo = write_demo(workdir / "short", [np.full((4, 32, 32, 3), 7, np.uint8)],
                      [{"contact": 0}] * 4, {})
    cfg = load_config(ddpg_pour.CONFIG, tiny(workdir, "env.layout=random",
                                             f"expert.video={demo / 'view0.mp4'}"))
    with pytest.warns(ShortExpertVideoWarning, match=f"4 frames.*{STEPS + 1}"):
        expert = ddpg_pour.check_inputs(cfg, ["atnet"])
    assert expert.frames.shape == (4, 32, 32, 3) and expert.joint_pos is None


def test_expert_demo_with_mismatched_joints(workdir):
    demo = write_demo(workdir / "badjoints", [np.zeros((5, 32, 32, 3), np.uint8)],
                      [{"contact": 0}] * 5, {"joint_pos": np.zeros((3, 6)).tolist()})
    with pytest.raises(ExpertVideoError, match="joint_pos has 3 rows"):
        load_expert_video(demo, episode_steps=4)


def test_joint_trajectory_distance_holds_the_last_expert_state():
    agent = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 4.0]])
    expert = np.array([[0.0, 0.0], [0.0, 0.0]])
    # t=0: 0, t=1: 1, t=2 compares with expert[1]: 5
    assert joint_trajectory_distance(agent, expert) == pytest.approx(2.0)
