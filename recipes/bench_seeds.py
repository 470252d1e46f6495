"""Benchmark: does the DDPG recipe pour on every seed? Its runs of several seeds side by side.

The DDPG targets are stated per seed ("at least 8 of 10 held-out pours on each of 3 seeds"),
so one run says little. This runs ``recipes/ddpg_pour.py`` once per seed with the same
overrides (run names ``<name>_s<seed>``; a finished run whose config is the one asked for is
reused, an unfinished one resumes, exactly, from its checkpoint), then reads each run's
``eval.json``, ``config.yaml`` and ``throughput.json`` and reports, per seed:

- each evaluation during training: every population member's successes (the table), and the
  success rate and mean beads in the target per episode of the best-scoring member, the one
  the kept-actor rule sees (the figure);
- ``first at``: the first evaluation at which any population member reached ``--target``;
- the final evaluation on held-out start poses of the kept actor: successes, mean beads (and
  the range over episodes), which actor was kept and its return;
- the DDPG stages' time (collection, learning, the learner's evaluation time and waits);
- with ``--keep-tolerance T``: which actor ``eval.keep_tolerance=T`` keeps, replayed from the
  run's evaluations (the rule changes nothing of the training), and its evaluation's successes.

and whether every seed met the target (final success rate >= ``--target``). Written to
``runs/bench_seeds/<name>/``: ``seeds.md`` (the table), ``seeds.json`` (every number) and
``seeds.png`` (each seed's evaluation curves, the held-out result as a star).

Runs side by side (``--jobs 2``) share the cores, so their times say little; time one run alone
with ``/usr/bin/time`` for a wall time.

Usage:
    python recipes/bench_seeds.py --seeds 0 1 2                                # the default run
    python recipes/bench_seeds.py --seeds 0 1 2 --name joints -- reward.source=joints
    python recipes/bench_seeds.py --runs runs/ddpg_pour/default runs/ddpg_pour/seed1  # report only
    python recipes/bench_seeds.py --runs runs/ddpg_pour/default --keep-tolerance 0 0.01
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf
from tqdm import tqdm

from atnet_rl import viz
from atnet_rl.agents import BestActor
from atnet_rl.config import load_config, to_dict
from atnet_rl.ddpg_recipe.report import ddpg_stage_seconds
from atnet_rl.files import atomic_open, write_json

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ddpg_pour.py"
CONFIG = ROOT / "recipes" / "configs" / "ddpg_pour.yaml"
LOG_TAIL = 3000  # characters of a failed run's log in the error


@dataclass
class SeedRun:
    """What one run of the recipe reached (see the module docstring)."""

    run: str
    seed: int
    frames: int
    population: int
    eval_episodes: int
    # frames, success_rate and mean_beads_in_target (the best-scoring member's), best_member,
    # member_success_rates (every member's)
    evaluations: list[dict[str, Any]]
    first_at: int | None  # frames of the first evaluation where any member reached the target
    successes: int
    episodes: int
    mean_beads: float
    beads_range: tuple[float, float]
    actor: str
    mean_return: float
    ddpg_seconds: float
    met: bool
    # keep_tolerance -> (frames, member, that evaluation's successes of the member) it keeps
    kept_by: dict[float, tuple[int, int, int]] = field(default_factory=dict)


def member_successes(row: dict[str, Any], population: int) -> list[float]:
    """Each population member's success rate in an evaluation row of ``eval.json``."""
    if population == 1:
        return [float(row["success_rate"])]
    return [float(row[f"member{k}_success_rate"]) for k in range(population)]


def kept_by(rows: Sequence[dict[str, Any]], tolerance: float, episodes: int,
            population: int) -> tuple[int, int, int]:
    """The actor ``eval.keep_tolerance=tolerance`` keeps of a run whose evaluations (``eval.json``
    rows) are ``rows``: each row's best member is offered as the recipe offers it; returns its
    frames, member and successes in that evaluation."""
    best, rates = BestActor(tolerance), {}
    for row in rows:
        member = int(row.get("member", 0))
        best.offer({}, float(row["mean_return"]), int(row["frames"]), member)
        rates[int(row["frames"]), member] = member_successes(row, population)[member]
    return best.frames, best.member, round(rates[best.frames, best.member] * episodes)


