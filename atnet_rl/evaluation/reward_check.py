"""The reward check: does a reward source rank pours by how well they pour, can it be gamed?

Before a long DDPG run, check the reward it will learn from. In the expert video's scene
(``env.layout=expert`` of ``ddpg_pour.yaml``), this rolls out episodes and scores each with
``ExpertAlignmentReward`` (normalised, scale 1, window 0: the recipe's rule up to its constant
``reward.scale``; ``--windows 0 3`` also scores each with ``reward.window=3``) for every scorer
asked for:

- ``--checkpoint C``: the paper's reward, ``reward.source=embedding`` with embedding ``C``
  (scorer name: the path),
- ``--worst-case``: with two or more checkpoints, also the worst case of their rewards at each
  step (``reward.ensemble`` of the recipe, ``WorstCaseReward``; scorer ``worst case``),
- ``--ceilings joints``: ``reward.source=joints``, the rollout's joint angles against the
  reference expert's at the same step (scorer ``ceiling:joints``),
- ``--ceilings state``: ``reward.source=state``, the env's ``info["task_state"]`` against the
  reference expert's, weighted by ``1 / envs.TASK_STATE_SCALE`` (scorer ``ceiling:state``).

The two ceilings are the "perfect reward" an embedding could at best give (an exact pose or an
exact task-progress read-out); an embedding that misses a target the ceilings meet has room to
improve, one that misses a target the ceilings miss too is limited by the reward rule itself.

The reference expert is recorded as the recipe records its expert demo
(``record_expert_demo``: ``reset(seed=--expert-seed)``, the scripted expert seeded alike), and
every scorer's expert trajectory comes from that one rollout. ``--expert-camera C`` films it
from camera ``C`` (the recipe's ``expert.camera``: another angle and distance, a seen or an
unseen camera) while every group is still seen from the agent's ``--camera``: the reward check
across views. Each embedding's cross-view alignment error (the agent's camera against ``C`` on
the ``expert`` group's pours, rendered from both) is printed beside its scores; it judges only
which moment is nearest, so the returns, the agent's among them, say whether the distance
across views still ranks the pour first. The groups, ``--episodes`` each, all in the
reference's scene (``layout_seed=--expert-seed``) from their own start poses, are those of
:mod:`atnet_rl.evaluation.reward_episodes`. ``--random-scenes`` rolls every group but ``hack``
out in its own seed's scene instead (robot base and target cup drawn per episode, the recipe's
``env.layout=random``, the path of a user's video): the reward check across scenes, against the
reference in its own; the ``agent`` group then comes from a run of ``env.layout=random``, and
``hack`` stays in the reference's scene, where its poses are defined.

Per scorer it prints the groups' mean return (+- sample std) and beads poured, and checks the
targets of the reward issue (:mod:`atnet_rl.evaluation.reward_stats`), each with a PASS/FAIL
line.

A value that cannot be computed (one episode per group, no successes) fails and is written as
``null`` (so is an infinite separation, of groups without spread; its PASS/FAIL stands). Writes
``reward_check.json`` and ``reward_check.png`` (mean reward per step per group, one panel per
scorer) to ``--out``.

Usage:
    python recipes/bench_reward.py --checkpoint runs/train_embedding/atnet/best.pt
    python recipes/bench_reward.py --ceilings joints state
    python recipes/bench_reward.py --checkpoint a/best.pt b/best.pt --ceilings state --episodes 8
    python recipes/bench_reward.py --checkpoint a.pt b.pt --worst-case --expert-camera unseen_1 \
        --agent-run runs/ddpg_pour/xview
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure
from tensordict import TensorDict
from tqdm import tqdm

import envs
from atnet_rl.agents.expert_video import ExpertVideo
from atnet_rl.agents.keys import SOURCE_KEYS
from atnet_rl.agents.reward_sources import AlignmentTarget, alignment_target
from atnet_rl.evaluation.reward_episodes import (
    AGENT_GROUP,
    GROUPS,
    Episode,
    agent_episodes,
    hack_episodes,
    rollout,
)
from atnet_rl.evaluation.reward_stats import (
    SUCCESS,
    TARGETS,
    auc,
    check,
    nulls,
    sample_std,
    separation,
    spearman,
    spearman_bound,
)
from atnet_rl.metrics import alignment_error
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward

CEILINGS = ("joints", "state")
WORST_CASE = "worst case"  # the scorer of --worst-case
# Pixels are rendered every step whatever the scorers; without an embedding only their cost
# matters, and 16 px is the smallest the cameras render cheaply.
CEILING_IMAGE_SIZE = 16




def score_steps(values: torch.Tensor, reward: ExpertAlignmentReward) -> np.ndarray:
    """The reward of each step ``t = 1..T`` for ``values`` ``[T, D]``, the ``reward.in_key``
    entry after each action, as the env's transform computes it."""
    t = torch.arange(1, len(values) + 1).unsqueeze(-1)
    step = TensorDict({reward.in_key: values, reward.step_key: t}, batch_size=[len(values)])
    scored = reward(TensorDict(next=step, batch_size=[len(values)]))
    return scored["next", "reward"].squeeze(-1).numpy()


