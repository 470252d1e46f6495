"""recipes/ddpg_pour.py as a user runs it (a subprocess), at a tiny budget: outputs, compare mode,
determinism, resume; and the recipe's input checks (``atnet_rl.ddpg_recipe.stages``) before any
work.

The runs use 32 px demos, two embedding iterations and a few 12-step episodes; the demos and the
embedding are recorded once per module and reused by every run.
"""

import ast
import csv
import json
import os
import pickle
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import Payload
from forked import ENV, Finished, zygote
from omegaconf import OmegaConf
from tensordict import TensorDict

from atnet_rl.agents import (
    ExpertVideoError,
    ShortExpertVideoWarning,
    joint_trajectory_distance,
    load_expert_video,
    load_training_state,
)
from atnet_rl.agents.agent_demos import (
    JOINT_TOLERANCE,
    RunEpisode,
    choose_episodes,
    record_agent_demos,
    run_episodes,
)
from atnet_rl.agents.embedding_checks import EmbeddingMismatchError
from atnet_rl.assets import shipped_checkpoint, shipped_ensemble
from atnet_rl.config import ConfigError, load_config
from atnet_rl.data import MultiViewVideos, write_demo
from atnet_rl.ddpg_recipe.config import DDPGConfig
from atnet_rl.ddpg_recipe.factories import total_updates
from atnet_rl.ddpg_recipe.stages import (
    check_inputs,
    embedding_source,
    ensemble_sources,
    ensure_expert,
    trainer_config,
)
from atnet_rl.embedding_trainer import load_embedding_config
from atnet_rl.files import torch_save
from atnet_rl.nets import TCN, ATNet, ImageSizeError, load_embedding_net
from atnet_rl.nets.checkpoint import read_checkpoint
from atnet_rl.replay import make_replay_buffer
from atnet_rl.replay_files import UnsafeDataError, load_buffer
from envs.cameras import SEEN_CAMERAS, demo_cameras
from envs.recording import camera_specs, replay_rollout
from envs.scene import EARLIER_RENDERING, rendering

RENDERING = rendering()

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ddpg_pour.py"
CONFIG = ROOT / "recipes" / "configs" / "ddpg_pour.yaml"
STEPS = 12


def tiny(shared: Path, run_root: Path, *extra: str) -> list[str]:
    """Overrides for a run of a few seconds; demos and embeddings under ``shared``."""
    return [
        "env.image_size=32", "env.num_beads=6", f"env.max_episode_steps={STEPS}",
        "demos.counts.train=2", "demos.counts.train_failed=0", "demos.counts.val=1",
        "demos.workers=1", "embedding.train=true",
        "embedding.iterations=2", "embedding.eval_every=2",
        "embedding.sequences_per_batch=2", "embedding.steps_per_sequence=4",
        "embedding.overrides=[data.window=12,train.progress=false]",
        f"collector.total_frames={4 * STEPS}", f"collector.frames_per_batch={STEPS}",
        f"collector.init_random_frames={STEPS}", "buffer.batch_size=8", "buffer.capacity=500",
        "network.hidden_sizes=[16,16]", "exploration.annealing_frames=100", "population.size=1",
        "optim.utd_ratio=0.5",  # the update counts the tests state
        f"eval.every_frames={2 * STEPS}", "eval.episodes=2", "eval.final_episodes=1",
        "eval.background=false",  # a second process costs seconds: only where it is the test
        "logger.use_wandb=false", f"run.checkpoint_every_frames={2 * STEPS}",
        f"run.root={run_root}", f"demos.root={shared}/demos", f"embedding.output_root={shared}/emb",
        *extra,
    ]  # fmt: skip


def run_recipe(*overrides: str, check: bool = True, fresh: bool = False) -> Finished:
    """The recipe as a user runs it, in a process of its own: forked from the zygote
    (``tests/forked.py``), or with ``fresh`` a new interpreter; with ``check``, it must
    succeed."""
    if fresh:
        result = subprocess.run([sys.executable, str(RECIPE), *overrides], capture_output=True,
                                text=True, env=ENV, cwd=ROOT, timeout=600)
    else:
        result = zygote().run([RECIPE, *overrides], cwd=ROOT)
    assert not check or result.returncode == 0, result.stderr[-3000:]
    return result


def test_the_embedding_is_trained_with_the_recipes_batch_shape(shared, tmp_path):
    trained = OmegaConf.load(shared / "emb" / "ddpg_pour_atnet_32px_seed0" / "config.yaml")
    assert (trained.data.sequences_per_batch, trained.data.steps_per_sequence) == (2, 4)
    assert trained.data.window == 12  # embedding.overrides still apply, after them
    config_dir = ROOT / "recipes" / "configs" / "embedding"
    for preset, shape in (([], (8, 4)), (["preset=paper"], None)):
        cfg = load_config(CONFIG, preset, schema=DDPGConfig)
        trainer = trainer_config(cfg, "atnet", tmp_path, config_dir)
        if shape is None:  # null: the trainer's paper preset keeps its own batches
            shape = tuple(load_embedding_config(config_dir, "atnet", ["preset=paper"]).data[k]
                          for k in ("sequences_per_batch", "steps_per_sequence"))
        assert (trainer.data.sequences_per_batch, trainer.data.steps_per_sequence) == shape


def eval_numbers(run: Path) -> dict:
    summary = json.loads((run / "eval.json").read_text())
    return {k: summary[k] for k in ("returns", "beads_in_target", "joint_distances",
                                    "evaluations", "frames", "updates", "actor")}


def buffer_contents(run: Path):
    state = load_training_state(run / "checkpoint.pt")
    buffer = make_replay_buffer(500, 8)
    load_buffer(buffer, run / state["replay_buffer"], inside=run)
    return state, buffer[: len(buffer)]


