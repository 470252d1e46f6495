"""Train AT-Net and the TCN baseline on the same data, seed and budget; compare them.

    python recipes/compare_embeddings.py                    # small backbone, 64 px, CPU budget
    python recipes/compare_embeddings.py preset=paper embedding.pretrained=/path/inception_v3.pth
    python recipes/compare_embeddings.py compare.variants=[atnet,att12,tcn] compare.name=ablation

Prints, side by side: the iterations each net needs to reach TCN's best validation alignment
error, the best checkpoint's alignment error on seen / unseen cameras, classification error,
training time. Writes <compare.root>/<compare.name>/comparison.md + .json, table.md + .json (the
paper's layout), validation_curves.png and each net's figures; the runs live beside them and are
resumed or reused when the command is run again. Keys: recipes/configs/embedding/compare.yaml and
base.yaml (applied to every variant).
"""

from __future__ import annotations

import sys
from pathlib import Path

import envs
from atnet_rl.config import parse_cli, run_cli
from atnet_rl.embedding_trainer import compare_embeddings, load_embedding_config
from atnet_rl.evaluation import ComparisonResult

CONFIG_DIR = Path(__file__).resolve().parent / "configs" / "embedding"


def main(argv: list[str]) -> ComparisonResult:
    variant, overrides, positional = parse_cli(argv)
    if variant is not None or positional:
        raise SystemExit("use key=value overrides (compare.variants=[...] picks the nets)")
    cfg = load_embedding_config(CONFIG_DIR, None, overrides, job="compare")
    envs.record_dataset_if_missing(cfg.data.root, cfg.data.record, seed=cfg.seed,
                                   image_size=cfg.embedding.image_size)
    result = compare_embeddings(CONFIG_DIR, overrides)
    print(result.markdown)
    print(f"tables, figures and runs in {result.out_dir}")
    return result


if __name__ == "__main__":
    run_cli(main, sys.argv[1:], __doc__, "recipes/configs/embedding/compare.yaml")