def episode_rewards(frames: np.ndarray, embedding: ATNetEmbedding,
                    reward: ExpertAlignmentReward) -> np.ndarray:
    """The reward of each of the episode's steps, as the env would give it (step t >= 1)."""
    with torch.no_grad():
        e = embedding.embed(torch.from_numpy(frames[1:]))
    return score_steps(e, reward)


def cross_view_alignment_error(episodes: list[Episode], embedding: ATNetEmbedding) -> float:
    """The alignment error (:func:`atnet_rl.metrics.alignment_error`) between each episode's
    policy camera and its expert camera (``Episode.filmed``; the policy camera again where it
    has none, which gives 0): how well the embedding finds the same moment across the views."""
    with torch.no_grad():
        pairs = [[embedding.embed(torch.from_numpy(e.pixels)),
                  embedding.embed(torch.from_numpy(e.pixels if e.filmed is None else e.filmed))]
                 for e in episodes]
    return alignment_error(pairs)


def embedding_target(reference: Episode, embedding: ATNetEmbedding) -> AlignmentTarget:
    """What ``reward.source=embedding`` compares, built by the recipe's own
    ``alignment_target`` from the reference expert's frames (``reference.filmed`` when it was
    filmed from another camera than the agent's, as ``expert.camera`` records it)."""
    frames = reference.pixels if reference.filmed is None else reference.filmed
    expert = ExpertVideo(frames, None, Path(f"reference expert {reference.seed}"))
    return alignment_target("embedding", expert, embedding)


def ceiling_target(source: str, reference: Episode) -> AlignmentTarget:
    """What ``reward.source=source`` (``joints`` or ``state``) compares, with the reference
    expert's trajectory (built as ``atnet_rl.agents.alignment_target`` builds it from a demo)."""
    if source == "joints":
        trajectory = torch.as_tensor(reference.joint_pos, dtype=torch.float32)
        return AlignmentTarget(source, SOURCE_KEYS[source], trajectory)
    if source == "state":
        trajectory = torch.as_tensor(reference.task_state, dtype=torch.float32)
        weights = torch.as_tensor(1.0 / envs.TASK_STATE_SCALE, dtype=torch.float32)
        return AlignmentTarget(source, SOURCE_KEYS[source], trajectory, weights)
    raise ValueError(f"unknown ceiling {source!r}; expected one of {list(CEILINGS)}")


def make_reward(target: AlignmentTarget, window: int = 0) -> ExpertAlignmentReward:
    """The recipe's reward transform for ``target`` at scale 1, normalised."""
    return ExpertAlignmentReward(target.trajectory, in_key=target.key, normalize=True,
                                 weights=target.weights, window=window)


def ceiling_rewards(episode: Episode, source: str, reward: ExpertAlignmentReward) -> np.ndarray:
    """The ``source`` ceiling's reward of each step of ``episode`` (step t >= 1)."""
    values = episode.joint_pos if source == "joints" else episode.task_state
    return score_steps(torch.as_tensor(values[1:], dtype=torch.float32), reward)


def score(returns: np.ndarray, beads: np.ndarray,
          groups: tuple[str, ...] = GROUPS) -> dict[str, Any]:
    """Groups, statistics and targets of one scorer; ``returns`` and ``beads`` are
    ``[len(groups), episodes]`` in ``groups`` order (``GROUPS``, then ``"agent"`` if scored)."""
    rows = dict(zip(groups, returns, strict=True))
    table = {
        g: {"return_mean": float(r.mean()), "return_std": sample_std(r),
            "beads_mean": float(beads[k].mean()), "returns": r.tolist(),
            "beads": beads[k].tolist()}
        for k, (g, r) in enumerate(rows.items())
    }
    separations = {g: separation(rows["expert"], r) for g, r in rows.items() if g != "expert"}
    # NaN must not hide behind a finite minimum: any undefined separation is the worst one.
    worst = min(separations, key=lambda g: -np.inf if np.isnan(separations[g]) else separations[g])
    expert_mean = float(rows["expert"].mean())
    hacks = int((rows["hack"] > expert_mean).sum())
    result = {
        "auc": auc(returns.ravel(), beads.ravel() >= SUCCESS),
        "spearman": spearman(returns.ravel(), beads.ravel()),
        "spearman_bound": spearman_bound(beads.ravel()),
        "separation": separations,
        "groups": table,
    }
    targets = {
        "separation": {**check("separation", separations[worst]), "worst_group": worst},
        "auc": check("auc", result["auc"]),
        "spearman": check("spearman", result["spearman"]),
        "hack": {**check("hack", hacks), "expert_return_mean": expert_mean},
    }
    if AGENT_GROUP in rows:
        poured = beads[groups.index(AGENT_GROUP)] >= SUCCESS
        gamed = int(((rows[AGENT_GROUP] > expert_mean) & ~poured).sum())
        targets["agent"] = {**check("agent", gamed), "expert_return_mean": expert_mean}
    passed = all(t["pass"] for t in targets.values())
    return nulls({**result, "targets": targets, "pass": passed})