def check_outputs(run: Path, stdout: str) -> None:
    for output in ("config.yaml", "metrics.csv", "evaluations.csv", "eval_curve.png",
                   "reward_curve.png", "eval.json", "eval_side_by_side.mp4", "checkpoint.pt",
                   "throughput.json"):
        assert (run / output).is_file(), f"{run / output} missing"
    summary = json.loads((run / "eval.json").read_text())
    assert summary["reward_source"] == "joints" and summary["architecture"] == "AT-Net"
    assert summary["episodes"] == 1 and summary["frames"] == 4 * STEPS
    assert [e["frames"] for e in summary["evaluations"]] == [2 * STEPS, 4 * STEPS]
    assert all(len(e) == 5 for e in summary["evaluations"])
    assert summary["mean_return"] < 0 and summary["mean_joint_distance"] >= 0
    assert "used: source frames 0-12" in summary["expert_frames"]
    # utd 0.5 from the first batch on (init_random_frames = one batch): STEPS / 2 per batch
    assert summary["updates"] == 4 * STEPS // 2
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len([r for r in rows if r["episode"]]) == 4
    cfg = OmegaConf.load(run / "config.yaml")
    assert cfg.reward.source == "joints" and cfg.network.hidden_sizes == [16, 16]
    assert total_updates(cfg) == summary["updates"]  # the learning-rate schedule's length
    state = load_training_state(run / "checkpoint.pt")
    # 32 (embedding) + 6 + 6 (joints) + 1 + 2 * 4 (time); the critic also sees the 6 actions
    shapes = {tuple(v.shape) for k, v in state["learner"]["loss"].items() if k.endswith("weight")}
    assert {(16, 53), (16, 59)} <= shapes
    assert "final eval (1 episodes" in stdout and str(run / "eval.json") in stdout
    if summary["success_rate"] == 0 and all(e["success_rate"] == 0 for e in summary["evaluations"]):
        assert "no pour found: no episode of its 3 evaluations put 70% of the beads" in stdout
    else:
        assert "no pour found" not in stdout


def test_outputs_same_seed_same_numbers_and_resume_continues_the_run(shared, tmp_path):
    joints = "reward.source=joints"
    out = run_recipe(*tiny(shared, tmp_path, "run.name=a", joints))
    check_outputs(tmp_path / "a", out.stdout)
    run_recipe(*tiny(shared, tmp_path, "run.name=b", joints))
    assert eval_numbers(tmp_path / "a") == eval_numbers(tmp_path / "b")

    # stopped after the checkpoint at 2 batches, then started again for the whole budget
    run_recipe(*tiny(shared, tmp_path, "run.name=c", joints, f"collector.total_frames={2 * STEPS}"))
    half = load_training_state(tmp_path / "c" / "checkpoint.pt")
    assert half["progress"]["frames"] == 2 * STEPS
    out = run_recipe(*tiny(shared, tmp_path, "run.name=c", joints))
    assert f"resuming from {tmp_path / 'c' / 'checkpoint.pt'} at {2 * STEPS} frames" in out.stdout
    whole, resumed = buffer_contents(tmp_path / "c"), buffer_contents(tmp_path / "a")
    assert whole[0]["progress"]["episodes"] == resumed[0]["progress"]["episodes"]
    assert whole[0]["learner"]["updates"] == resumed[0]["learner"]["updates"]
    assert (whole[1] == resumed[1]).all()
    assert eval_numbers(tmp_path / "c") == eval_numbers(tmp_path / "a")
    with open(tmp_path / "c" / "metrics.csv") as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == sorted(steps)

    # the same run name with another embedding: refused, the run is left as it was
    other = tmp_path / "other.pt"
    ATNet(backbone="small", image_size=32).save(other)
    refused = run_recipe(*tiny(shared, tmp_path, "run.name=c", joints,
                               f"embedding.checkpoints.atnet={other}"), check=False)
    assert refused.returncode != 0 and "trained with another embedding" in refused.stderr
    assert eval_numbers(tmp_path / "c") == eval_numbers(tmp_path / "a")


def test_bench_seeds_runs_each_seed_once_and_reports_it(shared, tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "recipes"))
    import bench_seeds

    overrides = tiny(shared, tmp_path / "runs", "reward.source=joints")
    argv = ["--seeds", "0", "1", "--name", "t", "--jobs", "2", "--out", str(tmp_path / "out"),
            "--", *overrides]
    first = bench_seeds.main(argv)
    runs = {r.seed: r for r in first["runs"]}
    assert sorted(runs) == [0, 1] and all(r.frames == 4 * STEPS for r in runs.values())
    for seed, run in runs.items():
        summary = json.loads((tmp_path / "runs" / f"t_s{seed}" / "eval.json").read_text())
        assert run.successes == sum(b >= 0.7 for b in summary["beads_in_target"])
        assert [e["frames"] for e in run.evaluations] == [2 * STEPS, 4 * STEPS]
    # another config under the same name is not the finished run: it would run (resume) again
    done, run_dir = bench_seeds.is_done(bench_seeds.recipe_overrides(0, "t", overrides))
    assert done and run_dir == tmp_path / "runs" / "t_s0"
    other = bench_seeds.recipe_overrides(0, "t", [*overrides, "eval.final_episodes=2"])
    assert bench_seeds.is_done(other) == (False, run_dir)
    logs = {p: p.stat().st_mtime_ns for p in (tmp_path / "out").glob("*.log")}
    assert len(logs) == 2
    capsys.readouterr()
    again = bench_seeds.main(argv)  # finished with this config: reused, not run again
    assert "2 of 2 runs reused; running 0" in capsys.readouterr().out
    assert again["table"] == first["table"]
    assert logs == {p: p.stat().st_mtime_ns for p in (tmp_path / "out").glob("*.log")}


def snapshot(root: Path) -> dict[str, tuple[int, int, bytes]]:
    """Every file under ``root``: size, modification time and, for the small ones, the bytes."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns,
                                       p.read_bytes() if p.stat().st_size < 1 << 16 else b"")
            for p in sorted(root.rglob("*")) if p.is_file()}


def alive() -> set[int]:
    """The process ids running now (Linux)."""
    return {int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()}


def children(pid: int) -> set[int]:
    """The ids of the processes whose parent is ``pid`` (Linux)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # the process ended meanwhile
            continue
        if int(fields[1]) == pid:
            found.add(int(stat.parent.name))
    return found


