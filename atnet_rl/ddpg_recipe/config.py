"""The types of the DDPG recipe's config: one dataclass per block of its YAML file.

The YAML file (``recipes/configs/ddpg_pour.yaml``) is the documented source of every default
(each key has its comment there); these dataclasses only give the types. Every leaf is
``MISSING`` here, and :func:`atnet_rl.config.load_config` (``schema=DDPGConfig``) refuses a YAML
file that lacks a key of the schema or holds one it does not declare, so the two cannot drift.
With the schema, ``cfg.env.image_size`` is an ``int`` where it is read, ``optim.lr_actor=1e-3`` a
``float``, and ``state.time_feature=1`` an error naming the key, the value and the type. A key
with a fixed set of values is a :class:`~enum.StrEnum` of them, built from the library's own
list (``collector.backend`` from ``atnet_rl.agents.collectors.BACKENDS``): ``threads`` there is
an error naming the key and the valid values, and a value read from the config compares, hashes
and formats as its string (``cfg.collector.backend == "single"``).

Examples:
    >>> cfg = load_config("recipes/configs/ddpg_pour.yaml", ["optim.lr_actor=1e-3"],
    ...                   schema=DDPGConfig)  # doctest: +SKIP
    >>> cfg.optim.lr_actor  # doctest: +SKIP
    0.001
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from omegaconf import MISSING

from atnet_rl.agents.actor_critic import ACTIVATIONS, EXPLORATION_KINDS
from atnet_rl.agents.collectors import BACKENDS
from atnet_rl.agents.ddpg import LOSS_FUNCTIONS, LOSS_KINDS
from atnet_rl.agents.reward_sources import REWARD_SOURCES
from envs.cameras import CAMERAS, SEEN_CAMERAS
from envs.dataset import DATASET_PRESETS
from envs.expert import FAILURE_KINDS


def choices(name: str, values: tuple[str, ...] | list[str]) -> type[StrEnum]:
    """A :class:`~enum.StrEnum` ``name`` whose members are ``values`` (each named as itself)."""
    return StrEnum(name, {value: value for value in values})


Layout = choices("Layout", ("expert", "random"))  # envs: the expert's scene, or a random one
SeenCamera = choices("SeenCamera", SEEN_CAMERAS)
Camera = choices("Camera", list(CAMERAS))
DatasetPresetName = choices("DatasetPresetName", list(DATASET_PRESETS))
Architecture = choices("Architecture", ("atnet", "tcn"))  # atnet_rl.nets.architecture_class
ShippedSet = choices("ShippedSet", ("auto", "one_view", "multi_view", "multi_scene"))
Failure = choices("Failure", FAILURE_KINDS)
RewardSource = choices("RewardSource", REWARD_SOURCES)
LossKind = choices("LossKind", LOSS_KINDS)
LossFunction = choices("LossFunction", LOSS_FUNCTIONS)
Activation = choices("Activation", list(ACTIVATIONS))
ExplorationKind = choices("ExplorationKind", EXPLORATION_KINDS)
Backend = choices("Backend", BACKENDS)

__all__ = [
    "BufferConfig", "CollectorConfig", "DDPGConfig", "DemoCounts", "DemosConfig",
    "EmbeddingCheckpoints", "EmbeddingConfig", "EnvConfig", "EvalConfig", "ExpertConfig",
    "ExplorationConfig", "LoggerConfig", "LossConfig", "NetworkConfig", "OptimConfig",
    "PopulationConfig", "RayConfig", "RewardConfig", "RunConfig", "StateConfig",
]  # fmt: skip


@dataclass
class RunConfig:
    root: str = MISSING
    name: str = MISSING
    checkpoint_every_frames: int = MISSING


@dataclass
class EnvConfig:
    image_size: int = MISSING
    policy_camera: SeenCamera = MISSING
    num_beads: int = MISSING
    max_episode_steps: int = MISSING
    layout: Layout = MISSING
    terminate_on_failure: bool = MISSING
    embedding_device: str = MISSING
    fuse_embeddings: bool = MISSING


@dataclass
class StateConfig:
    time_feature: bool = MISSING
    time_frequencies: int = MISSING
    target_cup: bool = MISSING


@dataclass
class DemoCounts:
    """Demos per split (the fields of :class:`envs.dataset.DatasetPreset`)."""

    train: int = MISSING
    train_failed: int = MISSING
    val: int = MISSING
    test: int = MISSING
    test_unseen: int = MISSING
    train_play: int = MISSING


@dataclass
class DemosConfig:
    root: str = MISSING
    preset: DatasetPresetName | None = MISSING
    counts: DemoCounts = field(default_factory=DemoCounts)
    workers: int = MISSING


@dataclass
class EmbeddingCheckpoints:
    atnet: str | None = MISSING
    tcn: str | None = MISSING


@dataclass
class EmbeddingConfig:
    architecture: Architecture = MISSING
    train: bool = MISSING
    checkpoints: EmbeddingCheckpoints = field(default_factory=EmbeddingCheckpoints)
    config_dir: str = MISSING
    output_root: str = MISSING
    iterations: int = MISSING
    eval_every: int = MISSING
    sequences_per_batch: int | None = MISSING
    steps_per_sequence: int | None = MISSING
    paper_preset: bool = MISSING
    pretrained: str | None = MISSING
    overrides: list[str] = MISSING
    shipped: ShippedSet = MISSING


@dataclass
class ExpertConfig:
    video: str | None = MISSING
    camera: Camera | None = MISSING
    seed: int = MISSING
    failure: Failure | None = MISSING
    fps: float | None = MISSING


@dataclass
class RewardConfig:
    source: RewardSource = MISSING
    ensemble: list[str] | None = MISSING
    scale: float = MISSING
    window: int = MISSING
    normalize: bool = MISSING


@dataclass
class BufferConfig:
    capacity: int = MISSING
    batch_size: int = MISSING
    alpha: float = MISSING
    beta: float = MISSING
    eps: float = MISSING


@dataclass
class LossConfig:
    kind: LossKind = MISSING
    policy_noise: float = MISSING
    noise_clip: float = MISSING
    policy_delay: int = MISSING
    gamma: float = MISSING
    n_steps: int = MISSING
    loss_function: LossFunction = MISSING
    target_update_eps: float = MISSING
    bootstrap_time_limit: bool = MISSING


@dataclass
class NetworkConfig:
    hidden_sizes: list[int] = MISSING
    activation: Activation = MISSING
    layer_norm: bool = MISSING


@dataclass
class PopulationConfig:
    size: int = MISSING


@dataclass
class ExplorationConfig:
    kind: ExplorationKind = MISSING
    sigma: float = MISSING
    sigma_end: float = MISSING
    annealing_frames: int = MISSING
    theta: float = MISSING
    dt: float = MISSING


@dataclass
class RayConfig:
    address: str | None = MISSING
    num_cpus: int | None = MISSING
    sync_timeout_s: float = MISSING


@dataclass
class CollectorConfig:
    backend: Backend = MISSING
    total_frames: int = MISSING
    frames_per_batch: int = MISSING
    init_random_frames: int = MISSING
    num_workers: int = MISSING
    num_collectors: int = MISSING
    ray: RayConfig = field(default_factory=RayConfig)


@dataclass
class OptimConfig:
    lr_actor: float = MISSING
    lr_critic: float = MISSING
    weight_decay: float = MISSING
    utd_ratio: float = MISSING
    max_grad_norm: float = MISSING
    lr_decay_to: float = MISSING


@dataclass
class LoggerConfig:
    use_wandb: bool = MISSING
    project: str = MISSING
    reward_window: int = MISSING


@dataclass
class EvalConfig:
    episodes: int = MISSING
    every_frames: int = MISSING
    background: bool = MISSING
    batched: bool = MISSING
    keep_best: bool = MISSING
    keep_tolerance: float = MISSING
    final_episodes: int = MISSING
    success_threshold: float = MISSING
    video_fps: float = MISSING


@dataclass
class DDPGConfig:
    """``recipes/configs/ddpg_pour.yaml`` (its ``presets`` block is not part of the config)."""

    seed: int = MISSING
    num_threads: int = MISSING
    compare: bool = MISSING
    run: RunConfig = field(default_factory=RunConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    state: StateConfig = field(default_factory=StateConfig)
    demos: DemosConfig = field(default_factory=DemosConfig)
    embedding: EmbeddingConfig = field(default_factory=EmbeddingConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    population: PopulationConfig = field(default_factory=PopulationConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