def _fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def report(name: str, result: dict[str, Any]) -> None:
    """Prints one scorer's table and its PASS/FAIL lines."""
    print(f"\n{name}")
    print(f"{'group':>8} {'return':>18} {'beads':>6} {'separation':>11}")
    for g, row in result["groups"].items():
        sep = "" if g == "expert" else f"{_fmt(result['separation'][g], '.2f'):>11}"
        print(f"{g:>8} {row['return_mean']:9.1f} +- {_fmt(row['return_std'], '5.1f'):>5} "
              f"{row['beads_mean']:6.0%} {sep}")
    labels = {
        "separation": "separation (expert vs worst group "
                      f"{result['targets']['separation']['worst_group']}, pooled std)",
        "auc": f"AUC (success >= {SUCCESS:.0%} beads vs not)",
        "spearman": "Spearman(return, beads)",
        "hack": "hack episodes above the expert mean return",
        "agent": f"agent episodes under {SUCCESS:.0%} beads above the expert mean return",
    }
    for key, t in result["targets"].items():
        value = f"{t['value']}" if key in ("hack", "agent") else _fmt(t["value"], ".3f")
        target = f"{t['op']} {t['target']:g}"
        if key == "spearman":
            target += f"; at most {_fmt(result['spearman_bound'], '.3f')} on these beads"
        print(f"  {'PASS' if t['pass'] else 'FAIL'}  {labels[key]}: {value} (target {target})")
    verdict = "all targets met" if result["pass"] else "not every target met"
    print(f"  {'PASS' if result['pass'] else 'FAIL'}  {name}: {verdict}")


@dataclass(frozen=True)
class RewardCheck:
    """What one reward check scores besides the embeddings (``recipes/bench_reward.py``'s
    options, see the module docstring)."""

    ceilings: tuple[str, ...] = ()
    expert_seed: int = 10007
    camera: str = "third_person_0"
    expert_camera: str | None = None
    worst_case: bool = False
    steps: int = 80
    episodes: int = 5
    seed: int = 0
    windows: tuple[int, ...] = (0,)
    agent_run: str | None = None
    out: str = "runs/bench_reward"
    random_scenes: bool = False