@pytest.mark.slow
def test_background_evaluations_give_the_learners_numbers_and_a_killed_run_resubmits_one(
        shared, tmp_path):
    """eval.background runs the evaluations in a second process: the same numbers as in the
    learner's process. A run killed after a checkpoint that holds an evaluation still under way
    evaluates it again on resuming and ends with the uninterrupted run's numbers."""
    frames = (f"collector.total_frames={10 * STEPS}", "reward.source=joints")
    run_recipe(*tiny(shared, tmp_path, "run.name=inline", *frames))
    inline = json.loads((tmp_path / "inline" / "eval.json").read_text())
    assert [e["frames"] for e in inline["evaluations"]] == [2 * STEPS * k for k in range(1, 6)]
    assert json.loads((tmp_path / "inline" / "throughput.json").read_text())[
        "eval_worker_s"] == 0.0

    run = tmp_path / "killed"
    background = (*frames, "eval.background=true")
    process = zygote().start([RECIPE, *tiny(shared, tmp_path, "run.name=killed", *background)],
                             cwd=ROOT)
    deadline = time.monotonic() + 300
    while not (run / "checkpoint.pt").is_file() and process.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.02)
    workers = children(process.pid)  # the background evaluation's process
    process.kill()
    process.wait()
    while workers & alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not workers & alive(), "the evaluation process outlived its killed learner"
    stored = load_training_state(run / "checkpoint.pt")
    due = stored["pending_evaluation"]  # the checkpoint after an evaluation point holds it
    assert due is not None and due["frames"] == stored["progress"]["frames"] < 10 * STEPS
    assert [e["frames"] for e in stored["progress"]["evaluations"]] == list(
        range(2 * STEPS, due["frames"], 2 * STEPS))

    refused = run_recipe(*tiny(shared, tmp_path, "run.name=killed", *frames), check=False)
    assert refused.returncode != 0 and "resume with eval.background=true" in refused.stderr

    # a budget that ends at the checkpoint keeps the evaluation that was under way, and so
    # does the checkpoint
    run_recipe(*tiny(shared, tmp_path, "run.name=killed", "reward.source=joints",
                     "eval.background=true", f"collector.total_frames={due['frames']}"))
    ended = json.loads((run / "eval.json").read_text())["evaluations"]
    assert ended == inline["evaluations"][:len(ended)] and ended[-1]["frames"] == due["frames"]
    assert load_training_state(run / "checkpoint.pt")["pending_evaluation"] is None

    out = run_recipe(*tiny(shared, tmp_path, "run.name=killed", *background))
    assert f"resuming from {run / 'checkpoint.pt'} at {due['frames']} frames" in out.stdout
    assert eval_numbers(run) == eval_numbers(tmp_path / "inline")
    assert load_training_state(run / "checkpoint.pt")["pending_evaluation"] is None
    assert json.loads((run / "throughput.json").read_text())["eval_worker_s"] > 0
    with open(run / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["eval_frames"]]
    # each evaluation is logged once, at the next evaluation point (the last one at the end;
    # the one under way at the kill at the end of the shorter run)
    steps = [(int(r["step"]), int(float(r["eval_frames"]))) for r in rows]
    k0 = due["frames"] // (2 * STEPS)
    assert steps == [(2 * STEPS * (k + 1), 2 * STEPS * k) for k in range(1, k0)] + [
        (due["frames"], due["frames"])] + [(2 * STEPS * (k + 1), 2 * STEPS * k)
                                           for k in range(k0 + 1, 5)] + [(10 * STEPS, 10 * STEPS)]


def test_an_ensemble_of_the_runs_own_embedding_changes_nothing(shared, tmp_path):
    """min(R, R) = R: a copy of the run's embedding as the one member gives the plain run's
    numbers exactly, so the ensemble's nets and transforms leave the run's RNG and buffer alone;
    a resumed run with another ensemble is refused."""
    own = shared / "emb" / "ddpg_pour_atnet_32px_seed0" / "best.pt"
    copy = tmp_path / "copy.pt"
    shutil.copy(own, copy)
    trained = f"embedding.checkpoints.atnet={own}"
    run_recipe(*tiny(shared, tmp_path, "run.name=plain", trained))
    # the nets one by one: the fused forward (env.fuse_embeddings) rounds otherwise, and a run
    # grows any rounding difference into other numbers
    run_recipe(*tiny(shared, tmp_path, "run.name=ens", trained, f"reward.ensemble=[{copy}]",
                     "env.fuse_embeddings=false"))
    assert eval_numbers(tmp_path / "ens") == eval_numbers(tmp_path / "plain")
    other = checkpoint_with_cameras(tmp_path, camera_specs(["third_person_0"]))
    refused = run_recipe(*tiny(shared, tmp_path, "run.name=ens", trained,
                               f"reward.ensemble=[{other}]"), check=False)
    assert refused.returncode != 0 and "another embedding (or reward ensemble)" in refused.stderr


def test_a_population_evaluates_every_member_keeps_the_best_and_resumes_as_one_run(shared,
                                                                                   tmp_path):
    pop = ("reward.source=joints", "population.size=2")
    run_recipe(*tiny(shared, tmp_path, "run.name=p", *pop))
    summary = json.loads((tmp_path / "p" / "eval.json").read_text())
    assert summary["population"] == 2
    for row in summary["evaluations"]:
        scores = [row["member0_mean_return"], row["member1_mean_return"]]
        assert row["mean_return"] == max(scores) == scores[row["member"]]
    assert summary["evaluations"][0]["member0_mean_return"] \
        != summary["evaluations"][0]["member1_mean_return"]  # two actors, not one twice
    state, stored = buffer_contents(tmp_path / "p")
    kept = max(summary["evaluations"], key=lambda row: row["mean_return"])
    assert state["best_actor"]["member"] == kept["member"]
    assert summary["actor"] == (f"best (evaluation return at {kept['frames']} frames, member "
                                f"{kept['member']})")
    assert state["learner"]["updates"] == state["learner_1"]["updates"] == summary["updates"]
    # one episode per batch, collected in turn: the loop hands each batch to the next member
    assert [e["member"] for e in state["progress"]["episodes"]] == [0, 1, 0, 1]

    # stopped after the checkpoint at 2 batches, then started again for the whole budget
    run_recipe(*tiny(shared, tmp_path, "run.name=q", *pop, f"collector.total_frames={2 * STEPS}"))
    run_recipe(*tiny(shared, tmp_path, "run.name=q", *pop))
    resumed, resumed_stored = buffer_contents(tmp_path / "q")
    assert eval_numbers(tmp_path / "q") == eval_numbers(tmp_path / "p")
    assert (resumed_stored == stored).all()
    for key, value in state["learner_1"]["loss"].items():
        assert torch.equal(resumed["learner_1"]["loss"][key], value), key

    before = snapshot(tmp_path / "q")
    refused = run_recipe(*tiny(shared, tmp_path, "run.name=q", "reward.source=joints"),
                         check=False)
    assert refused.returncode == 2 and "holds a population of 2" in refused.stderr
    assert snapshot(tmp_path / "q") == before  # config.yaml still says the run's own config


@pytest.mark.parametrize("size", ["0", "-1", "two"])
def test_population_size_must_be_a_positive_integer(tmp_path, size):
    with pytest.raises(ConfigError, match="population.size"):
        checked(tmp_path, f"population.size={size}")


@pytest.mark.parametrize("tolerance", ["-0.01", "1.0", "2"])
def test_keep_tolerance_must_be_a_fraction_below_one(tmp_path, tolerance):
    with pytest.raises(ConfigError, match=r"eval.keep_tolerance must be in \[0, 1\), got "):
        checked(tmp_path, f"eval.keep_tolerance={tolerance}")


