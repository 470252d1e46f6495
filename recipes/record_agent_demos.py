"""Replay a DDPG run's training episodes as multi-view demos of a dataset's train split.

The run's own episodes (``atnet_rl.agents.agent_demos``), seen again by the first-person camera and
a seen third-person camera, become ``<dataset>/train/agent_<i>/`` play demos (``play_kind``
``"agent"``; ``--prefix`` names them otherwise, one prefix per run); an embedding trained on that
dataset then sees what the agent did to the scene.

``--pours P --near-pours N`` chooses the episodes by outcome instead of spreading them over the
learning: P that poured (at least the run's ``eval.success_threshold`` of the beads in) and N that
nearly did, each spread over the learning; with ``data.align_successes`` the embedding then takes
the successful pours as positives at each step.

Examples:
    python recipes/record_agent_demos.py runs/ddpg_pour/default   # 48, into runs/datasets/ddpg_pour
    python recipes/record_agent_demos.py runs/ddpg_pour/default --dataset runs/datasets/r1 --count 8
    python recipes/record_agent_demos.py runs/ddpg_pour/default --pours 12 --near-pours 8
    python recipes/record_agent_demos.py runs/ddpg_pour/x7 --dataset runs/datasets/mv3 \
        --third-person-views 3
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python recipes/record_agent_demos.py` from a checkout
    sys.path.insert(0, str(ROOT))

from atnet_rl.agents.agent_demos import NEAR_POUR_FRACTION, record_agent_demos  # noqa: E402


def main(argv: list[str]) -> list[Path]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a ddpg_pour run directory (config.yaml, checkpoint.pt, "
                                    "replay_buffer_*/)")
    parser.add_argument("--dataset", default="runs/datasets/ddpg_pour",
                        help="dataset root; the demos go to <dataset>/train/agent_<i>/")
    parser.add_argument("--count", type=int, default=None,
                        help="episodes to replay, spread over the learning (48 without --pours "
                             "and --near-pours)")
    parser.add_argument("--pours", type=int, default=0,
                        help="episodes that poured (>= eval.success_threshold of the beads)")
    parser.add_argument("--near-pours", type=int, default=0,
                        help=f"episodes with >= {NEAR_POUR_FRACTION:g} of the beads in, fewer "
                             "than a pour")
    parser.add_argument("--prefix", default="agent",
                        help="demo names <prefix>_<i>; one prefix per run whose episodes you add")
    parser.add_argument("--third-person-views", type=int, default=1,
                        help="seen third-person cameras per demo, besides the first-person one "
                             "(for a multi-view embedding, as make_demos' third_person_views)")
    args = parser.parse_args(argv)
    by_outcome = args.pours > 0 or args.near_pours > 0
    count = 48 if args.count is None and not by_outcome else args.count
    try:
        written = record_agent_demos(args.run, args.dataset, count, prefix=args.prefix,
                                     pours=args.pours, near_pours=args.near_pours,
                                     third_person_views=args.third_person_views)
    except (FileNotFoundError, ValueError) as error:  # a run or a number that cannot work
        parser.error(" ".join(str(error).split()))
    print(f"{len(written)} agent demos -> {Path(args.dataset) / 'train'}")
    return written


if __name__ == "__main__":
    main(sys.argv[1:])
