"""recipes/bench_speed.py --runs: the frames and DDPG time it reads from a constructed run (exact
numbers), the bare env's step on a real pour world, its refusal of what is not a finished run."""

import json
import re
import sys
from pathlib import Path

from forked import zygote
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))

import bench_speed  # noqa: E402

from atnet_rl.ddpg_recipe.report import ddpg_stage_seconds  # noqa: E402


def write_run(run_dir: Path) -> Path:
    """A finished two-member run's files with the keys --runs reads."""
    run_dir.mkdir(parents=True)
    OmegaConf.save(OmegaConf.create({
        "env": {"image_size": 16, "policy_camera": "third_person_0", "num_beads": 2,
                "max_episode_steps": 5},
        "eval": {"episodes": 3, "final_episodes": 4}}), run_dir / "config.yaml")
    (run_dir / "eval.json").write_text(json.dumps(
        {"frames": 100, "population": 2, "evaluations": [{"frames": 50}, {"frames": 100}]}))
    (run_dir / "throughput.json").write_text(json.dumps(
        {"collect_s": 10.0, "learning_s": 5.0, "eval_s": 1.5, "collector_start_s": 0.5,
         "eval_worker_s": 99.0}))
    return run_dir


def test_a_runs_frames_and_ddpg_time_are_read_exactly(tmp_path):
    run = write_run(tmp_path / "r")
    cfg = OmegaConf.load(run / "config.yaml")
    summary = json.loads((run / "eval.json").read_text())
    # 100 training frames, 2 evaluations x 2 members x 3 episodes + 4 final, 5 steps each
    assert bench_speed.run_frames(cfg, summary) == 100 + (2 * 2 * 3 + 4) * 5
    times = json.loads((run / "throughput.json").read_text())
    assert ddpg_stage_seconds(times) == 17.0  # the background process's time not added


def test_the_bare_env_step_is_timed_on_a_real_pour_world():
    step = bench_speed.bare_step_ms(16, "third_person_0", 2, episode_steps=3, episodes=1)
    assert 0 < step < 10_000


def test_runs_prints_the_ratio_and_refuses_an_unfinished_run(tmp_path):
    run = write_run(tmp_path / "done")
    (tmp_path / "half").mkdir()
    script = str(ROOT / "recipes" / "bench_speed.py")
    done = zygote().run([script, "--runs", run, "--env-episodes", "1"])
    assert done.returncode == 0, done.stderr
    line = next(row for row in done.stdout.splitlines() if str(run) in row)
    assert f" {100 + 16 * 5} " in line and "17 s" in line and "ms a step" in line
    half = zygote().run([script, "--runs", tmp_path / "half"])
    assert half.returncode == 2 and half.stdout == ""
    assert half.stderr.strip() == (
        f"bench_speed.py: error: {tmp_path / 'half'} has no config.yaml, eval.json, "
        "throughput.json: not a finished DDPG run")


def test_no_lever_is_a_usage_error():
    got = zygote().run([ROOT / "recipes" / "bench_speed.py"])
    assert got.returncode == 2 and "pick at least one of" in got.stderr


def test_learner_times_the_configs_updates_and_the_variants(shared, capsys):
    from test_ddpg_recipe import STEPS, tiny

    trained = shared / "emb" / "ddpg_pour_atnet_32px_seed0" / "best.pt"
    overrides = tiny(shared, shared / "runs", f"embedding.checkpoints.atnet={trained}")
    bench_speed.bench_learner(overrides, rounds=1, batches=2, clock="cpu",
                              variant=["optim.utd_ratio=0.25", "buffer.batch_size=16"])
    rows = re.findall(r"(\d+) updates of +(\d+) a batch +([\d.]+) ms an update +([\d.]+) ms a "
                      r"frame +([\d.]+)x", capsys.readouterr().out)
    # the tiny run's 12-frame batches: 0.5 x 12 = 6 updates of 8, then 3 of 16
    assert [row[:2] for row in rows] == [(str(STEPS // 2), "8"), (str(STEPS // 4), "16")]
    assert all(float(row[2]) > 0 and float(row[3]) > 0 for row in rows)
    assert rows[0][4] == "1.00"
