"""What a DDPG run leaves for a person: eval.json, curves (PNG), the video, throughput, the report.

- ``eval.json``: the final evaluation (:meth:`EvaluationResult.summary`) plus the run's facts and
  every evaluation during training.
- ``evaluations.csv`` and ``eval_curve.png``: success rate and mean beads in the target of each
  evaluation during training, against frames (the csv: every number of each evaluation).
- ``reward_curve.png``: the paper's Fig. 5 (accumulated reward per training episode).
- ``throughput.json``: env frames per second (collection alone, and with learning) and the wall
  time of the collectors' start, collection, learning and evaluation.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from atnet_rl import viz
from atnet_rl.agents.ddpg import EVALUATION_KEYS, Progress
from atnet_rl.agents.expert_video import ExpertVideo
from atnet_rl.agents.policy_evaluation import EvaluationResult, write_side_by_side_video
from atnet_rl.agents.population import Population
from atnet_rl.agents.throughput import StageTimer, format_seconds
from atnet_rl.files import atomic_open, write_json

EVALUATION_COLUMNS = ("frames", *EVALUATION_KEYS)
LABELS = {"ATNet": "AT-Net", "TCN": "TCN"}  # EmbeddingNet.architecture -> the name in reports


# The learner's wall time in the DDPG stage (throughput.json keys); the background process's own
# time (eval_worker_s, collect_worker_s) overlaps it.
DDPG_STAGE_KEYS = ("collect_s", "learning_s", "eval_s", "collector_start_s")


def ddpg_stage_seconds(times: dict[str, float]) -> float:
    """The DDPG stage's wall seconds from a run's ``throughput.json``."""
    return sum(times.get(key, 0.0) for key in DDPG_STAGE_KEYS)


def throughput(timer: StageTimer, frames: int) -> dict[str, float]:
    """Frames per second and where the DDPG time went (seconds, over all resumes); collection
    includes pushing the policy weights to the collectors, and ``collector_start_s`` is the
    time to build the collectors (processes, a Ray cluster, the workers' envs); ``eval_s`` is
    the time the learner spent on the evaluations during training (with ``eval.background``
    waiting for them) and the final one, ``eval_worker_s`` the background process's time on
    them. With ``collector.backend=pipelined`` collection is the learner's wait for batches and
    ``collect_worker_s`` the collector process's time on them, of which the env frames per
    second are counted."""
    s = timer.seconds
    collect, learning = s.get("collect", 0.0), s.get("learning", 0.0)
    worker = s.get("collect_worker", 0.0)
    return {
        "frames": frames,
        "collect_s": collect,
        "learning_s": learning,
        "eval_s": s.get("eval", 0.0),
        "eval_worker_s": s.get("eval_worker", 0.0),
        "collector_start_s": s.get("collector_start", 0.0),
        "collect_worker_s": worker,
        "env_frames_per_second": frames / (worker or collect) if collect else 0.0,
        "frames_per_second_with_learning": frames / (collect + learning) if collect else 0.0,
    }


def run_summary(result: EvaluationResult, actor: str, progress: Progress,
                population: Population, *, architecture: str, reward_source: str,
                embedding_checkpoint: Path, expert: ExpertVideo) -> dict[str, Any]:
    """``eval.json``: the final evaluation ``result`` of ``actor`` (which actor it was) and the
    run's facts: its embedding's ``architecture`` (``EmbeddingNet.architecture``), reward,
    expert, counts and every evaluation during training."""
    return {
        **result.summary(), "architecture": LABELS[architecture], "reward_source": reward_source,
        "actor": actor, "embedding_checkpoint": str(embedding_checkpoint),
        "expert_video": str(expert.source), "expert_frames": expert.report,
        "frames": progress.frames, "updates": population.learners[0].updates,
        "population": population.size, "train_episodes": len(progress.episodes),
        "evaluations": progress.evaluations,
    }


def write_run_outputs(
    run_dir: Path,
    summary: dict[str, Any],
    progress: Progress,
    timer: StageTimer,
    frames: np.ndarray | None,
    expert: ExpertVideo,
    reward_window: int,
    video_fps: float,
) -> dict[str, Path | dict[str, float]]:
    """Writes every output of one run (see the module docstring); returns their paths."""
    label = f"{summary['architecture']} / {summary['reward_source']} reward"
    outputs: dict[str, Any] = {
        "run_dir": run_dir, "eval": write_json(run_dir / "eval.json", summary, default=str)}
    outputs["metrics"] = run_dir / "metrics.csv"
    outputs["checkpoint"] = run_dir / "checkpoint.pt"
    if progress.evaluations:
        with atomic_open(run_dir / "evaluations.csv", newline="") as file:
            members = dict.fromkeys(k for e in progress.evaluations for k in e
                                    if k not in EVALUATION_COLUMNS)
            writer = csv.DictWriter(file, [*EVALUATION_COLUMNS, *members])
            writer.writeheader()
            writer.writerows(progress.evaluations)
        outputs["evaluations"] = run_dir / "evaluations.csv"
        outputs["eval_curve"] = viz.evaluation_curve_figure(
            {label: progress.evaluations}, run_dir / "eval_curve.png",
            title="DDPG on the pour world: deterministic evaluations during training")
    rewards = [e["reward"] for e in progress.episodes]
    if rewards:
        outputs["reward_curve"] = viz.reward_curve_figure(
            {label: rewards}, run_dir / "reward_curve.png", window=reward_window,
            title=f"DDPG on the pour world ({label})")
    if frames is not None:
        outputs["video"] = write_side_by_side_video(
            frames, expert.frames, run_dir / "eval_side_by_side.mp4", fps=video_fps)
    outputs["throughput"] = throughput(timer, progress.frames)
    write_json(run_dir / "throughput.json", outputs["throughput"])
    return outputs


def write_comparison(base: Path, runs: dict[str, dict[str, Any]], window: int) -> dict[str, Path]:
    """Both reward curves (Fig. 5) and both evaluation curves on one figure each, both eval.json
    side by side (markdown and JSON)."""
    table = {r["summary"]["architecture"]: r["summary"] for r in runs.values()}
    curves = {name: [e["reward"] for e in r["episodes"]]
              for name, r in zip(table, runs.values(), strict=True)}
    figure = viz.reward_curve_figure(
        {k: v for k, v in curves.items() if v}, base / "reward_curves.png", window=window,
        title="DDPG accumulated reward: AT-Net vs TCN (same seed, budget, expert video)")
    evaluations = {k: s["evaluations"] for k, s in table.items() if s["evaluations"]}
    outputs = {"figure": figure}
    if evaluations:
        outputs["eval_figure"] = viz.evaluation_curve_figure(
            evaluations, base / "eval_curves.png", title="Deterministic evaluations: AT-Net vs TCN")
    outputs["json"] = write_json(base / "comparison.json", table, default=str)
    rows = [
        ("success rate (>= threshold)", "success_rate", "{:.2f}"),
        ("mean beads in target", "mean_beads_in_target", "{:.3f}"),
        ("mean return", "mean_return", "{:.3f}"),
        ("mean joint distance to expert (rad)", "mean_joint_distance", "{:.3f}"),
        ("training frames", "frames", "{}"),
    ]
    names = list(table)
    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for text, key, fmt in rows:
        cells = ["n/a" if table[n][key] is None else fmt.format(table[n][key]) for n in names]
        lines.append(f"| {text} | " + " | ".join(cells) + " |")
    last = [f"{np.mean(curves[n][-window:]):.3f}" if curves[n] else "n/a" for n in names]
    lines.append("| last moving-average train reward | " + " | ".join(last) + " |")
    with atomic_open(base / "comparison.md") as file:
        file.write("\n".join(lines) + "\n")
    outputs["markdown"] = base / "comparison.md"
    return outputs


def pour_found(summary: dict[str, Any]) -> bool:
    """Whether any evaluation of the run (any member's, during training, or the final one) had
    a successful pour: a run without one has not found the task, whatever its return says."""
    rates = [value for row in summary["evaluations"] for key, value in row.items()
             if key.endswith("success_rate")]
    return max([summary["success_rate"], *rates]) > 0


def print_report(result: dict[str, Any]) -> None:
    """Where the results are, the numbers, and where the time went."""
    print("\n== ddpg_pour ==")
    for stage, seconds in result["stages"].items():
        print(f"  stage {stage:<18} {format_seconds(seconds)}")
    print(f"  total               {format_seconds(result['wall_time_s'])}")
    for run in result["runs"].values():
        s, t = run["summary"], run["throughput"]
        print(f"\n[{s['architecture']}, reward.source={s['reward_source']}] {run['run_dir']}")
        print(f"  final eval ({s['episodes']} episodes, {s['actor']} actor): success rate "
              f"{s['success_rate']:.2f}, beads in target {s['mean_beads_in_target']:.2f}, "
              f"mean return {s['mean_return']:.3f}, joint distance {s['mean_joint_distance']}")
        if not pour_found(s):
            print(f"  no pour found: no episode of its {len(s['evaluations']) + 1} evaluations "
                  f"put {s['success_threshold']:.0%} of the beads in the target; this seed did "
                  "not find the task (docs/quickstart.md#troubleshooting)")
        print(f"  throughput: {t['env_frames_per_second']:.1f} env frames/s "
              f"({t['frames_per_second_with_learning']:.1f} with learning); collector start "
              f"{format_seconds(t['collector_start_s'])}, collection "
              f"{format_seconds(t['collect_s'])}"
              + (f" (+ {format_seconds(t['collect_worker_s'])} in the collector process)"
                 if t["collect_worker_s"] else "")
              + f", learning {format_seconds(t['learning_s'])}, "
              f"evaluation {format_seconds(t['eval_s'])}"
              + (f" (+ {format_seconds(t['eval_worker_s'])} in the background)"
                 if t["eval_worker_s"] else ""))
        for key in ("eval", "eval_curve", "reward_curve", "video", "metrics", "checkpoint"):
            if key in run:
                print(f"  {key:<13} {run[key]}")
    if "comparison" in result:
        print("\ncomparison: " + ", ".join(str(p) for p in result["comparison"].values()))
    peak = result["peak_memory"]
    print(f"\npeak memory: {peak['self'] / 2**30:.2f} GiB (this process), "
          f"{peak['largest_child'] / 2**30:.2f} GiB (largest child process)")
