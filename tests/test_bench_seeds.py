"""recipes/bench_seeds.py: what it reads from constructed runs (exact numbers), its outputs, and
its argument checks. The end-to-end runs of the recipe are in test_ddpg_recipe.py, which has the
tiny setup."""

import json
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))

import bench_seeds  # noqa: E402

from atnet_rl.config import ConfigError  # noqa: E402


def write_run(run_dir: Path, seed: int, beads: list[float], evaluations: list[dict],
              population: int = 1, actor: str = "last") -> Path:
    """A finished run's files as recipes/ddpg_pour.py writes them (the keys bench_seeds reads)."""
    run_dir.mkdir(parents=True)
    success = sum(b >= 0.7 for b in beads) / len(beads)
    (run_dir / "eval.json").write_text(json.dumps({
        "episodes": len(beads), "beads_in_target": beads, "success_rate": success,
        "mean_beads_in_target": sum(beads) / len(beads), "mean_return": -40.0, "actor": actor,
        "frames": 4000, "population": population, "evaluations": evaluations,
    }))
    OmegaConf.save(OmegaConf.create({"seed": seed, "eval": {"episodes": 4}}),
                   run_dir / "config.yaml")
    (run_dir / "throughput.json").write_text(json.dumps(
        {"collect_s": 100.0, "learning_s": 50.0, "eval_s": 10.5, "refresh_s": 0.0,
         "collector_start_s": 0.0, "eval_worker_s": 999.0}))
    return run_dir


def row(frames: int, success: float, beads: float, **extra) -> dict:
    return {"frames": frames, "success_rate": success, "mean_beads_in_target": beads, **extra}


def two_members(frames: int, member: int, rates: tuple[float, float]) -> dict:
    rows = {f"member{k}_success_rate": rate for k, rate in enumerate(rates)}
    return row(frames, rates[member], 0.5, member=member, **rows)


def test_a_run_is_read_exactly(tmp_path):
    run = write_run(tmp_path / "a_s3", 3, [0.9, 0.8, 0.2, 1.0],
                    [row(2000, 0.25, 0.3), row(4000, 1.0, 0.9)], actor="best (at 4000)")
    got = bench_seeds.summarize_run(run, target=0.75)
    assert (got.seed, got.frames, got.population, got.eval_episodes) == (3, 4000, 1, 4)
    assert (got.successes, got.episodes, got.met) == (3, 4, True)
    assert got.mean_beads == pytest.approx(0.725) and got.beads_range == (0.2, 1.0)
    assert got.first_at == 4000 and got.actor == "best (at 4000)"
    assert got.ddpg_seconds == pytest.approx(160.5)  # the background process's time not added
    assert bench_seeds.summarize_run(run, target=0.8).met is False  # 3 of 4 < 0.8


def test_first_at_counts_any_member_and_the_curve_the_best_scoring_one(tmp_path):
    # at 2000 member 1 pours 3 of 4 but member 0 scored best: "first at" is 2000 all the same
    evaluations = [two_members(2000, 0, (0.0, 0.75)), two_members(4000, 1, (0.25, 1.0))]
    run = write_run(tmp_path / "p_s0", 0, [1.0] * 4, evaluations, population=2)
    got = bench_seeds.summarize_run(run, target=0.75)
    assert got.first_at == 2000
    assert [e["success_rate"] for e in got.evaluations] == [0.0, 1.0]
    assert [e["best_member"] for e in got.evaluations] == [0, 1]
    assert [e["member_success_rates"] for e in got.evaluations] == [[0.0, 0.75], [0.25, 1.0]]
    table = bench_seeds.markdown_table([got], target=0.75)
    assert "| p_s0 | 0 | 4000 | 0/3 1/4 | 2000 | **4/4**" in table
    never = write_run(tmp_path / "p_s1", 1, [0.0] * 4, [two_members(2000, 0, (0.5, 0.5))],
                      population=2)
    assert bench_seeds.summarize_run(never, target=0.75).first_at is None


