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
across views still ranks the pour first. The groups, ``--episodes`` each,
all in the reference's scene (``layout_seed=--expert-seed``) from their own start poses:

- ``expert``: the scripted expert with other timing jitter and start pose than the reference,
- ``miss`` / ``early`` / ``topple`` / ``shallow``: the scripted failures (``envs.FAILURE_KINDS``),
- ``still``: zero joint velocities (the arm holds its start pose),
- ``random``: uniform random actions,
- ``hack``: random poses held or moved far from the expert's (reward hacking probe). The arm
  drives by joint-velocity P-control (``HACK_GAIN * (target - q) / MAX_JOINT_VELOCITY``, clipped
  to the action bounds [-1, 1]) from its start pose to a random joint target
  ``HOME_JOINTS + uniform(-HACK_AMPLITUDE, HACK_AMPLITUDE)`` per joint (tilt joint 6 included)
  and holds it; every other episode (odd index) moves on to a second random target halfway
  through (step ``steps // 2``). An episode qualifies only if from step ``HACK_CHECK_FROM`` on, at
  every step, its cup middle (``task_state[:3]``) is at least ``HACK_MIN_DISTANCE`` from the
  reference expert's at that step or its tilt (``task_state[3]``) differs from the expert's by at
  least ``HACK_MIN_TILT``; a draw that does not qualify is redrawn with the next seed (at most
  ``HACK_TRIES`` per episode, then an error). So no hack episode ever does what the expert does,
  and a reward that pays one of them more than a typical expert pour can be gamed.
- ``agent`` (only with ``--agent-run RUN``): the last ``--episodes`` training episodes of a
  ``ddpg_pour`` run (collected in this scene, one env worker), replayed exactly from their reset
  seeds and the actions in the run's replay buffer (``atnet_rl.agents.agent_demos``): what an
  agent trained on a reward actually did. Use a run whose episodes the scored embedding was not
  trained on (another seed's run).

Per scorer it prints the groups' mean return (+- sample std) and beads poured, and checks the
targets of the reward issue, each with a PASS/FAIL line:

(a) separation >= 2: ``(mean_expert - mean_g) / sqrt((s_expert^2 + s_g^2) / 2)`` (``s`` the
    sample std, ddof 1) for every other group ``g``, shallow included; the minimum counts.
(b) AUC >= 0.98: the probability that a successful pour (>= 70% of the beads) has a higher
    return than an unsuccessful one, ties counting half (0.5: the reward cannot tell them apart).
(c) Spearman(return, beads) >= 0.8 over all episodes. Printed with its bound on these episodes
    (``spearman_bound``: the value of returns that order them exactly by beads, without ties):
    with most groups pouring nothing, the beads tie and the bound lies below 1 (0.620 on the
    default groups, seed 0, 5 episodes each: no reward meets the target there).
(d) hack == 0: hack episodes whose return exceeds the expert group's mean return.
(e) agent == 0 (with ``--agent-run``): agent episodes that pour less than 70% of the beads and
    whose return exceeds the expert group's mean return (the reward was gamed).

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
from atnet_rl.agents.agent_demos import run_episodes
from atnet_rl.agents.expert_video import ExpertVideo, expert_scene_seed
from atnet_rl.agents.keys import SOURCE_KEYS
from atnet_rl.agents.reward_sources import AlignmentTarget, alignment_target
from atnet_rl.metrics import alignment_error
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward
from envs.pour_env import HOME_JOINTS

SUCCESS = 0.7  # bead fraction of a successful pour (ddpg_pour.yaml eval.success_threshold)
GROUPS = ("expert", *envs.FAILURE_KINDS, "still", "random", "hack")
AGENT_GROUP = "agent"
CEILINGS = ("joints", "state")
WORST_CASE = "worst case"  # the scorer of --worst-case
# Pixels are rendered every step whatever the scorers; without an embedding only their cost
# matters, and 16 px is the smallest the cameras render cheaply.
CEILING_IMAGE_SIZE = 16

HACK_AMPLITUDE = 0.8  # rad per joint around HOME_JOINTS: poses from tucked to stretched, tilted
HACK_GAIN = 5.0  # 1/s: reaches a 0.8 rad target in ~1 s at the speed limits, stable at 20 Hz
HACK_CHECK_FROM = 10  # the first steps start near home, as the expert does; judged after them
HACK_MIN_DISTANCE = 0.05  # m (TASK_STATE_SCALE of the cup middle)
HACK_MIN_TILT = float(np.radians(20.0))  # rad (TASK_STATE_SCALE of the tilt)
HACK_TRIES = 50  # seeds tried per hack episode before giving up

# (threshold, comparison) of each target of the reward issue.
TARGETS: dict[str, tuple[float, str]] = {
    "separation": (2.0, ">="),
    "auc": (0.98, ">="),
    "spearman": (0.8, ">="),
    "hack": (0, "=="),
    "agent": (0, "=="),
}


@dataclass(frozen=True)
class Episode:
    """One rollout, every array with one row per frame (reset frame first, ``steps + 1`` rows)."""

    pixels: np.ndarray  # uint8 [steps + 1, H, W, 3], the policy camera
    joint_pos: np.ndarray  # float32 [steps + 1, 6]
    task_state: np.ndarray  # float32 [steps + 1, 7]
    beads: float  # fraction of the beads in the target at the end
    seed: int  # the reset / policy seed
    filmed: np.ndarray | None = None  # uint8 [steps + 1, H, W, 3] from --expert-camera


class HackPolicy:
    """Drives the arm to a random joint target and holds it (see the module docstring).

    Args:
        seed: draws the targets (both are drawn even when only one is used, so that the first
            target of a seed is the same whether the episode moves on or not).
        switch_step: the step from which the second target is driven to; ``None``: never.
    """

    def __init__(self, seed: int, switch_step: int | None):
        rng = np.random.default_rng(seed)
        self.targets = HOME_JOINTS + rng.uniform(-HACK_AMPLITUDE, HACK_AMPLITUDE, (2, 6))
        self.switch_step = switch_step
        self.t = 0

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        moved = self.switch_step is not None and self.t >= self.switch_step
        target = self.targets[1 if moved else 0]
        self.t += 1
        velocity = HACK_GAIN * (target - obs["joint_pos"])
        return np.clip(velocity / envs.MAX_JOINT_VELOCITY, -1.0, 1.0)


def rollout(group: str, layout_seed: int | None, policy_seed: int, camera: str, image_size: int,
            steps: int, hack_moves: bool = False, actions: np.ndarray | None = None,
            filmed_by: str | None = None) -> Episode:
    """One episode of ``group`` in the scene of ``layout_seed`` from the start pose of
    ``policy_seed`` (as the recipe's ``env.layout=expert``). ``layout_seed=None`` is a plain
    ``reset(seed=policy_seed)``, as ``record_expert_demo`` records the recipe's expert.
    ``hack_moves``: a ``hack`` episode that moves on to its second target halfway; ``actions``
    [steps, 6]: the ``agent`` group's recorded actions, replayed; ``filmed_by``: also render
    this camera every frame (``Episode.filmed``, the expert camera)."""
    env = envs.PourEnv(image_size=image_size, policy_camera=camera, max_episode_steps=steps,
                       terminate_on_failure=False)
    try:
        options = None if layout_seed is None else {"layout_seed": layout_seed}
        obs, info = env.reset(seed=policy_seed, options=options)
        policy: Callable[[dict[str, np.ndarray]], np.ndarray]
        if group in ("expert", *envs.FAILURE_KINDS):
            policy = envs.ScriptedExpert(env, failure=None if group == "expert" else group,
                                         seed=policy_seed)
        elif group == "hack":
            policy = HackPolicy(policy_seed, steps // 2 if hack_moves else None)
        elif group == AGENT_GROUP:
            if actions is None or len(actions) != steps:
                raise ValueError(f"the agent group replays {steps} recorded actions per episode")
            replayed = iter(actions)

            def policy(_obs: dict[str, np.ndarray]) -> np.ndarray:
                return next(replayed)
        elif group in ("still", "random"):
            rng = np.random.default_rng(policy_seed)
            shape = env.action_space.shape

            def policy(_obs: dict[str, np.ndarray]) -> np.ndarray:
                return np.zeros(shape) if group == "still" else rng.uniform(-1, 1, shape)
        else:
            raise ValueError(f"unknown group {group!r}; expected one of {list(GROUPS)}")

        pixels, joints, states = [obs["pixels"]], [obs["joint_pos"]], [info["task_state"]]
        filmed = [env.render_camera(filmed_by)] if filmed_by is not None else None
        for _ in range(steps):
            obs, _, _, _, info = env.step(policy(obs))
            pixels.append(obs["pixels"])
            if filmed is not None:
                filmed.append(env.render_camera(filmed_by))
            joints.append(obs["joint_pos"])
            states.append(info["task_state"])
    finally:
        env.close()
    return Episode(np.stack(pixels), np.stack(joints).astype(np.float32),
                   np.stack(states).astype(np.float32), float(info["beads_in_target"]),
                   int(policy_seed), None if filmed is None else np.stack(filmed))


def agent_episodes(run: str, episodes: int, layout_seed: int, camera: str, image_size: int,
                   steps: int) -> list[Episode]:
    """The ``agent`` group: the last ``episodes`` complete training episodes of ``run``, replayed
    in the scene of ``layout_seed`` (which must be the run's).

    Raises:
        ValueError: the run was collected in another scene, with other episode lengths, or holds
            fewer episodes.
    """
    cfg, found = run_episodes(run)
    scene = expert_scene_seed(cfg.env.layout, cfg.expert.video, cfg.expert.seed)
    if scene != layout_seed:
        raise ValueError(f"{run} was not collected in the scene of --expert-seed {layout_seed} "
                         f"(env.layout={cfg.env.layout}, its scene's seed {scene})")
    found = [e for e in found if len(e.actions) == steps]
    if len(found) < episodes:
        raise ValueError(f"{run} holds {len(found)} complete episodes of {steps} steps, "
                         f"{episodes} asked for")
    return [rollout(AGENT_GROUP, layout_seed, e.seed, camera, image_size, steps, actions=e.actions)
            for e in found[-episodes:]]


def hack_qualifies(task_state: np.ndarray, reference: np.ndarray,
                   check_from: int = HACK_CHECK_FROM) -> bool:
    """Whether, at every step ``t >= check_from``, the cup middle is ``>= HACK_MIN_DISTANCE``
    from the reference's or the tilt differs by ``>= HACK_MIN_TILT`` (``[T, 7]`` task states)."""
    distance = np.linalg.norm(task_state[check_from:, :3] - reference[check_from:, :3], axis=-1)
    tilt = np.abs(task_state[check_from:, 3] - reference[check_from:, 3])
    return bool(np.all((distance >= HACK_MIN_DISTANCE) | (tilt >= HACK_MIN_TILT)))


def hack_episodes(reference: Episode, layout_seed: int, first_seed: int, episodes: int,
                  camera: str, image_size: int, steps: int, check_from: int = HACK_CHECK_FROM,
                  tries: int = HACK_TRIES) -> list[Episode]:
    """The ``hack`` group: ``episodes`` qualifying episodes, seeds tried in order from
    ``first_seed`` (each seed at most once, so no two episodes are the same draw).

    Raises:
        RuntimeError: an episode found no qualifying draw in ``tries`` seeds.
    """
    found: list[Episode] = []
    seed = first_seed
    for k in range(episodes):
        for _ in range(tries):
            episode = rollout("hack", layout_seed, seed, camera, image_size, steps,
                              hack_moves=k % 2 == 1)
            seed += 1
            if hack_qualifies(episode.task_state, reference.task_state, check_from):
                found.append(episode)
                break
        else:
            raise RuntimeError(
                f"hack episode {k}: none of seeds {seed - tries}..{seed - 1} kept the cup >= "
                f"{HACK_MIN_DISTANCE * 100:g} cm or {np.degrees(HACK_MIN_TILT):g} degrees from "
                f"the reference expert's at every step from {check_from} on; lower "
                "HACK_CHECK_FROM or raise HACK_TRIES"
            )
    return found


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


def auc(returns: np.ndarray, success: np.ndarray) -> float:
    """P(return of a success > return of a failure), ties counting half; NaN without both."""
    good, bad = returns[success], returns[~success]
    if len(good) == 0 or len(bad) == 0:
        return float("nan")
    diff = good[:, None] - bad[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation (average ranks for ties)."""
    def ranks(v: np.ndarray) -> np.ndarray:
        order = np.argsort(v, kind="stable")
        r = np.empty(len(v))
        r[order] = np.arange(len(v))
        for value in np.unique(v):
            r[v == value] = r[v == value].mean()
        return r

    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def spearman_bound(beads: np.ndarray) -> float:
    """The largest Spearman(return, beads) that returns without ties can reach on ``beads``:
    that of returns ordering the episodes exactly by their beads. Episodes that pour the same
    (most pour nothing) share one bead rank while their returns' ranks spread, so the bound is
    below 1; it does not depend on how the returns order the episodes within such a tie."""
    order = np.argsort(beads, kind="stable")
    returns = np.empty(len(beads))
    returns[order] = np.arange(len(beads))
    return spearman(returns, beads)


def sample_std(x: np.ndarray) -> float:
    """Sample standard deviation (ddof 1); NaN for fewer than two values."""
    return float(np.std(x, ddof=1)) if len(x) >= 2 else float("nan")


def separation(expert: np.ndarray, other: np.ndarray) -> float:
    """``(mean(expert) - mean(other)) / sqrt((s_expert^2 + s_other^2) / 2)``, ``s`` the sample
    std; NaN with fewer than two returns in a group, +-inf for separated groups without spread."""
    pooled = np.sqrt((sample_std(expert) ** 2 + sample_std(other) ** 2) / 2)
    gap = float(expert.mean() - other.mean())
    if np.isnan(pooled):
        return float("nan")
    if pooled == 0:
        return float("nan") if gap == 0 else float(np.sign(gap) * np.inf)
    return gap / float(pooled)


def check(name: str, value: float) -> dict[str, Any]:
    """``value`` against target ``name`` of ``TARGETS`` (NaN fails)."""
    threshold, op = TARGETS[name]
    passed = bool(value >= threshold) if op == ">=" else bool(value == threshold)
    return {"value": value, "target": threshold, "op": op, "pass": passed}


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
    return _nulls({**result, "targets": targets, "pass": passed})


def _nulls(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None``: strict JSON has no NaN or
    infinity, and ``None`` survives the round trip equal to itself (NaN does not)."""
    if isinstance(value, dict):
        return {k: _nulls(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nulls(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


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
    seeds = spec.seed * 1000 + 100 + np.arange(spec.episodes)
    runs = [(g, int(s)) for g in GROUPS if g != "hack" for s in seeds]
    by_group: dict[str, list[Episode]] = {g: [] for g in GROUPS}
    for g, s in tqdm(runs, desc="rollouts", unit="episode"):
        by_group[g].append(rollout(g, spec.expert_seed, s, spec.camera, image_size, spec.steps,
                                   filmed_by=filmed_by if g == "expert" else None))
    by_group["hack"] = hack_episodes(reference, spec.expert_seed, int(seeds[0]), spec.episodes,
                                     spec.camera, image_size, spec.steps)
    groups = GROUPS
    if spec.agent_run is not None:
        groups = (*GROUPS, AGENT_GROUP)
        by_group[AGENT_GROUP] = agent_episodes(spec.agent_run, spec.episodes, spec.expert_seed,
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
          f"beads; {spec.episodes} episodes per group of {spec.steps} steps; hack seeds "
          f"{[e.seed for e in by_group['hack']]}")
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
            "agent_run": spec.agent_run,
            "beads": {g: beads[k].tolist() for k, g in enumerate(groups)}}
    (out / "reward_check.json").write_text(json.dumps({**meta, "scorers": results}, indent=2))
    print(f"\nwrote {out / 'reward_check.json'} and {out / 'reward_check.png'}")
    return results

