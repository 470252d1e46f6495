"""Replay a DDPG run's training episodes as multi-view demos of a dataset's train split.

The run's own episodes (``atnet_rl.agents.agent_demos``), seen again by the first-person camera and
a seen third-person camera, become ``<dataset>/train/agent_<i>/`` play demos (``play_kind``
``"agent"``; ``--prefix`` names them otherwise, one prefix per run); an embedding trained on that
dataset then sees what the agent did to the scene.

Examples:
    python recipes/record_agent_demos.py runs/ddpg_pour/default   # 48, into runs/datasets/ddpg_pour
    python recipes/record_agent_demos.py runs/ddpg_pour/default --dataset runs/datasets/r1 --count 8
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python recipes/record_agent_demos.py` from a checkout
    sys.path.insert(0, str(ROOT))

from atnet_rl.agents.agent_demos import record_agent_demos  # noqa: E402


def main(argv: list[str]) -> list[Path]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a ddpg_pour run directory (config.yaml, replay_buffer_*/)")
    parser.add_argument("--dataset", default="runs/datasets/ddpg_pour",
                        help="dataset root; the demos go to <dataset>/train/agent_<i>/")
    parser.add_argument("--count", type=int, default=48, help="episodes to replay")
    parser.add_argument("--prefix", default="agent",
                        help="demo names <prefix>_<i>; one prefix per run whose episodes you add")
    args = parser.parse_args(argv)
    written = record_agent_demos(args.run, args.dataset, args.count, prefix=args.prefix)
    print(f"{len(written)} agent demos -> {Path(args.dataset) / 'train'}")
    return written


if __name__ == "__main__":
    main(sys.argv[1:])