def summarize_run(run_dir: str | Path, target: float = 0.8,
                  tolerances: Sequence[float] = ()) -> SeedRun:
    """Reads a finished run of ``recipes/ddpg_pour.py``; raises FileNotFoundError naming the
    missing file when the run has not finished."""
    run_dir = Path(run_dir)
    for name in ("eval.json", "config.yaml"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"{run_dir / name} is missing: is {run_dir} a finished run "
                                    "of recipes/ddpg_pour.py?")
    summary = json.loads((run_dir / "eval.json").read_text())
    cfg = OmegaConf.load(run_dir / "config.yaml")
    population = int(summary.get("population", 1))
    evaluations = [{"frames": int(row["frames"]), "success_rate": float(row["success_rate"]),
                    "mean_beads_in_target": float(row["mean_beads_in_target"]),
                    "best_member": int(row.get("member", 0)),
                    "member_success_rates": member_successes(row, population)}
                   for row in summary["evaluations"]]
    first_at = next((e["frames"] for e in evaluations
                     if max(e["member_success_rates"]) >= target), None)
    beads = [float(b) for b in summary["beads_in_target"]]
    seconds = 0.0
    if (run_dir / "throughput.json").is_file():
        times = json.loads((run_dir / "throughput.json").read_text())
        seconds = ddpg_stage_seconds(times)
    return SeedRun(
        run=str(run_dir), seed=int(cfg.seed), frames=int(summary["frames"]),
        population=population, eval_episodes=int(cfg.eval.episodes), evaluations=evaluations,
        first_at=first_at,
        successes=round(summary["success_rate"] * summary["episodes"]),
        episodes=int(summary["episodes"]), mean_beads=float(summary["mean_beads_in_target"]),
        beads_range=(min(beads), max(beads)), actor=str(summary["actor"]),
        mean_return=float(summary["mean_return"]), ddpg_seconds=seconds,
        met=summary["success_rate"] >= target,
        kept_by={t: kept_by(summary["evaluations"], t, int(cfg.eval.episodes), population)
                 for t in tolerances if summary["evaluations"]},
    )


def markdown_table(runs: Sequence[SeedRun], target: float,
                   tolerances: Sequence[float] = ()) -> str:
    """One row per run (and per ``tolerances`` a column: the actor it keeps, frames / member /
    that evaluation's successes) and a last line that says on how many seeds the target was
    met."""
    lines = [
        f"| run | seed | frames | successes per evaluation (member 0 / member 1 / ...) | first "
        f"at (any member >= {target:g}) | final: successes (mean beads, range; return) | kept "
        "actor | DDPG time |" + "".join(f" kept at keep_tolerance={t:g} |" for t in tolerances),
        "|---|---|---|---|---|---|---|---|" + "---|" * len(tolerances),
    ]
    for r in runs:
        per_eval = " ".join("/".join(f"{round(rate * r.eval_episodes):d}"
                                     for rate in e["member_success_rates"])
                            for e in r.evaluations) or "-"
        first = f"{r.first_at}" if r.first_at is not None else "never"
        final = (f"{'**' if r.met else ''}{r.successes}/{r.episodes}{'**' if r.met else ''} "
                 f"({r.mean_beads:.2f}, {r.beads_range[0]:.2f}-{r.beads_range[1]:.2f}; "
                 f"{r.mean_return:.1f})")
        minutes, seconds = divmod(round(r.ddpg_seconds), 60)
        lines.append(f"| {Path(r.run).name} | {r.seed} | {r.frames} | {per_eval} | {first} | "
                     f"{final} | {r.actor} | {minutes} min {seconds:02d} s |"
                     + "".join(" {} / {} / {} |".format(*r.kept_by[t]) if t in r.kept_by
                               else " - |" for t in tolerances))
    labels = curve_labels(runs)
    met = [label.removeprefix("seed ") for label, r in zip(labels, runs, strict=True) if r.met]
    what = "seeds" if labels[0].startswith("seed ") else "runs"
    lines.append("")
    lines.append(f"Target (final success rate >= {target:g}): met on {len(met)} of {len(runs)} "
                 f"{what}" + (f" ({', '.join(met)})" if met else "") + ".")
    return "\n".join(lines) + "\n"


def curve_labels(runs: Sequence[SeedRun]) -> list[str]:
    """One figure label per run: its seed, or its run name and seed where runs of other settings
    share a seed (``--runs`` of several settings), so that no curve hides another."""
    seeds = [r.seed for r in runs]
    if len(set(seeds)) == len(seeds):
        return [f"seed {seed}" for seed in seeds]
    return [f"{Path(r.run).name} (seed {r.seed})" for r in runs]