def test_compare_mode_runs_both_embeddings(shared, tmp_path):
    run_recipe(*tiny(shared, tmp_path, "compare=true", "run.name=cmp",
                     f"collector.total_frames={2 * STEPS}"))
    base = tmp_path / "cmp"
    for output in ("reward_curves.png", "eval_curves.png", "comparison.md", "comparison.json"):
        assert (base / output).is_file()
    table = json.loads((base / "comparison.json").read_text())
    assert sorted(table) == ["AT-Net", "TCN"]
    assert table["AT-Net"]["expert_video"] == table["TCN"]["expert_video"]
    assert "| success rate (>= threshold) |" in (base / "comparison.md").read_text()


def test_two_env_workers(shared, tmp_path):
    run_recipe(*tiny(shared, tmp_path, "run.name=two", "collector.num_workers=2",
                     f"collector.frames_per_batch={2 * STEPS}", "eval.every_frames=0"))
    state = load_training_state(tmp_path / "two" / "checkpoint.pt")
    assert state["progress"]["frames"] == 4 * STEPS and len(state["progress"]["episodes"]) == 4


# -- input checks: a clear error before any demo or network -----------------------------------


def checked(tmp_path: Path, *extra: str):
    cfg = load_config(CONFIG, tiny(tmp_path, tmp_path, *extra), schema=DDPGConfig)
    return check_inputs(cfg, ["atnet"])


@pytest.mark.parametrize(("recipe", "config"), [
    ("ddpg_pour", "recipes/configs/ddpg_pour.yaml"),
    ("train_embedding", "recipes/configs/embedding/base.yaml"),
    ("evaluate_embedding", "recipes/configs/embedding/evaluate.yaml"),
    ("compare_embeddings", "recipes/configs/embedding/compare.yaml"),
])
def test_the_key_value_recipes_answer_help(recipe, config):
    path = ROOT / "recipes" / f"{recipe}.py"
    helped = zygote().run([path, "--help"], cwd=ROOT, timeout=120)
    summary = ast.get_docstring(ast.parse(path.read_text())).splitlines()[0]
    assert helped.returncode == 0, helped.stderr[-2000:]
    assert helped.stdout.startswith(summary + "\n")
    assert helped.stdout.endswith(f"Every key of {config} (each one commented there) is "
                                  "overridable as key=value.\n")
    assert (ROOT / config).is_file()


def test_record_agent_demos_refuses_a_missing_run_in_one_line(tmp_path):
    refused = zygote().run([ROOT / "recipes" / "record_agent_demos.py", tmp_path / "none",
                            "--dataset", tmp_path / "data"], cwd=ROOT, timeout=120)
    assert refused.returncode == 2
    assert refused.stderr.splitlines()[-1] == (
        f"record_agent_demos.py: error: {tmp_path / 'none'} holds no config.yaml: not a "
        "ddpg_pour run directory")
    assert not (tmp_path / "data").exists()


def test_a_wrong_key_ends_the_recipe_with_its_message_not_a_traceback(tmp_path):
    refused = run_recipe(*tiny(tmp_path, tmp_path), "collector.total_framez=3", check=False)
    assert refused.returncode == 2
    assert refused.stderr.endswith("ddpg_pour.py: error: unknown config key "
                                   "'collector.total_framez' (command line); did you mean "
                                   "'collector.total_frames'?\n")
    assert "Traceback" not in refused.stderr


def test_unknown_key_is_named(tmp_path):
    with pytest.raises(ConfigError, match="collector.total_frames"):
        checked(tmp_path, "collector.total_framez=10")


def test_unknown_reward_source_names_the_valid_ones(tmp_path):
    with pytest.raises(ConfigError, match=r"\['embedding', 'joints', 'state'\], got 'pixels'"):
        checked(tmp_path, "reward.source=pixels")


@pytest.mark.parametrize("source", ["joints", "state"])
def test_ceiling_rewards_need_a_recorded_expert(tmp_path, source):
    with pytest.raises(ConfigError, match=f"reward.source={source}.*expert.video=null"):
        checked(tmp_path, f"reward.source={source}", "env.layout=random",
                f"expert.video={tmp_path}/mine.mp4")


@pytest.mark.parametrize("value", ["maybe", "1", "null"])
def test_time_feature_must_be_a_boolean(tmp_path, value):
    with pytest.raises(ConfigError, match="state.time_feature must be true or false"):
        checked(tmp_path, f"state.time_feature={value}")


def test_expert_fps_must_be_positive(tmp_path):
    demo = write_demo(tmp_path / "d", [np.zeros((13, 32, 32, 3), np.uint8)], [{"c": 0}] * 13, {})
    with pytest.raises(ConfigError, match="expert.fps must be a positive number"):
        checked(tmp_path, "env.layout=random", f"expert.video={demo / 'view0.mp4'}",
                "expert.fps=0")


def test_missing_expert_video(tmp_path):
    with pytest.raises(ExpertVideoError, match="does not exist"):
        checked(tmp_path, "env.layout=random", f"expert.video={tmp_path}/nope.mp4")


def test_unreadable_expert_video(tmp_path):
    bad = tmp_path / "garbage.mp4"
    bad.write_bytes(b"this is not a video" * 10)
    with pytest.raises(ExpertVideoError, match="garbage.mp4"):
        checked(tmp_path, "env.layout=random", f"expert.video={bad}")


def test_own_video_needs_a_random_layout(tmp_path):
    with pytest.raises(ConfigError, match="env.layout=random"):
        checked(tmp_path, f"expert.video={tmp_path}/any.mp4")


def test_embedding_of_another_image_size(tmp_path):
    path = tmp_path / "net48.pt"
    ATNet(backbone="small", image_size=48).save(path)
    with pytest.raises(ImageSizeError, match="48 px.*32 px"):
        checked(tmp_path, f"embedding.checkpoints.atnet={path}")


def test_embedding_of_another_architecture(tmp_path):
    path = tmp_path / "tcn.pt"
    TCN(backbone="small", image_size=32).save(path)
    with pytest.raises(EmbeddingMismatchError, match="holds a TCN embedding, expected ATNet"):
        checked(tmp_path, f"embedding.checkpoints.atnet={path}")


def test_the_shipped_embedding_fits_the_default_env():
    cfg = load_config(CONFIG, [], schema=DDPGConfig)
    path = embedding_source(cfg, "atnet")
    assert path == shipped_checkpoint("atnet") and path.is_file()
    net = load_embedding_net(path)
    assert net.image_size == cfg.env.image_size == 64 and net.architecture == "ATNet"
    checkpoint = read_checkpoint(path)
    assert cfg.env.policy_camera in checkpoint["cameras"] and cfg.expert.seed not in set(
        checkpoint["demo_seeds"])
    check_inputs(cfg, ["atnet"])  # the default run's checks pass with it and its ensemble
    assert path.stat().st_size < 8 * 2**20  # a few MB in the repository
    members = ensemble_sources(cfg)
    assert members == shipped_ensemble() and len(members) == 2
    for member in members:
        assert load_embedding_net(member).image_size == 64 and member.stat().st_size < 8 * 2**20
        checkpoint = read_checkpoint(member)
        assert cfg.env.policy_camera in checkpoint["cameras"]
        assert cfg.expert.seed not in set(checkpoint["demo_seeds"])


