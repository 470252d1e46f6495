"""recipes/ddpg_pour.py end to end at a tiny budget, its resume, scale-out and input checks.

One module-scoped pipeline (a handful of 32 px demos, a few embedding iterations, ~100 env
frames per agent) is shared by the tests; each DDPG run gets its own run name.
"""

import json
import sys
from pathlib import Path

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
)
from atnet_rl.config import ConfigError, load_config  # noqa: E402
from atnet_rl.data import write_demo  # noqa: E402
from atnet_rl.nets import ATNet  # noqa: E402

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


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("ddpg")


@pytest.fixture(scope="module")
def compare_run(workdir):
    torch.set_num_threads(1)
    return ddpg_pour.main(tiny(workdir, "compare=true", "run.name=cmp"))


def test_compare_run_writes_every_output(compare_run, workdir):
    base = workdir / "runs" / "cmp"
    for name in ("atnet", "tcn"):
        run = base / name
        for output in ("config.yaml", "metrics.csv", "reward_curve.png", "eval.json",
                       "eval_side_by_side.mp4", "checkpoint.pt", "throughput.json"):
            assert (run / output).is_file(), f"{run / output} missing"
        summary = json.loads((run / "eval.json").read_text())
        assert summary["episodes"] == 1 and summary["frames"] == 4 * STEPS
        assert summary["architecture"] == ddpg_pour.LABELS[name]
        assert 0.0 <= summary["mean_beads_in_target"] <= 1.0
        assert summary["success_rate"] in (0.0, 1.0)
        assert summary["mean_return"] < 0  # minus a distance, never zero for a real rollout
        assert summary["mean_joint_distance"] >= 0
        # one episode row per finished episode, with the accumulated reward
        rows = (run / "metrics.csv").read_text().splitlines()
        header = rows[0].split(",")
        episodes = [r.split(",") for r in rows[1:] if r.split(",")[header.index("episode")]]
        assert len(episodes) == 4
        state = load_training_state(run / "checkpoint.pt")
        assert state["frames"] == 4 * STEPS
        assert (run / state["replay_buffer"]).is_dir()
        assert len(list(run.glob("replay_buffer_*"))) == 1
    for output in ("reward_curves.png", "comparison.md", "comparison.json"):
        assert (base / output).is_file()
    table = json.loads((base / "comparison.json").read_text())
    assert sorted(table) == ["AT-Net", "TCN"]
    assert "| mean return |" in (base / "comparison.md").read_text()
    # the same expert video for both agents, recorded with a seed outside the dataset
    assert table["AT-Net"]["expert_video"] == table["TCN"]["expert_video"]


def test_video_is_agent_beside_expert(compare_run, workdir):
    import cv2

    capture = cv2.VideoCapture(str(workdir / "runs" / "cmp" / "atnet" / "eval_side_by_side.mp4"))
    frames = 0
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames += 1
        shape = frame.shape
    assert frames == STEPS + 1  # reset frame + one per step
    assert shape[1] == 2 * shape[0]  # two square views side by side


def test_overrides_reach_the_components(compare_run, workdir):
    run = workdir / "runs" / "cmp" / "atnet"
    cfg = OmegaConf.load(run / "config.yaml")
    assert cfg.env.image_size == 32 and cfg.network.hidden_sizes == [16, 16]
    state = load_training_state(run / "checkpoint.pt")
    # actor MLP 16-16: first layer weight [16, 32 embedding + 6 joint_pos + 6 joint_vel]
    shapes = {k: tuple(v.shape) for k, v in state["loss"].items() if k.endswith("weight")}
    assert (16, 44) in shapes.values() and (16, 50) in shapes.values()  # actor, critic (+6 action)
    # utd 0.5: STEPS / 2 updates per batch, from the first (random-action) batch on
    assert state["updates"] == 4 * STEPS // 2
    assert compare_run["runs"]["atnet"]["throughput"]["frames"] == 4 * STEPS


def test_resume_continues_from_the_checkpoint(compare_run, workdir):
    first = ddpg_pour.main(tiny(workdir, "run.name=resume"))
    run = workdir / "runs" / "resume"
    saved = load_training_state(run / "checkpoint.pt")
    # the same budget again: nothing to collect, the restored actor evaluates identically
    again = ddpg_pour.main(tiny(workdir, "run.name=resume"))
    returns = first["runs"]["atnet"]["summary"]["returns"]
    assert again["runs"]["atnet"]["summary"]["returns"] == returns
    assert load_training_state(run / "checkpoint.pt")["updates"] == saved["updates"]
    # a larger budget continues at the saved frame count and keeps the earlier episodes
    more = ddpg_pour.main(tiny(workdir, "run.name=resume", f"collector.total_frames={6 * STEPS}"))
    state = load_training_state(run / "checkpoint.pt")
    assert state["frames"] == 6 * STEPS
    assert state["updates"] == saved["updates"] + STEPS  # two more batches at utd 0.5
    assert state["episodes"][:4] == saved["episodes"]
    assert len(more["runs"]["atnet"]["episodes"]) == 6


def test_two_env_workers(compare_run, workdir):
    out = ddpg_pour.main(tiny(workdir, "run.name=workers", "collector.num_workers=2",
                              f"collector.total_frames={2 * STEPS}",
                              f"collector.frames_per_batch={2 * STEPS}"))
    run = out["runs"]["atnet"]
    assert run["summary"]["frames"] == 2 * STEPS
    # each worker ran one whole episode: the two episodes end in the same batch
    assert len(run["episodes"]) == 2
    assert {e["frames"] for e in run["episodes"]} == {2 * STEPS}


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