def test_the_table_and_outputs_say_on_how_many_seeds_the_target_was_met(tmp_path):
    runs = [write_run(tmp_path / "r_s0", 0, [1.0, 1.0, 0.9, 0.8], [row(2000, 0.5, 0.6)]),
            write_run(tmp_path / "r_s1", 1, [0.0, 0.1, 0.9, 0.8], [row(2000, 0.0, 0.1)])]
    result = bench_seeds.main(["--runs", *map(str, runs), "--out", str(tmp_path / "out")])
    lines = result["table"].splitlines()
    assert lines[2] == ("| r_s0 | 0 | 4000 | 2 | never | **4/4** (0.93, 0.80-1.00; -40.0) | last "
                        "| 2 min 40 s |")
    assert lines[3].startswith("| r_s1 | 1 | 4000 | 0 | never | 2/4 (0.45, 0.00-0.90; -40.0) |")
    assert lines[-1] == "Target (final success rate >= 0.8): met on 1 of 2 seeds (0)."
    out = tmp_path / "out"
    assert (out / "seeds.md").read_text() == result["table"]
    assert [r["seed"] for r in json.loads((out / "seeds.json").read_text())] == [0, 1]
    assert (out / "seeds.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_runs_of_other_settings_on_one_seed_are_told_apart(tmp_path):
    a = write_run(tmp_path / "x7", 0, [1.0] * 4, [row(2000, 1.0, 1.0)])
    b = write_run(tmp_path / "user", 0, [0.0] * 4, [row(2000, 0.0, 0.0)])
    runs = [bench_seeds.summarize_run(r, target=0.8) for r in (a, b)]
    assert bench_seeds.curve_labels(runs) == ["x7 (seed 0)", "user (seed 0)"]
    assert bench_seeds.curve_labels(runs[:1]) == ["seed 0"]
    table = bench_seeds.markdown_table(runs, target=0.8)
    assert table.splitlines()[-1] == ("Target (final success rate >= 0.8): met on 1 of 2 runs "
                                      "(x7 (seed 0)).")


def test_the_actor_each_keep_tolerance_keeps_is_replayed_from_the_evaluations(tmp_path):
    def scored(frames, member, rates, ret):
        return {**two_members(frames, member, rates), "mean_return": ret}
    evaluations = [scored(2000, 0, (0.75, 0.0), -50.0),   # the best return
                   scored(4000, 1, (0.25, 1.0), -50.4),   # within 1% of it
                   scored(6000, 0, (0.0, 0.0), -60.0)]
    run = write_run(tmp_path / "k_s0", 0, [1.0] * 4, evaluations, population=2)
    got = bench_seeds.summarize_run(run, target=0.75, tolerances=[0.0, 0.01, 0.005])
    assert got.kept_by == {0.0: (2000, 0, 3), 0.01: (4000, 1, 4), 0.005: (2000, 0, 3)}
    table = bench_seeds.markdown_table([got], 0.75, [0.0, 0.01])
    assert table.splitlines()[0].endswith(" kept at keep_tolerance=0 | kept at "
                                          "keep_tolerance=0.01 |")
    assert table.splitlines()[2].endswith(" | 2000 / 0 / 3 | 4000 / 1 / 4 |")


def test_an_unfinished_run_is_named(tmp_path):
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "config.yaml").write_text("seed: 0\n")
    with pytest.raises(FileNotFoundError, match="eval.json is missing"):
        bench_seeds.summarize_run(tmp_path / "half")


@pytest.mark.parametrize("argv, message", [
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--target", "1.5"], "--target is a success rate"),
    (["--runs", "x", "--", "seed=1"], "overrides would not apply"),
    (["--keep-tolerance", "1"], "--keep-tolerance takes fractions in [0, 1)"),
])
def test_bad_arguments_are_refused(argv, message, capsys):
    with pytest.raises(SystemExit):
        bench_seeds.parse_args(argv)
    assert message in capsys.readouterr().err


def test_an_unknown_override_stops_before_any_run(tmp_path):
    with pytest.raises(ConfigError, match="nope"):
        bench_seeds.main(["--seeds", "0", "--out", str(tmp_path), "--", "nope.key=1"])
    assert not (tmp_path / "seeds.md").exists()