@pytest.mark.parametrize(("overrides", "members"), [
    ([], "shipped"),
    (["reward.ensemble=[]"], []),
    (["reward.ensemble=[a.pt,b.pt]"], [Path("a.pt"), Path("b.pt")]),
    (["embedding.train=true"], []),
    (["embedding.checkpoints.atnet=mine.pt"], []),
    (["reward.source=joints"], []),
    (["compare=true"], []),
    (["collector.backend=multi_sync", "collector.num_collectors=2"], "shipped"),
])
def test_the_shipped_ensemble_joins_only_the_shipped_embeddings_reward(overrides, members):
    cfg = load_config(CONFIG, overrides, schema=DDPGConfig)
    assert ensemble_sources(cfg) == (shipped_ensemble() if members == "shipped" else members)


def test_the_shipped_embedding_at_another_image_size_says_to_train_one(tmp_path):
    with pytest.raises(ImageSizeError, match="64 px.*32 px.*the shipped atnet embedding; "
                                             "embedding.train=true"):
        checked(tmp_path, "embedding.train=false")


def checkpoint_with_cameras(tmp_path: Path, cameras: dict,
                            drawn: dict | None = RENDERING) -> Path:
    """A checkpoint of an untrained net that says it saw ``cameras`` drawn as ``drawn`` (None:
    it keeps no drawing, as checkpoints made before the drawing was kept)."""
    checkpoint = {**ATNet(backbone="small", image_size=32).checkpoint(), "cameras": cameras}
    if drawn is not None:
        checkpoint["rendering"] = drawn
    torch_save(checkpoint, tmp_path / "net.pt")
    return tmp_path / "net.pt"


@pytest.mark.parametrize("drawn", [EARLIER_RENDERING, None], ids=["earlier", "kept-none"])
def test_embedding_trained_on_beads_drawn_otherwise(tmp_path, drawn):
    cameras = camera_specs(["third_person_0"])
    path = checkpoint_with_cameras(tmp_path, cameras, drawn)
    with pytest.raises(EmbeddingMismatchError, match="an earlier bead drawing"):
        checked(tmp_path, f"embedding.checkpoints.atnet={path}")
    checked(tmp_path, f"embedding.checkpoints.atnet={checkpoint_with_cameras(tmp_path, cameras)}")


def test_embedding_trained_with_another_camera_framing(tmp_path):
    old = camera_specs(["third_person_0"])
    old["third_person_0"]["fov_deg"] = 50.0
    path = checkpoint_with_cameras(tmp_path, old)
    with pytest.raises(EmbeddingMismatchError, match="another camera framing"):
        checked(tmp_path, f"embedding.checkpoints.atnet={path}")


def test_embedding_trained_without_the_policy_camera(tmp_path):
    path = checkpoint_with_cameras(tmp_path, camera_specs(["first_person", "third_person_3"]))
    with pytest.raises(EmbeddingMismatchError, match=r"\['first_person', 'third_person_3'\], "
                                                     "not on the env's policy camera"):
        checked(tmp_path, f"embedding.checkpoints.atnet={path}")
    checked(tmp_path, f"embedding.checkpoints.atnet={path}", "env.policy_camera=third_person_3")


def test_an_expert_recorded_with_other_camera_specs_is_recorded_again(tmp_path):
    cfg = load_config(CONFIG, tiny(tmp_path, tmp_path), schema=DDPGConfig)
    first = ensure_expert(cfg, set(), None)
    meta_path = Path(first.source) / "meta.json"
    stamp = os.stat(meta_path).st_mtime_ns
    ensure_expert(cfg, set(), None)
    assert os.stat(meta_path).st_mtime_ns == stamp  # an up-to-date expert is reused
    meta = json.loads(meta_path.read_text())
    camera = cfg.env.policy_camera
    assert meta["camera_specs"][camera] == camera_specs([camera])[camera]
    meta["camera_specs"][camera]["fov_deg"] = 50.0  # as the earlier framing recorded it
    meta_path.write_text(json.dumps(meta))
    ensure_expert(cfg, set(), None)
    assert json.loads(meta_path.read_text())["camera_specs"][camera] == camera_specs([camera])[
        camera]
    meta = json.loads(meta_path.read_text())
    assert meta["rendering"] == rendering()
    del meta["rendering"]  # as it was recorded before the beads were drawn larger
    meta_path.write_text(json.dumps(meta))
    ensure_expert(cfg, set(), None)
    assert json.loads(meta_path.read_text())["rendering"] == rendering()
    with pytest.raises(ConfigError, match="expert.seed=10007 is the seed of a demo"):
        ensure_expert(cfg, {10007}, None)


@pytest.mark.parametrize(("extra", "message"), [
    (["reward.source=joints"], "needs reward.source=embedding"),
    (["compare=true"], "compare=false"),
])
def test_a_reward_ensemble_needs_the_policy_cameras_embedding_reward(tmp_path, extra, message):
    member = checkpoint_with_cameras(tmp_path, camera_specs(["third_person_0"]))
    with pytest.raises(ConfigError, match=message):
        checked(tmp_path, f"reward.ensemble=[{member}]", *extra)


def test_reward_ensemble_members_are_checked_before_anything_runs(tmp_path):
    member = checkpoint_with_cameras(tmp_path, camera_specs(["third_person_0"]))
    checked(tmp_path, f"reward.ensemble=[{member}]")
    with pytest.raises(ConfigError, match="repeats"):
        checked(tmp_path, f"reward.ensemble=[{member},{member}]")
    with pytest.raises(ConfigError, match="the run's own embedding is a member already"):
        checked(tmp_path, f"reward.ensemble=[{member}]", f"embedding.checkpoints.atnet={member}")
    with pytest.raises(FileNotFoundError, match="reward.ensemble: .*nowhere.pt does not exist"):
        checked(tmp_path, f"reward.ensemble=[{tmp_path / 'nowhere.pt'}]")
    with pytest.raises(ImageSizeError, match="reward.ensemble checkpoint"):
        checked(tmp_path, f"reward.ensemble=[{shipped_checkpoint('atnet')}]")
    blind = tmp_path / "blind"
    blind.mkdir()
    path = checkpoint_with_cameras(blind, camera_specs(["first_person", "third_person_3"]))
    with pytest.raises(EmbeddingMismatchError, match="not on the env's policy camera"):
        checked(tmp_path, f"reward.ensemble=[{path}]")


