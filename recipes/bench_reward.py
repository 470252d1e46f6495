"""Benchmark: does an embedding's expert-alignment reward rank pours by how well they pour?

Before a long DDPG run, check the reward it will learn from. In the expert video's scene
(``env.layout=expert`` of ``ddpg_pour.yaml``), this rolls out and scores with
``ExpertAlignmentReward`` (normalised, scale 1, the recipe's rule):

- ``expert``: the scripted expert with other timing jitter and start pose than the video's,
- ``miss`` / ``early`` / ``topple`` / ``shallow``: the scripted failures (``envs.FAILURE_KINDS``),
- ``still``: zero joint velocities (the arm holds its start pose),
- ``random``: uniform random actions.

and prints per group the mean return and the fraction of beads poured, then two numbers for
the whole set: **AUC** (the probability that a successful pour, >= 70% of the beads, has a
higher return than an unsuccessful one; 0.5 = the reward cannot tell them apart, 1.0 = it
always can) and the Spearman correlation of return and beads. A reward whose AUC is near 0.5
cannot teach DDPG to pour, whatever the budget. Writes ``reward_check.json`` and
``reward_check.png`` (mean reward per step per group) to ``--out``.

Usage:
    python recipes/bench_reward.py --checkpoint runs/train_embedding/atnet/best.pt
    python recipes/bench_reward.py --checkpoint a/best.pt b/best.pt --episodes 5
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure
from tensordict import TensorDict
from tqdm import tqdm

import envs
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward

SUCCESS = 0.7  # bead fraction of a successful pour (ddpg_pour.yaml eval.success_threshold)
GROUPS = ("expert", *envs.FAILURE_KINDS, "still", "random")


def rollout(group: str, layout_seed: int, policy_seed: int, camera: str, image_size: int,
            steps: int) -> tuple[np.ndarray, float]:
    """One episode in the scene of ``layout_seed`` from the start pose of ``policy_seed`` (as the
    recipe's ``env.layout=expert``): its frames ``[steps + 1, H, W, 3]`` and the fraction of
    beads in the target at the end."""
    env = envs.PourEnv(image_size=image_size, policy_camera=camera, max_episode_steps=steps,
                       terminate_on_failure=False)
    try:
        obs, info = env.reset(seed=policy_seed, options={"layout_seed": layout_seed})
        if group in ("expert", *envs.FAILURE_KINDS):
            policy = envs.ScriptedExpert(env, failure=None if group == "expert" else group,
                                         seed=policy_seed)
        else:
            rng = np.random.default_rng(policy_seed)
            shape = env.action_space.shape

            def policy(_obs):
                return np.zeros(shape) if group == "still" else rng.uniform(-1, 1, shape)

        frames = [obs["pixels"]]
        for _ in range(steps):
            obs, _, _, _, info = env.step(policy(obs))
            frames.append(obs["pixels"])
    finally:
        env.close()
    return np.stack(frames), float(info["beads_in_target"])


def episode_rewards(frames: np.ndarray, embedding: ATNetEmbedding,
                    reward: ExpertAlignmentReward) -> np.ndarray:
    """The reward of each of the episode's steps, as the env would give it (step t >= 1)."""
    with torch.no_grad():
        e = embedding.embed(torch.from_numpy(frames[1:]))
    t = torch.arange(1, len(frames)).unsqueeze(-1)
    step = TensorDict(atnet_embedding=e, step_count=t, batch_size=[len(e)])
    scored = reward(TensorDict(next=step, batch_size=[len(e)]))
    return scored["next", "reward"].squeeze(-1).numpy()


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


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", nargs="+", required=True, help="embedding checkpoints")
    parser.add_argument("--expert-seed", type=int, default=10007,
                        help="layout and jitter seed of the expert video (ddpg_pour: expert.seed)")
    parser.add_argument("--camera", default="third_person_0", help="the agent's policy camera")
    parser.add_argument("--steps", type=int, default=80, help="steps per episode")
    parser.add_argument("--episodes", type=int, default=3, help="episodes per group")
    parser.add_argument("--seed", type=int, default=0, help="seeds the policies' jitter and noise")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--out", default="runs/bench_reward", help="output folder")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    embeddings = {path: ATNetEmbedding(path) for path in args.checkpoint}
    sizes = {e.image_size for e in embeddings.values()}
    if len(sizes) != 1:
        parser.error(f"the checkpoints take different image sizes {sorted(sizes)}")
    image_size = sizes.pop()

    expert_frames, expert_beads = rollout("expert", args.expert_seed, args.expert_seed,
                                          args.camera, image_size, args.steps)
    seeds = args.seed * 1000 + 100 + np.arange(args.episodes)
    runs = [(g, int(s)) for g in GROUPS for s in seeds]
    episodes = [rollout(g, args.expert_seed, s, args.camera, image_size, args.steps)
                for g, s in tqdm(runs, desc="rollouts", unit="episode")]
    beads = np.array([b for _, b in episodes]).reshape(len(GROUPS), args.episodes)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    fig = Figure(figsize=(6 * len(embeddings), 4))
    axes = fig.subplots(1, len(embeddings), squeeze=False)[0]
    for ax, (path, embedding) in zip(axes, embeddings.items(), strict=True):
        reward = ExpertAlignmentReward.from_frames(expert_frames, embedding, normalize=True)
        per_step = np.stack([episode_rewards(frames, embedding, reward) for frames, _ in episodes])
        per_step = per_step.reshape(len(GROUPS), args.episodes, args.steps)
        returns = per_step.sum(-1)
        groups = {
            g: {"return_mean": float(returns[k].mean()), "return_std": float(returns[k].std()),
                "beads_mean": float(beads[k].mean())}
            for k, g in enumerate(GROUPS)
        }
        results[path] = {"auc": auc(returns.ravel(), beads.ravel() >= SUCCESS),
                         "spearman": spearman(returns.ravel(), beads.ravel()), "groups": groups}
        print(f"\n{path}  (expert video: seed {args.expert_seed}, {args.camera}, "
              f"{expert_beads:.0%} beads)")
        print(f"{'group':>8} {'return':>16} {'beads':>6}")
        for g, row in groups.items():
            print(f"{g:>8} {row['return_mean']:9.1f} +- {row['return_std']:4.1f} "
                  f"{row['beads_mean']:6.0%}")
        print(f"AUC (success >= {SUCCESS:.0%} beads vs not): {results[path]['auc']:.3f}   "
              f"Spearman(return, beads): {results[path]['spearman']:.3f}")
        for k, g in enumerate(GROUPS):
            ax.plot(np.arange(1, args.steps + 1), per_step[k].mean(0), label=g)
        ax.set(title=Path(path).parent.name, xlabel="step", ylabel="reward (normalised)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "reward_check.png", dpi=100)
    meta = {"expert_seed": args.expert_seed, "camera": args.camera, "steps": args.steps,
            "episodes_per_group": args.episodes, "seed": args.seed, "success_threshold": SUCCESS,
            "beads": {g: beads[k].tolist() for k, g in enumerate(GROUPS)}}
    (out / "reward_check.json").write_text(json.dumps({**meta, "checkpoints": results}, indent=2))
    print(f"\nwrote {out / 'reward_check.json'} and {out / 'reward_check.png'}")
    return results


if __name__ == "__main__":
    main()
