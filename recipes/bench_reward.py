"""Benchmark: does a reward source rank pours by how well they pour, and can it be gamed?

The groups, scorers and targets: :mod:`atnet_rl.evaluation.reward_check`. Writes
``reward_check.json`` and ``reward_check.png`` to ``--out``.

Usage:
    python recipes/bench_reward.py --checkpoint runs/train_embedding/atnet/best.pt
    python recipes/bench_reward.py --ceilings joints state
    python recipes/bench_reward.py --checkpoint a/best.pt b/best.pt --ceilings state --episodes 8
    python recipes/bench_reward.py --checkpoint a.pt b.pt --worst-case --expert-camera unseen_1 \\
        --agent-run runs/ddpg_pour/xview
"""

from __future__ import annotations

import argparse

import torch

import envs
from atnet_rl.agents.embedding_checks import EmbeddingMismatchError, check_cameras
from atnet_rl.evaluation.reward_check import CEILINGS, RewardCheck, run_reward_check
from atnet_rl.nets.checkpoint import read_checkpoint
from atnet_rl.transforms import ATNetEmbedding


def main(argv: list[str] | None = None) -> dict[str, dict]:
    """The command line: checks the options, then :func:`run_reward_check`."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", nargs="+", default=[], help="embedding checkpoints")
    parser.add_argument("--ceilings", nargs="+", default=[], choices=CEILINGS,
                        help="also score the perfect-reward ceilings (reward.source joints/state)")
    parser.add_argument("--expert-seed", type=int, default=10007,
                        help="layout and jitter seed of the expert video (ddpg_pour: expert.seed)")
    parser.add_argument("--camera", default="third_person_0", help="the agent's policy camera")
    parser.add_argument("--expert-camera", default=None,
                        help="film the reference expert from this camera (ddpg_pour: "
                             "expert.camera; default --camera); every group is still seen from "
                             "--camera")
    parser.add_argument("--worst-case", action="store_true",
                        help="also score the worst case of the --checkpoint rewards at each step "
                             "(the recipe's reward.ensemble: the first checkpoint is the run's "
                             "embedding, the others its members)")
    parser.add_argument("--steps", type=int, default=80, help="steps per episode")
    parser.add_argument("--episodes", type=int, default=5,
                        help="episodes per group (the reward issue asks for at least 5)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the policies' jitter and noise")
    parser.add_argument("--windows", nargs="+", type=int, default=[0],
                        help="reward.window values to score each scorer with (0: the paper's rule)")
    parser.add_argument("--agent-run", default=None,
                        help="a ddpg_pour run: its last --episodes training episodes, replayed, "
                             "are the agent group")
    parser.add_argument("--random-scenes", action="store_true",
                        help="every group but hack in its own scene (ddpg_pour: env.layout=random, "
                             "the path of a user's video), the reference expert in its own")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--out", default="runs/bench_reward", help="output folder")
    args = parser.parse_args(argv)
    if not args.checkpoint and not args.ceilings:
        parser.error("nothing to score: give --checkpoint and/or --ceilings")
    if args.worst_case and len(set(args.checkpoint)) < 2:
        parser.error("--worst-case needs at least two different --checkpoint files")
    if args.expert_camera is not None and args.expert_camera not in envs.CAMERAS:
        parser.error(f"--expert-camera {args.expert_camera!r} is not a camera of the pour world; "
                     f"expected one of {list(envs.CAMERAS)}")
    torch.set_num_threads(args.threads)
    for path in args.checkpoint:
        try:  # scored in a world drawn otherwise than its demos, the numbers would mean nothing
            checkpoint = read_checkpoint(path)
            check_cameras(checkpoint, args.camera, path)
        except EmbeddingMismatchError as err:
            parser.error(str(err))
    embeddings = {path: ATNetEmbedding(path) for path in args.checkpoint}
    sizes = {e.image_size for e in embeddings.values()}
    if len(sizes) > 1:
        parser.error(f"the checkpoints take different image sizes {sorted(sizes)}")
    spec = RewardCheck(tuple(args.ceilings), args.expert_seed, args.camera, args.expert_camera,
                       args.worst_case, args.steps, args.episodes, args.seed,
                       tuple(args.windows), args.agent_run, args.out, args.random_scenes)
    return run_reward_check(spec, embeddings)


if __name__ == "__main__":
    main()