def recipe_overrides(seed: int, name: str, overrides: Sequence[str]) -> list[str]:
    return [*overrides, f"seed={seed}", f"run.name={name}_s{seed}"]


def is_done(overrides: Sequence[str]) -> tuple[bool, Path]:
    """Whether the run these overrides describe has finished with exactly this config, and its
    folder."""
    cfg = load_config(CONFIG, list(overrides))
    run_dir = Path(cfg.run.root) / cfg.run.name
    if not run_dir.is_absolute():
        run_dir = ROOT / run_dir
    if not (run_dir / "eval.json").is_file() or not (run_dir / "config.yaml").is_file():
        return False, run_dir
    return to_dict(OmegaConf.load(run_dir / "config.yaml")) == to_dict(cfg), run_dir


def run_seed(overrides: Sequence[str], log: Path) -> None:
    """The recipe as a user runs it, its output in ``log``; raises RuntimeError with the log's
    tail if it fails."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as file:
        code = subprocess.call([sys.executable, str(RECIPE), *overrides], stdout=file,
                               stderr=subprocess.STDOUT, cwd=ROOT)
    if code != 0:
        raise RuntimeError(f"recipes/ddpg_pour.py {' '.join(overrides)} failed (exit {code}); "
                           f"the end of {log}:\n{log.read_text()[-LOG_TAIL:]}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--name", default="seeds", help="run names <name>_s<seed>")
    parser.add_argument("--runs", nargs="+", default=None,
                        help="only report these finished runs (nothing is run)")
    parser.add_argument("--jobs", type=int, default=1, help="runs side by side")
    parser.add_argument("--target", type=float, default=0.8, help="final success rate per seed")
    parser.add_argument("--keep-tolerance", type=float, nargs="+", default=[],
                        help="also the actor each eval.keep_tolerance keeps (from the evaluations)")
    parser.add_argument("--out", default=None, help="default: runs/bench_seeds/<name>")
    parser.add_argument("overrides", nargs="*", help="ddpg_pour.py overrides (after --)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    if not 0.0 < args.target <= 1.0:
        parser.error(f"--target is a success rate in (0, 1], got {args.target}")
    if any(not 0.0 <= t < 1.0 for t in args.keep_tolerance):
        parser.error(f"--keep-tolerance takes fractions in [0, 1), got {args.keep_tolerance}")
    if args.runs is not None and args.overrides:
        parser.error("--runs reports finished runs; overrides would not apply to them")
    return args


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    out = Path(args.out) if args.out else ROOT / "runs" / "bench_seeds" / args.name
    if args.runs is not None:
        run_dirs = [Path(r) for r in args.runs]
    else:
        planned = [recipe_overrides(seed, args.name, args.overrides) for seed in args.seeds]
        states = [is_done(o) for o in planned]  # also checks every override before any run
        run_dirs = [run_dir for _, run_dir in states]
        todo = [(o, d) for o, (done, d) in zip(planned, states, strict=True) if not done]
        print(f"{len(planned) - len(todo)} of {len(planned)} runs reused; running {len(todo)} "
              f"({args.jobs} at a time), logs in {out}/")
        with ThreadPoolExecutor(args.jobs) as pool, tqdm(total=len(todo), desc="runs") as bar:
            futures = [pool.submit(run_seed, o, out / f"{d.name}.log") for o, d in todo]
            try:
                for future in futures:
                    future.result()
                    bar.update()
            except BaseException:  # a failed run: the seeds not started yet are not started
                pool.shutdown(cancel_futures=True)
                raise
    runs = [summarize_run(d, args.target, args.keep_tolerance) for d in run_dirs]
    table = markdown_table(runs, args.target, args.keep_tolerance)
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(out / "seeds.md") as file:
        file.write(table)
    write_json(out / "seeds.json", [asdict(r) for r in runs])
    labels = curve_labels(runs)
    figure = viz.seed_curves_figure(
        {label: r.evaluations for label, r in zip(labels, runs, strict=True)},
        {label: (r.frames, r.successes / r.episodes, r.mean_beads)
         for label, r in zip(labels, runs, strict=True)},
        out / "seeds.png", target=args.target,
        title=f"{args.name}: evaluations during training; star: kept actor, held-out poses")
    print(f"figure: {figure}")
    return {"runs": runs, "table": table, "figure": figure, "out": out}


if __name__ == "__main__":
    main()
