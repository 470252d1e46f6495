"""Train an embedding net (AT-Net or the multi-view TCN baseline) on multi-view videos.

    python recipes/train_embedding.py                       # AT-Net Att123, small backbone, 64 px
    python recipes/train_embedding.py config=tcn            # the TCN baseline (any variant file)
    python recipes/train_embedding.py preset=paper embedding.pretrained=/path/inception_v3.pth
    python recipes/train_embedding.py data.root=/my/videos train.max_iterations=5000
    torchrun --nproc_per_node=2 recipes/train_embedding.py  # DistributedDataParallel

Configs: recipes/configs/embedding/base.yaml (every key commented) and one small file per variant
(atnet, att12, att23, att13, softmax, extended, resnet, tcn). The run goes to
runs/train_embedding/<run.name>/ (config.yaml, metrics.csv, best.pt, last.pt); running the same
command again resumes an interrupted run and reuses a finished one.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import envs
from atnet_rl.config import parse_cli, run_cli
from atnet_rl.embedding_trainer import TrainResult, load_embedding_config, train_embedding

CONFIG_DIR = Path(__file__).resolve().parent / "configs" / "embedding"


def main(argv: list[str]) -> TrainResult:
    variant, overrides, positional = parse_cli(argv)
    if positional:
        raise SystemExit(f"unexpected arguments {positional}; use key=value or config=NAME")
    cfg = load_embedding_config(CONFIG_DIR, variant, overrides)
    if int(os.environ.get("WORLD_SIZE", "1")) == 1:  # under torchrun, record the data first
        envs.record_dataset_if_missing(cfg.data.root, cfg.data.record, seed=cfg.seed,
                                       image_size=cfg.embedding.image_size)
    result = train_embedding(cfg)
    print(f"best checkpoint: {result.best_checkpoint} (step {result.best_step}, validation "
          f"alignment error {result.best_val_error:.4f})")
    return result


if __name__ == "__main__":
    run_cli(main, sys.argv[1:], __doc__, "recipes/configs/embedding/base.yaml")
