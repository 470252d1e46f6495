"""Evaluate embedding checkpoints: the paper's tables and figures.

    python recipes/evaluate_embedding.py runs/train_embedding/atnet/best.pt \
        runs/train_embedding/tcn/best.pt data.root=runs/datasets/pour

For each checkpoint: alignment error on the seen (eval.seen_split) and unseen
(eval.unseen_split) cameras, classification error per attribute and mean (eval.attributes;
`fullness` is not scored), Kendall's tau, trainable parameters, training iterations, and the
alignment error between the third-person views of seen demos filmed by several (a dataset
recorded with ``third_person_views=3``: an expert filmed from another angle and distance than
the agent's camera needs that one). Writes
<evaluate.out>/table.md and table.json (laid out like the paper's Tables I-III) and, per
checkpoint, <name>_attention.png (Fig. 4, AT-Net only) and <name>_alignment.png.
Keys: recipes/configs/embedding/evaluate.yaml (and the data / eval blocks of base.yaml).
"""

from __future__ import annotations

import sys
from pathlib import Path

from atnet_rl.config import parse_cli, run_cli
from atnet_rl.distributed import resolve_device
from atnet_rl.embedding_trainer import load_embedding_config
from atnet_rl.evaluation import evaluate_checkpoints, evaluation_options, markdown_table
from atnet_rl.evaluation.tables import percent

CONFIG_DIR = Path(__file__).resolve().parent / "configs" / "embedding"


def main(argv: list[str]) -> list[dict]:
    variant, overrides, positional = parse_cli(argv)
    if variant is not None:
        raise SystemExit("config= does not apply here: the checkpoints hold their nets")
    cfg = load_embedding_config(CONFIG_DIR, None, overrides, job="evaluate")
    checkpoints = [*cfg.evaluate.checkpoints, *positional]
    device = resolve_device(cfg.evaluate.device)
    rows = evaluate_checkpoints(
        checkpoints, cfg.data.root, cfg.evaluate.out, names=list(cfg.evaluate.names) or None,
        **evaluation_options(cfg, device),
    )
    print(markdown_table(rows))
    for row in rows:  # the expert filmed from another camera than the agent's needs this one
        across = row["alignment_error_across_views"]
        print(f"{row['network']}: alignment error between third-person views of "
              f"{cfg.eval.seen_split}: "
              + (percent(across) if across is not None else "n/a (its demos have one "
                 "third-person view each; record them with third_person_views=3)"))
    print(f"tables and figures in {cfg.evaluate.out}")
    return rows


if __name__ == "__main__":
    run_cli(main, sys.argv[1:], __doc__, "recipes/configs/embedding/evaluate.yaml")