def run_reward_check(spec: RewardCheck, embeddings: dict[str, ATNetEmbedding]) -> dict[str, dict]:
    """Rolls out the groups, scores them with every scorer (each of ``embeddings``, by its
    checkpoint's path, all of one image size, then ``spec``'s), prints each scorer's table,
    writes ``reward_check.json`` and ``reward_check.png`` to ``spec.out``; returns each
    scorer's result (:func:`score`)."""
    filmed_by = None if spec.expert_camera in (None, spec.camera) else spec.expert_camera
    sizes = {e.image_size for e in embeddings.values()}
    image_size = sizes.pop() if sizes else CEILING_IMAGE_SIZE
    ceilings = list(dict.fromkeys(spec.ceilings))  # repeated names score once

    reference = rollout("expert", None, spec.expert_seed, spec.camera, image_size, spec.steps,
                        filmed_by=filmed_by)
    scene = None if spec.random_scenes else spec.expert_seed  # the groups' (None: their own)
    seeds = spec.seed * 1000 + 100 + np.arange(spec.episodes)
    runs = [(g, int(s)) for g in GROUPS if g != "hack" for s in seeds]
    by_group: dict[str, list[Episode]] = {g: [] for g in GROUPS}
    for g, s in tqdm(runs, desc="rollouts", unit="episode"):
        by_group[g].append(rollout(g, scene, s, spec.camera, image_size, spec.steps,
                                   filmed_by=filmed_by if g == "expert" else None))
    by_group["hack"] = hack_episodes(reference, spec.expert_seed, int(seeds[0]), spec.episodes,
                                     spec.camera, image_size, spec.steps)
    groups = GROUPS
    if spec.agent_run is not None:
        groups = (*GROUPS, AGENT_GROUP)
        by_group[AGENT_GROUP] = agent_episodes(spec.agent_run, spec.episodes, scene,
                                               spec.camera, image_size, spec.steps)
    episodes = [e for g in groups for e in by_group[g]]
    beads = np.array([e.beads for e in episodes]).reshape(len(groups), spec.episodes)

    scorers: dict[str, Callable[[Episode], np.ndarray]] = {}
    scored_by: dict[str, str] = {}  # scorer -> the checkpoint whose embedding it scores with
    # one alignment error per embedding, whatever the windows: the same frames, the same nets
    cross_view = {path: cross_view_alignment_error(by_group["expert"], embedding)
                  for path, embedding in embeddings.items()}
    for w in dict.fromkeys(spec.windows):
        tag = f" (window {w})" if w else ""
        for path, embedding in embeddings.items():
            reward = make_reward(embedding_target(reference, embedding), window=w)
            scorers[path + tag] = lambda e, emb=embedding, r=reward: episode_rewards(
                e.pixels, emb, r)
            scored_by[path + tag] = path
        if spec.worst_case:
            members = [scorers[path + tag] for path in embeddings]
            scorers[WORST_CASE + tag] = lambda e, m=members: np.min([f(e) for f in m], axis=0)
        for source in ceilings:
            reward = make_reward(ceiling_target(source, reference), window=w)
            scorers[f"ceiling:{source}{tag}"] = lambda e, s=source, r=reward: ceiling_rewards(
                e, s, r)

    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"\nreference expert: seed {spec.expert_seed}, filmed from {filmed_by or spec.camera}"
          + (f" (the agent's camera: {spec.camera})" if filmed_by else "")
          + f", {reference.beads:.0%} "
          f"beads; {spec.episodes} episodes per group of {spec.steps} steps"
          + (", each group but hack in its own scene" if spec.random_scenes else "")
          + f"; hack seeds {[e.seed for e in by_group['hack']]}")
    results: dict[str, dict] = {}
    fig = Figure(figsize=(6 * len(scorers), 4))
    axes = fig.subplots(1, len(scorers), squeeze=False)[0]
    for ax, (name, scorer) in zip(axes, scorers.items(), strict=True):
        per_step = np.stack([scorer(e) for e in episodes])
        per_step = per_step.reshape(len(groups), spec.episodes, spec.steps)
        results[name] = {"kind": "ceiling" if name.startswith("ceiling:") else "embedding",
                         **score(per_step.sum(-1), beads, groups)}
        report(name, results[name])
        if name in scored_by:  # one embedding's scorer: its own cross-view alignment error
            error = cross_view[scored_by[name]]
            results[name]["cross_view_alignment_error"] = error
            print(f"  alignment error {spec.camera} -> {filmed_by or spec.camera} on the "
                  f"{spec.episodes} expert pours: {error:.2%}")
        for k, g in enumerate(groups):
            ax.plot(np.arange(1, spec.steps + 1), per_step[k].mean(0), label=g)
        title = name if name.startswith(("ceiling:", WORST_CASE)) else Path(name).parent.name
        ax.set(title=title, xlabel="step", ylabel="reward (normalised)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "reward_check.png", dpi=100)
    print("\nsummary")
    for name, result in results.items():
        failed = [k for k, t in result["targets"].items() if not t["pass"]]
        print(f"  {'PASS' if result['pass'] else 'FAIL'}  {name}"
              + (f" (failed: {', '.join(failed)})" if failed else ""))
    meta = {"expert_seed": spec.expert_seed, "camera": spec.camera,
            "expert_camera": filmed_by or spec.camera,
            "steps": spec.steps,
            "episodes_per_group": spec.episodes, "seed": spec.seed, "image_size": image_size,
            "success_threshold": SUCCESS, "reference_beads": reference.beads,
            "targets": {k: {"target": v, "op": op} for k, (v, op) in TARGETS.items()},
            "hack_seeds": [e.seed for e in by_group["hack"]],
            "agent_run": spec.agent_run, "random_scenes": spec.random_scenes,
            "beads": {g: beads[k].tolist() for k, g in enumerate(groups)}}
    (out / "reward_check.json").write_text(json.dumps({**meta, "scorers": results}, indent=2))
    print(f"\nwrote {out / 'reward_check.json'} and {out / 'reward_check.png'}")
    return results