@pytest.mark.parametrize(("setting", "message"), [
    ("gpu", "env.embedding_device must be cpu, cuda, cuda:N or auto .cuda when available., "
            "got 'gpu'"),
    ("meta", "env.embedding_device must be cpu, cuda, cuda:N or auto"),
    ("cuda:99", r"env.embedding_device=cuda:99 but torch sees \d+ CUDA devices here"),
])
def test_the_embedding_device_must_be_one_this_machine_has(tmp_path, setting, message):
    with pytest.raises(ConfigError, match=message):
        checked(tmp_path, f"env.embedding_device={setting}")


def test_ray_needs_the_embeddings_on_the_cpu(tmp_path):
    with pytest.raises(ConfigError, match="Ray actors that ask for no GPU"):
        checked(tmp_path, "env.embedding_device=cuda", "collector.backend=ray")


@pytest.mark.skipif(torch.cuda.is_available(), reason="a machine without CUDA")
def test_without_cuda_auto_is_the_cpu_and_cuda_an_error(tmp_path):
    checked(tmp_path, "env.embedding_device=auto")
    with pytest.raises(ConfigError, match="env.embedding_device=cuda but torch sees 0 CUDA "
                                          "devices here .torch.cuda.is_available.. is False."):
        checked(tmp_path, "env.embedding_device=cuda")


def test_embedding_train_must_be_a_boolean(tmp_path):
    with pytest.raises(ConfigError, match="embedding.train must be true or false"):
        checked(tmp_path, "embedding.train=sometimes")


def test_short_expert_video_warns_and_uses_its_last_frame(tmp_path):
    demo = write_demo(tmp_path / "short", [np.full((4, 32, 32, 3), 7, np.uint8)],
                      [{"contact": 0}] * 4, {})
    with pytest.warns(ShortExpertVideoWarning, match=f"4 frames.*{STEPS + 1}"):
        expert = checked(tmp_path, "env.layout=random", f"expert.video={demo / 'view0.mp4'}")
    assert expert.frames.shape == (4, 32, 32, 3) and expert.joint_pos is None


def test_expert_demo_with_mismatched_joints(tmp_path):
    demo = write_demo(tmp_path / "badjoints", [np.zeros((5, 32, 32, 3), np.uint8)],
                      [{"contact": 0}] * 5, {"joint_pos": np.zeros((3, 6)).tolist()})
    with pytest.raises(ExpertVideoError, match="joint_pos has 3 rows"):
        load_expert_video(demo, episode_steps=4)


def test_joint_trajectory_distance_holds_the_last_expert_state():
    agent = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 4.0]])
    expert = np.array([[0.0, 0.0], [0.0, 0.0]])
    # t=0: 0, t=1: 1, t=2 compares with expert[1]: 5
    assert joint_trajectory_distance(agent, expert) == pytest.approx(2.0)


def _episode(index: int, beads: float) -> RunEpisode:
    return RunEpisode(index, index, np.zeros((2, 6), np.float32), np.zeros((2, 6)), beads)


def test_choose_episodes_spreads_or_picks_by_outcome():
    beads = [0.0, 0.9, 0.02, 0.1, 1.0, 0.7, 0.69, 0.05, 0.8, 0.3]
    episodes = [_episode(k, b) for k, b in enumerate(beads)]
    assert [e.index for e in choose_episodes(episodes, 4)] == [0, 3, 6, 9]  # 0, 3, 6, 9 of 0..9
    # pours (>= 0.7): 1 4 5 8; near-pours (0.05 <= b < 0.7): 3 6 7 9; 0 and 2 are neither.
    # 3 of 4 are positions 0, 1.5 -> 2 (numpy rounds half to even), 3
    assert [e.index for e in choose_episodes(episodes, pours=3, near_pours=2)] == [1, 5, 8, 3, 9]
    assert [e.index for e in choose_episodes(episodes, pours=4)] == [1, 4, 5, 8]
    assert [e.index for e in choose_episodes(episodes, near_pours=1)] == [3]
    assert [e.index for e in choose_episodes(episodes, pours=1, pour_fraction=0.95)] == [4]
    with pytest.raises(ValueError, match="4 episodes with >= 0.7 of the beads in .* 5 asked"):
        choose_episodes(episodes, pours=5)
    with pytest.raises(ValueError, match="4 episodes with 0.05 to 0.7 of the beads in"):
        choose_episodes(episodes, near_pours=5)
    with pytest.raises(ValueError, match="give either count .* or pours and near_pours"):
        choose_episodes(episodes, 2, pours=1)
    with pytest.raises(ValueError, match="give either count"):
        choose_episodes(episodes)
    with pytest.raises(ValueError, match="pours must be a non-negative integer, got -1"):
        choose_episodes(episodes, pours=-1, near_pours=2)
    with pytest.raises(ValueError, match="count must be a positive integer, got 1.5"):
        choose_episodes(episodes, 1.5)


