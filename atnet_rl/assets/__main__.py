"""``python -m atnet_rl.assets CHECKPOINT ARCHITECTURE [--to FILE]``: ship a trainer checkpoint (a
best.pt) as the package's checkpoint of that architecture, or as another file of this folder such
as a reward-ensemble member (:func:`atnet_rl.assets.ship`)."""

import argparse

from atnet_rl.assets import SHIPPED, ship


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint",
                        help="a trainer checkpoint (runs/train_embedding/<run>/best.pt)")
    parser.add_argument("architecture", choices=sorted(SHIPPED),
                        help="the architecture it ships as")
    parser.add_argument("--to", default=None,
                        help="write there instead (e.g. atnet_rl/assets/<a SHIPPED_ENSEMBLE name>)")
    args = parser.parse_args(argv)
    print(ship(args.checkpoint, args.architecture, args.to))


if __name__ == "__main__":
    main()
