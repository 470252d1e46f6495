"""The types of the embedding trainer's config (``recipes/configs/embedding/*.yaml``).

One dataclass per block of ``base.yaml``; the job files that extend it add one block each
(``compare.yaml``: :class:`CompareJobConfig`, ``evaluate.yaml``: :class:`EvaluateJobConfig`).
The YAML files are the documented source of every default (each key has its comment there);
these dataclasses only give the types: every leaf is ``MISSING`` here, and
:func:`atnet_rl.config.load_config` refuses a file that lacks a key of the schema or holds one it
does not declare, so the two cannot drift. The variant files (``tcn.yaml``, ...) and the
``presets`` block only change keys of these schemas.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from omegaconf import MISSING

from atnet_rl.config import ConfigError

__all__ = [
    "JOB_SCHEMAS", "CompareConfig", "CompareJobConfig", "DataConfig", "EmbeddingTrainConfig",
    "EvalConfig", "EvaluateConfig", "EvaluateJobConfig", "LoggerConfig", "LossConfig",
    "NetConfig", "OptimConfig", "RunConfig", "TrainLoopConfig", "job_schema",
]  # fmt: skip


@dataclass
class RunConfig:
    root: str = MISSING
    name: str = MISSING
    resume: bool = MISSING


@dataclass
class DataConfig:
    root: str = MISSING
    record: str | None = MISSING
    train_split: str = MISSING
    val_split: str = MISSING
    sequences_per_batch: int = MISSING
    steps_per_sequence: int = MISSING
    window: int = MISSING
    augment: bool = MISSING
    align_successes: bool = MISSING
    max_length_diff: int = MISSING
    cache_bytes: int = MISSING


@dataclass
class NetConfig:
    """The ``embedding`` block: the ATNet / TCN constructor's arguments."""

    architecture: str = MISSING
    backbone: str = MISSING
    levels: list[int] = MISSING
    normalization: str = MISSING
    extended: bool = MISSING
    width: int | None = MISSING
    bn_momentum: float | None = MISSING
    embedding_dim: int = MISSING
    image_size: int = MISSING
    pretrained: str | None = MISSING
    freeze_backbone: bool | None = MISSING


@dataclass
class LossConfig:
    reg_lambda: float = MISSING
    view_gap: float = MISSING


@dataclass
class OptimConfig:
    lr: float = MISSING


@dataclass
class TrainLoopConfig:
    """The ``train`` block."""

    max_iterations: int = MISSING
    init_from: str | None = MISSING
    eval_every: int = MISSING
    patience: int = MISSING
    min_delta: float = MISSING
    log_every: int = MISSING
    device: str = MISSING
    num_threads: int = MISSING
    progress: bool = MISSING


@dataclass
class EvalConfig:
    batch_size: int = MISSING
    frame_stride: int = MISSING
    max_sequences: int = MISSING
    seen_split: str = MISSING
    unseen_split: str | None = MISSING
    classification: bool = MISSING
    attributes: list[str] | None = MISSING
    exclude_attributes: list[str] = MISSING
    figure_frames: int = MISSING


@dataclass
class LoggerConfig:
    wandb: bool = MISSING
    project: str = MISSING


@dataclass
class EmbeddingTrainConfig:
    """``base.yaml`` (its ``presets`` block is not part of the config)."""

    seed: int = MISSING
    run: RunConfig = field(default_factory=RunConfig)
    data: DataConfig = field(default_factory=DataConfig)
    embedding: NetConfig = field(default_factory=NetConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainLoopConfig = field(default_factory=TrainLoopConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


@dataclass
class CompareConfig:
    variants: list[str] = MISSING
    reference: str = MISSING
    root: str = MISSING
    name: str = MISSING


@dataclass
class CompareJobConfig(EmbeddingTrainConfig):
    """``compare.yaml``: ``base.yaml`` and the ``compare`` block."""

    compare: CompareConfig = field(default_factory=CompareConfig)


@dataclass
class EvaluateConfig:
    checkpoints: list[str] = MISSING
    names: list[str] = MISSING
    out: str = MISSING
    device: str = MISSING


@dataclass
class EvaluateJobConfig(EmbeddingTrainConfig):
    """``evaluate.yaml``: ``base.yaml`` and the ``evaluate`` block."""

    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)


# The job files of recipes/configs/embedding/ (by stem) and their schemas.
JOB_SCHEMAS: dict[str, type] = {
    "base": EmbeddingTrainConfig, "compare": CompareJobConfig, "evaluate": EvaluateJobConfig,
}  # fmt: skip


def job_schema(job: str | None) -> type:
    """The schema of the job file ``<job>.yaml`` (None: ``base``)."""
    try:
        return JOB_SCHEMAS[job or "base"]
    except KeyError:
        raise ConfigError(
            f"no schema for the embedding job '{job}'; known jobs: {sorted(JOB_SCHEMAS)}"
        ) from None