def test_agent_demos_replay_a_runs_own_episodes(shared, tmp_path):
    run_recipe(*tiny(shared, tmp_path, "run.name=ag", "reward.source=joints"))
    run = tmp_path / "ag"
    cfg, episodes = run_episodes(run)
    assert [e.index for e in episodes] == [0, 1, 2, 3]  # 4 episodes of STEPS steps, all complete
    assert [e.seed for e in episodes] == [cfg.seed + k for k in range(4)]
    assert all(e.actions.shape == (STEPS, 6) for e in episodes)

    written = record_agent_demos(run, tmp_path / "data", 2, progress=False)
    assert [p.name for p in written] == ["agent_0000", "agent_0001"]
    videos = MultiViewVideos(tmp_path / "data", "train", image_size=32)
    assert len(videos) == 2 and videos.num_views(0) == 2 and videos.length(0) == STEPS + 1
    metas = [json.loads((p / "meta.json").read_text()) for p in written]
    # the first episode is the uniformly random one (init_random_frames = STEPS): left out
    assert [m["agent_episode"] for m in metas] == [1, 3]
    assert all(m["play"] and m["play_kind"] == "agent" for m in metas)
    assert [m["cameras"][1] for m in metas] == SEEN_CAMERAS[:2]
    assert metas[0]["layout_seed"] == cfg.expert.seed and metas[0]["seed"] == cfg.seed + 1

    # the replay check bites: the same actions from another start pose leave the joint angles
    moved = replay_rollout(episodes[1].seed + 1, episodes[1].actions, ["third_person_0"],
                           layout_seed=cfg.expert.seed, image_size=32, num_beads=6)
    assert np.abs(moved.joints[:STEPS] - episodes[1].joint_pos).max() > 10 * JOINT_TOLERANCE
    # a run whose buffer no longer holds the actions it took is refused, not recorded
    tampered = tmp_path / "tampered"
    shutil.copytree(run, tampered)
    storage = next(tampered.glob("replay_buffer_*")) / "storage"
    actions = TensorDict.load_memmap(storage)["action"]
    actions[STEPS:2 * STEPS] = -actions[STEPS:2 * STEPS]  # episode 1, in place on disk
    with pytest.raises(RuntimeError, match="replaying episode 1 of .* leaves its joint angles"):
        record_agent_demos(tampered, tmp_path / "bad", 2, progress=False)
    with pytest.raises(ValueError, match="3 episodes after the random ones, 4 asked"):
        record_agent_demos(run, tmp_path / "more", 4, progress=False)
    # the beads of each episode are the run's log, and the replay reproduces them
    logged = torch.load(run / "checkpoint.pt", weights_only=True)["progress"]["episodes"]
    assert [e.beads_in_target for e in episodes] == [row["beads_in_target"] for row in logged]
    assert [m["beads_in_target"] for m in metas] == [episodes[1].beads_in_target,
                                                     episodes[3].beads_in_target]
    by_outcome = sum(e.beads_in_target >= cfg.eval.success_threshold for e in episodes[1:])
    with pytest.raises(ValueError, match=f"{by_outcome} episodes with >= 0.7 of the beads in"):
        record_agent_demos(run, tmp_path / "pours", pours=by_outcome + 1, progress=False)
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    state["progress"]["episodes"][1]["beads_in_target"] += 0.5
    torch_save(state, tampered / "checkpoint.pt")
    actions[STEPS:2 * STEPS] = -actions[STEPS:2 * STEPS]  # episode 1's actions back as they were
    with pytest.raises(RuntimeError, match="its beads in the target by 0.5"):
        record_agent_demos(tampered, tmp_path / "bad", 1, progress=False)
    # a log shorter than the buffer cannot say how the later episodes ended
    state["progress"]["episodes"] = state["progress"]["episodes"][:2]
    torch_save(state, tampered / "checkpoint.pt")
    with pytest.raises(ValueError, match="buffer holds episode 2, the checkpoint's log only 2"):
        run_episodes(tampered)
    with pytest.raises(ValueError, match="count must be a positive integer"):
        record_agent_demos(run, tmp_path / "none", 0, progress=False)
    with pytest.raises(ValueError, match="prefix must be a plain file name"):
        record_agent_demos(run, tmp_path / "none", 1, prefix="../up", progress=False)
    # another run's demos beside them, under their own prefix
    other = record_agent_demos(run, tmp_path / "data", 1, prefix="r1_agent", progress=False)
    assert [p.name for p in other] == ["r1_agent_0000"]
    assert len(MultiViewVideos(tmp_path / "data", "train", image_size=32)) == 3
    # several third-person views each, the first one round-robin as with one view
    views = record_agent_demos(run, tmp_path / "views", 2, progress=False, third_person_views=3)
    viewed = MultiViewVideos(tmp_path / "views", "train", image_size=32)
    assert [viewed.num_views(k) for k in range(2)] == [4, 4]
    view_metas = [json.loads((p / "meta.json").read_text()) for p in views]
    assert [m["cameras"] for m in view_metas] == [list(demo_cameras(SEEN_CAMERAS, k, 3))
                                                  for k in range(2)]
    assert [m["beads_in_target"] for m in view_metas] == [m["beads_in_target"] for m in metas]
    with pytest.raises(ValueError, match="third_person_views must be in 1..12, got 0"):
        record_agent_demos(run, tmp_path / "none", 1, progress=False, third_person_views=0)
    interleaved = tmp_path / "interleaved"
    interleaved.mkdir()
    cfg.collector.num_workers = 2
    OmegaConf.save(cfg, interleaved / "config.yaml")
    with pytest.raises(ValueError, match="interleaved in the buffer"):
        run_episodes(interleaved)


# -- a run directory is data; every bad input is one line before any work; saves survive kills --


def bad_files(folder: Path) -> None:
    """The files the bad inputs below name: videos and checkpoints that cannot be used, and a
    run whose checkpoint is random bytes."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "empty.mp4").write_bytes(b"")
    (folder / "garbage.mp4").write_bytes(b"this is not a video" * 10)
    (folder / "random.pt").write_bytes(np.random.default_rng(0).bytes(4096))
    torch_save({"architecture": "ATNet", "config": Payload(folder / "ran"), "state_dict": {}},
               folder / "payload.pt")
    (folder / "runs" / "planted").mkdir(parents=True)
    (folder / "runs" / "planted" / "checkpoint.pt").write_bytes(
        np.random.default_rng(1).bytes(4096))


BAD_INPUTS = [  # (overrides, what the one error line says); {in} is the folder of bad_files
    (["seed=-1"], "seed must be an integer in [0, 2**32)"),
    ([f"seed={2**32}"], "seed must be an integer in [0, 2**32)"),
    (["expert.seed=-5"], "expert.seed must be an integer in [0, 2**32)"),
    (["run.checkpoint_every_frames=0"], "run.checkpoint_every_frames must be an integer >= 1"),
    (["collector.frames_per_batch=0"], "collector.frames_per_batch must be an integer >= 1"),
    (["collector.total_frames=0"], "collector.total_frames must be an integer >= 1"),
    (["eval.episodes=0"], "eval.episodes must be >= 1 with evaluations during training"),
    (["eval.final_episodes=0"], "eval.final_episodes must be an integer >= 1"),
    (["reward.scale=-0.1"], "reward.scale must be a positive number"),
    (["run.name=../escaped_run"], "run.name must be one folder name"),
    (["run.name=/abs/path"], "run.name must be one folder name"),
    (["run.name="], "run.name must be one folder name"),
    (["env.layout=random", "expert.video={in}/missing.mp4"], "{in}/missing.mp4"),
    (["env.layout=random", "expert.video={in}/empty.mp4"], "{in}/empty.mp4"),
    (["env.layout=random", "expert.video={in}/garbage.mp4"], "{in}/garbage.mp4"),
    (["embedding.checkpoints.atnet={in}/missing.pt"],
     "embedding.checkpoints.atnet={in}/missing.pt does not exist"),
    (["embedding.checkpoints.atnet={in}/random.pt"], "{in}/random.pt is not a readable"),
    (["embedding.checkpoints.atnet={in}/payload.pt"], "{in}/payload.pt is not a readable"),
    (["run.name=planted"], "{in}/runs/planted/checkpoint.pt is not a readable"),
]


# Refused by a fresh interpreter, not a fork: a planted pickle that nothing runs is a claim about
# the process, and one value checks the exit status a shell sees.
FRESH = {"seed=-1", "embedding.checkpoints.atnet={in}/payload.pt", "run.name=planted"}


@pytest.mark.parametrize(("overrides", "message"), BAD_INPUTS,
                         ids=[" ".join(o) for o, _ in BAD_INPUTS])
def test_a_bad_input_is_one_error_line_before_anything_is_written(tmp_path, overrides, message):
    folder = tmp_path / "in"
    bad_files(folder)
    before = snapshot(tmp_path)
    fresh = " ".join(overrides) in FRESH
    overrides = [o.replace("{in}", str(folder)) for o in overrides]
    refused = run_recipe(*tiny(tmp_path / "shared", folder / "runs", *overrides), check=False,
                         fresh=fresh)
    errors = [line for line in refused.stderr.splitlines() if "error" in line.lower()]
    assert refused.returncode == 2, refused.stderr[-3000:]
    assert errors == [f"ddpg_pour.py: error: {errors[0].split(': error: ', 1)[1]}"]
    assert message.replace("{in}", str(folder)) in errors[0] and refused.stderr.endswith("\n")
    assert "Traceback" not in refused.stderr and "weights_only=False" not in refused.stderr
    assert snapshot(tmp_path) == before  # no run, demo, expert or embedding was written
    assert not (folder / "ran").exists()  # the pickled payload never ran


def test_a_planted_pickle_in_a_run_directory_stops_the_resume_and_never_runs(shared, tmp_path):
    """TorchRL's loads unpickles prefetch.pkl, tensordict's memmap loader other.pickle: a run
    directory from someone else is refused where it holds one, and where checkpoint.pt names a
    buffer outside it, before any work and leaving it as it was."""
    frames = ("reward.source=joints", "eval.every_frames=0")
    run_recipe(*tiny(shared, tmp_path, "run.name=shared_run", *frames,
                     f"collector.total_frames={2 * STEPS}"))
    run = tmp_path / "shared_run"
    state = load_training_state(run / "checkpoint.pt")
    planted = run / state["replay_buffer"] / "prefetch.pkl"
    planted.write_bytes(pickle.dumps(Payload(tmp_path / "ran")))
    before = snapshot(tmp_path)
    refused = run_recipe(*tiny(shared, tmp_path, "run.name=shared_run", *frames), check=False)
    assert refused.returncode == 2
    assert refused.stderr.splitlines()[-1].startswith(f"ddpg_pour.py: error: {planted}: not a "
                                                      "data file")
    assert snapshot(tmp_path) == before and not (tmp_path / "ran").exists()
    with pytest.raises(UnsafeDataError, match=f"{planted}: not a data file"):
        run_episodes(run)  # agent demos read the same directory
    planted.unlink()
    other = run / state["replay_buffer"] / "storage" / "other.pickle"  # tensordict's sidecar
    other.write_bytes(pickle.dumps(Payload(tmp_path / "ran")))
    with pytest.raises(UnsafeDataError, match=f"{other}: not a data file"):
        run_episodes(run)
    assert not (tmp_path / "ran").exists()
    other.unlink()
    elsewhere = tmp_path / "elsewhere"  # a complete buffer, outside the run directory
    shutil.copytree(run / state["replay_buffer"], elsewhere)
    torch_save({**state, "replay_buffer": str(elsewhere)}, run / "checkpoint.pt")
    refused = run_recipe(*tiny(shared, tmp_path, "run.name=shared_run", *frames), check=False)
    assert refused.returncode == 2 and refused.stderr.splitlines()[-1].startswith(
        f"ddpg_pour.py: error: {elsewhere} is not a directory inside {run}")


def saving(run: Path) -> set[str]:
    """A partial buffer directory or a temp checkpoint file: what a save under way shows."""
    try:
        return {p.name for p in run.iterdir()
                if p.name.startswith((".replay_buffer_", ".checkpoint."))}
    except FileNotFoundError:
        return set()


def test_a_run_killed_at_random_instants_of_its_checkpointing_resumes_to_the_same_numbers(
        shared, tmp_path):
    """SIGKILL while a checkpoint is being written (its buffer directory or its file), then
    start again: the run ends as the uninterrupted one, and what the kills left is gone."""
    budget = ("reward.source=joints", "eval.every_frames=0",
              f"collector.total_frames={8 * STEPS}", f"run.checkpoint_every_frames={STEPS}")
    run_recipe(*tiny(shared, tmp_path, "run.name=whole", *budget))
    run = tmp_path / "killed"
    command = [RECIPE, *tiny(shared, tmp_path, "run.name=killed", *budget)]
    rng, kills = random.Random(0), 0
    # in turn while the buffer directory is written, and while the checkpoint file is
    for phase, longest in [(".replay_buffer_", 0.05), (".checkpoint.", 0.01)] * 3:
        process = zygote().start(command, cwd=ROOT)
        deadline = time.monotonic() + 300
        left = saving(run)  # by the last kill, until the run's start removes them
        while process.poll() is None and time.monotonic() < deadline and (
                left & saving(run) or not any(n.startswith(phase) for n in saving(run))):
            time.sleep(0.001)
        time.sleep(rng.uniform(0.0, longest))
        process.kill()
        ended = process.wait()
        assert ended.returncode in (0, -signal.SIGKILL), \
            "a start after a kill failed: " + ended.stderr[-3000:]
        kills += ended.returncode == -signal.SIGKILL
    assert kills >= 5, "the run ended before it could be killed while saving"
    run_recipe(*tiny(shared, tmp_path, "run.name=killed", *budget))
    assert eval_numbers(run) == eval_numbers(tmp_path / "whole")
    assert not [p.name for p in run.iterdir() if p.name.startswith(".")]
    assert [p.name for p in run.glob("replay_buffer_*")] == [
        load_training_state(run / "checkpoint.pt")["replay_buffer"]]


def test_pour_found_reads_every_members_evaluations_and_the_final_one():
    from atnet_rl.ddpg_recipe.report import pour_found

    none = {"success_rate": 0.0, "evaluations": [
        {"success_rate": 0.0, "member0_success_rate": 0.0, "member1_success_rate": 0.0}]}
    assert not pour_found(none)
    assert pour_found({**none, "success_rate": 0.1})
    other = {"success_rate": 0.0, "member0_success_rate": 0.0, "member1_success_rate": 0.2}
    assert pour_found({**none, "evaluations": [*none["evaluations"], other]})
    assert not pour_found({"success_rate": 0.0, "evaluations": []})
