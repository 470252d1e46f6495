"""The DDPG recipe's stages before learning: input checks, demos, the expert video, the embedding.

Each stage is reused when its output is already on disk: the demo dataset (``envs.make_dataset``
keeps what is there), the recorded expert demo, the trained embedding checkpoint. Every check of
user input runs in :func:`check_inputs`, before any demo is recorded or any network trained.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import torch
from omegaconf import OmegaConf

from atnet_rl.agents.collectors import check_backend
from atnet_rl.agents.embedding_checks import (
    EmbeddingMismatchError,
    check_cameras,
    check_embedding,
)
from atnet_rl.agents.expert_video import (
    ExpertVideo,
    ExpertVideoError,
    demo_seed,
    expert_scene_seed,
    load_expert_video,
    record_expert_demo,
)
from atnet_rl.agents.reward_sources import check_reward_source
from atnet_rl.agents.throughput import StageTimer
from atnet_rl.assets import shipped_checkpoint, shipped_ensemble
from atnet_rl.config import ConfigError, MissingFileError, apply_layer, apply_overrides
from atnet_rl.ddpg_recipe.config import DDPGConfig
from atnet_rl.ddpg_recipe.factories import make_cluster
from atnet_rl.distributed import resolve_device
from atnet_rl.embedding_trainer import load_embedding_config, train_embedding
from atnet_rl.embedding_trainer_config import EmbeddingTrainConfig
from atnet_rl.nets import (
    ImageSizeError,
    check_image_size,
    load_embedding_net,
)
from atnet_rl.nets.checkpoint import read_checkpoint

# Integer keys and the least value each can take; a zero or negative count or interval would
# divide by zero, loop without end or report an untrained agent after the whole budget.
LEAST_INTS = {
    "run.checkpoint_every_frames": 1, "env.image_size": 1, "env.num_beads": 1,
    "env.max_episode_steps": 1, "collector.total_frames": 1, "collector.frames_per_batch": 1,
    "collector.init_random_frames": 0, "collector.num_workers": 1, "collector.num_collectors": 1,
    "buffer.capacity": 1, "buffer.batch_size": 1, "eval.final_episodes": 1,
    "eval.every_frames": 0, "logger.reward_window": 1, "demos.workers": 1, "reward.window": 0,
    "embedding.iterations": 1, "embedding.eval_every": 1, "exploration.annealing_frames": 0,
    "state.time_frequencies": 0, "num_threads": 0,
}  # fmt: skip
POSITIVE_FLOATS = ("reward.scale", "optim.lr_actor", "optim.lr_critic", "optim.utd_ratio",
                   "eval.video_fps", "collector.ray.sync_timeout_s")
SEED_KEYS = ("seed", "expert.seed")
SEED_END = 2**32  # numpy's seeds are 0 <= seed < 2**32


def check_inputs(cfg: DDPGConfig, architectures: Sequence[str]) -> ExpertVideo | None:
    """Every user input that can be wrong, checked before demos, training or anything else
    (the types and the choice keys' values were checked as the config loaded: ``DDPGConfig``).

    Returns:
        The user's expert video when ``expert.video`` is set (read and checked), else None.
    """
    check_run_name(cfg.run.name)
    check_numbers(cfg)
    try:
        check_reward_source(cfg.reward.source, user_video=cfg.expert.video is not None)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if cfg.population.size < 1:
        raise ConfigError(f"population.size must be a positive integer (1: the plain DDPG run), "
                          f"got {cfg.population.size!r}")
    if not 0.0 <= cfg.eval.keep_tolerance < 1.0:
        raise ConfigError(f"eval.keep_tolerance must be in [0, 1), got "
                          f"{cfg.eval.keep_tolerance!r}")
    if not 0.0 < cfg.optim.lr_decay_to <= 1.0:
        raise ConfigError(f"optim.lr_decay_to must be in (0, 1], got {cfg.optim.lr_decay_to!r}")
    check_embedding_device(cfg)
    if cfg.expert.camera is not None and cfg.expert.video is not None:
        raise ConfigError("expert.camera films the expert recorded here; your expert.video was "
                          "filmed already: use expert.camera=null")
    if cfg.expert.video is not None:
        try:
            expert_scene_seed(cfg.env.layout, cfg.expert.video, cfg.expert.seed)
        except ExpertVideoError as err:
            raise ConfigError(str(err)) from None
    c = cfg.collector
    check_backend(c.backend, make_cluster(cfg), c.num_collectors)
    if c.frames_per_batch % (c.num_workers * c.num_collectors):
        raise ConfigError(
            f"collector.frames_per_batch={c.frames_per_batch} must be a multiple of "
            f"collector.num_workers={c.num_workers}"
            + (f" times collector.num_collectors={c.num_collectors}"
               if c.num_collectors > 1 else "")
        )
    for name in architectures:
        path = embedding_source(cfg, name)
        if path is None:  # trained here
            pretrained = cfg.embedding.pretrained
            if pretrained is not None and not Path(pretrained).is_file():
                raise MissingFileError(f"embedding.pretrained={pretrained} does not exist (the "
                                       "backbone weights the embedding trained here starts from)")
            continue
        if not path.is_file():
            what = (f"embedding.checkpoints.{name}={path}" if cfg.embedding.checkpoints[name]
                    else f"the shipped {name} embedding {path} (a broken installation?)")
            raise MissingFileError(f"{what} does not exist")
        checkpoint = read_checkpoint(path)
        try:
            check_embedding(load_embedding_net(checkpoint), name, cfg.env.image_size, str(path))
            check_cameras(checkpoint, cfg.env.policy_camera, str(path))
        except (EmbeddingMismatchError, ImageSizeError) as err:
            if cfg.embedding.checkpoints[name] is not None:
                raise
            raise type(err)(f"{err} (the shipped {name} embedding; embedding.train=true trains "
                            "one for this env instead)") from None
    check_reward_ensemble(cfg, [embedding_source(cfg, name) for name in architectures])
    if cfg.expert.video is None:
        return None
    if cfg.expert.fps is not None and not cfg.expert.fps > 0:
        raise ConfigError(f"expert.fps must be a positive number, got {cfg.expert.fps!r}")
    return load_expert_video(cfg.expert.video, cfg.env.max_episode_steps,
                             image_size=cfg.env.image_size, fps=cfg.expert.fps)


def check_run_name(name: str) -> None:
    """Raises :class:`ConfigError` unless ``run.name`` is one path component: the run lands in
    ``run.root/run.name``, and ``../x`` or ``/x`` would put it (and its resume) elsewhere."""
    separators = [sep for sep in (os.sep, os.altsep, "/") if sep]
    if not name or name in (".", "..") or any(sep in name for sep in separators):
        raise ConfigError(f"run.name must be one folder name (no '/', not '.' or '..', not "
                          f"empty): the run lands in run.root/run.name; got {name!r}")


def check_numbers(cfg: DDPGConfig) -> None:
    """Raises :class:`ConfigError` for a count, interval, scale or seed out of its range
    (:data:`LEAST_INTS`, :data:`POSITIVE_FLOATS`, :data:`SEED_KEYS`), naming the key."""
    for key, least in LEAST_INTS.items():
        value = OmegaConf.select(cfg, key)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ConfigError(f"{key} must be an integer >= {least}, got {value!r}")
    for key in POSITIVE_FLOATS:
        value = OmegaConf.select(cfg, key)
        if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
            raise ConfigError(f"{key} must be a positive number, got {value!r}"
                              + (" (a negative scale pays the agent for moving away from the "
                                 "expert)" if key == "reward.scale" else ""))
    for key in SEED_KEYS:
        value = OmegaConf.select(cfg, key)
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < SEED_END:
            raise ConfigError(f"{key} must be an integer in [0, 2**32) (numpy's seeds), got "
                              f"{value!r}")
    if cfg.eval.every_frames and cfg.eval.episodes < 1:
        raise ConfigError(f"eval.episodes must be >= 1 with evaluations during training "
                          f"(eval.every_frames={cfg.eval.every_frames}), got {cfg.eval.episodes}")
    if cfg.buffer.batch_size > cfg.buffer.capacity:
        raise ConfigError(f"buffer.batch_size={cfg.buffer.batch_size} must not exceed "
                          f"buffer.capacity={cfg.buffer.capacity}")


def embedding_source(cfg: DDPGConfig, architecture: str) -> Path | None:
    """The checkpoint the run uses for ``architecture``: the user's (``embedding.checkpoints``),
    else the shipped one unless ``embedding.train``; None when it is to be trained here."""
    given = cfg.embedding.checkpoints[architecture]
    if given is not None:
        return Path(given)
    return None if cfg.embedding.train else shipped_checkpoint(architecture, shipped_set(cfg))


def shipped_set(cfg: DDPGConfig) -> str:
    """Which shipped embeddings the run starts from (``embedding.shipped``, a name of
    :data:`atnet_rl.assets.SHIPPED_SETS`): ``auto`` takes the multi-scene ones when the agent's
    scenes are not the expert's (``env.layout=random``), else the multi-view ones when the
    expert is filmed from another camera than the agent's (or is the user's video), else the
    one-view ones."""
    if cfg.embedding.shipped != "auto":
        return str(cfg.embedding.shipped)
    if cfg.env.layout == "random":
        return "multi_scene"
    elsewhere = cfg.expert.video is not None or expert_camera(cfg) != cfg.env.policy_camera
    return "multi_view" if elsewhere else "one_view"


def ensure_demos(cfg: DDPGConfig) -> Path:
    """The embedding's demo dataset, as long as the agent's episodes and with as many beads."""
    import envs
    from envs.dataset import DatasetPreset

    preset = cfg.demos.preset
    if preset is None:
        preset = DatasetPreset(**cfg.demos.counts)
    return Path(envs.make_dataset(
        cfg.demos.root, preset=preset, seed=cfg.seed, image_size=cfg.env.image_size,
        workers=cfg.demos.workers, num_beads=cfg.env.num_beads,
        max_episode_steps=cfg.env.max_episode_steps,
    ))


def dataset_seeds(root: Path) -> set[int]:
    """The reset seeds of every demo of the dataset (from their meta.json); with
    :func:`checkpoint_seeds`, what an expert video must not be."""
    seeds = set()
    for meta in root.glob("*/*/meta.json"):
        seed = json.loads(meta.read_text()).get("seed")
        if seed is not None:
            seeds.add(int(seed))
    return seeds


def _stale_expert(meta: dict, camera: str) -> bool:
    """An expert demo recorded before the task state was kept (or in its world-frame version),
    with other camera specs or with the beads drawn otherwise."""
    from envs import TASK_STATE_VERSION
    from envs.recording import camera_specs, same_rendering

    recorded = meta.get("camera_specs", {}).get(camera)
    return ("task_state" not in meta or meta.get("task_state_version", 1) != TASK_STATE_VERSION
            or recorded != camera_specs([camera])[camera]
            or not same_rendering(meta))


def checkpoint_seeds(path: Path) -> set[int]:
    """The reset seeds of the demos an embedding checkpoint was trained on (``demo_seeds``)."""
    return {int(seed) for seed in read_checkpoint(path).get("demo_seeds", [])}


def check_embedding_device(cfg: DDPGConfig) -> None:
    """Raises :class:`ConfigError` unless ``env.embedding_device`` names a device this machine
    has: ``cpu``, ``cuda``, ``cuda:N`` or ``auto`` (``cuda`` when torch sees one)."""
    setting = cfg.env.embedding_device
    valid = "cpu, cuda, cuda:N or auto (cuda when available)"
    try:
        device = resolve_device(str(setting))
    except RuntimeError:
        raise ConfigError(f"env.embedding_device must be {valid}, got {setting!r}") from None
    if device.type not in ("cpu", "cuda"):
        raise ConfigError(f"env.embedding_device must be {valid}, got {setting!r}")
    if device.type == "cuda" and cfg.collector.backend == "ray":
        raise ConfigError(f"collector.backend=ray runs its envs in Ray actors that ask for no "
                          f"GPU (Ray hides the GPUs from them): it needs "
                          f"env.embedding_device=cpu, got {setting!r}")
    if device.type == "cuda" and device.index >= torch.cuda.device_count():
        raise ConfigError(f"env.embedding_device={setting} but torch sees "
                          f"{torch.cuda.device_count()} CUDA devices here "
                          f"(torch.cuda.is_available() is {torch.cuda.is_available()}): use cpu "
                          "or auto")


def expert_camera(cfg: DDPGConfig) -> str:
    """The camera the recorded expert is filmed from: ``expert.camera``, else the policy camera."""
    return cfg.expert.camera or cfg.env.policy_camera


def ensemble_sources(cfg: DDPGConfig) -> list[Path]:
    """The reward ensemble's members: ``reward.ensemble``'s checkpoints, or with ``null`` the
    shipped members (:func:`atnet_rl.assets.shipped_ensemble`) where the run's reward is the
    shipped AT-Net's alone (``reward.source=embedding`` with the shipped embedding, not
    ``compare``), and none otherwise."""
    if cfg.reward.ensemble is not None:
        return [Path(p) for p in cfg.reward.ensemble]
    shipped = (cfg.reward.source == "embedding" and not cfg.compare
               and cfg.embedding.architecture == "atnet"
               and embedding_source(cfg, "atnet") == shipped_checkpoint("atnet", shipped_set(cfg)))
    return shipped_ensemble(shipped_set(cfg)) if shipped else []


def check_reward_ensemble(cfg: DDPGConfig, own: Sequence[Path | None] = ()) -> None:
    """Raises unless every member of the reward ensemble (:func:`ensemble_sources`) is an
    embedding checkpoint, other than the run's own (``own``) and each other, that can embed the
    env's policy camera, in a run whose reward is the policy camera's embedding
    (:class:`ConfigError`, or the checkpoint's :class:`EmbeddingMismatchError` /
    :class:`~atnet_rl.nets.ImageSizeError`)."""
    paths = ensemble_sources(cfg)
    if not paths:
        return
    if cfg.reward.source != "embedding" or cfg.compare:
        raise ConfigError(
            "reward.ensemble takes the worst case of the policy camera's embedding rewards: it "
            "needs reward.source=embedding and compare=false, got "
            f"reward.source={cfg.reward.source}, compare={cfg.compare}"
        )
    resolved = [p.resolve() for p in paths]
    mine = {p.resolve() for p in own if p is not None}
    repeated = sorted({str(p) for p, r in zip(paths, resolved, strict=True)
                       if resolved.count(r) > 1 or r in mine})
    if repeated:
        raise ConfigError(f"reward.ensemble={[str(p) for p in paths]} repeats {repeated} (the "
                          "run's own embedding is a member already)")
    for path in paths:
        if not path.is_file():
            raise MissingFileError(f"reward.ensemble: {path} does not exist")
        checkpoint = read_checkpoint(path)
        net = load_embedding_net(checkpoint)
        check_image_size(net.image_size, cfg.env.image_size,
                         f"the env camera (reward.ensemble checkpoint {path})", "env.image_size")
        check_cameras(checkpoint, cfg.env.policy_camera, str(path))


def ensure_demos_and_expert(cfg: DDPGConfig, architectures: Sequence[str],
                            user_video: ExpertVideo | None,
                            timer: StageTimer) -> tuple[Path | None, ExpertVideo]:
    """The demo dataset, recorded when an embedding is to be trained here (None otherwise), and
    the expert video (:func:`ensure_expert`), which must be none of the demos any of the run's
    embeddings, its reward ensemble's included, trained on; timed as stages ``demos`` and
    ``expert``."""
    sources = [embedding_source(cfg, name) for name in architectures]
    demo_seeds = set().union(*(checkpoint_seeds(s) for s in sources if s is not None),
                             *(checkpoint_seeds(p) for p in ensemble_sources(cfg)))
    dataset = None
    if None in sources:
        with timer.stage("demos"):
            dataset = ensure_demos(cfg)
        demo_seeds |= dataset_seeds(dataset)
    with timer.stage("expert"):
        return dataset, ensure_expert(cfg, demo_seeds, user_video)


def ensure_expert(cfg: DDPGConfig, demo_seeds: set[int],
                  user_video: ExpertVideo | None) -> ExpertVideo:
    """The expert video: the user's, or one recorded from :func:`expert_camera` with a seed that
    none of ``demo_seeds`` (the embeddings' training demos) is. A user's demo directory that
    names its seed must not be one of ``demo_seeds`` either."""
    if user_video is not None:
        seed = demo_seed(user_video.source) if user_video.source.is_dir() else None
        if seed in demo_seeds:
            raise ConfigError(
                f"expert.video={user_video.source} was recorded with seed {seed}, the seed of a "
                "demo the embedding trained on: the expert video must be one it never saw"
            )
        return user_video
    seed = cfg.expert.seed
    if seed in demo_seeds:
        raise ConfigError(
            f"expert.seed={seed} is the seed of a demo the embedding trained on: the expert "
            "video must be one it never saw; pick another expert.seed"
        )
    return _expert_from(cfg, expert_camera(cfg))


def _expert_from(cfg: DDPGConfig, camera: str) -> ExpertVideo:
    """The recorded expert demo of ``cfg`` seen from ``camera`` (recorded when missing)."""
    seed, failure = cfg.expert.seed, cfg.expert.failure
    steps, size = cfg.env.max_episode_steps, cfg.env.image_size
    name = f"seed{seed}_{camera}_{size}px_{steps}steps_{failure or 'success'}"
    directory = Path(cfg.run.root) / "experts" / name
    meta = directory / "meta.json"
    if meta.is_file() and _stale_expert(json.loads(meta.read_text()), camera):
        shutil.rmtree(directory)
    if not meta.is_file():
        record_expert_demo(directory, seed, camera, size, cfg.env.num_beads, steps,
                           failure=failure)
    return load_expert_video(directory, steps, image_size=size)


# embedding.* keys passed on to the embedding trainer as data.* when not null
BATCH_SHAPE_KEYS = ("sequences_per_batch", "steps_per_sequence")


def trainer_config(cfg: DDPGConfig, architecture: str, dataset: Path,
                   config_dir: Path) -> EmbeddingTrainConfig:
    """The embedding trainer's typed config for this run's embedding: its ``config_dir`` files
    for ``architecture`` (and their paper preset with ``embedding.paper_preset``), this run's
    values set on it (each checked against the trainer's schema), then ``embedding.overrides``,
    which win."""
    trainer = load_embedding_config(config_dir, architecture,
                                    ["preset=paper"] if cfg.embedding.paper_preset else [])
    size, e = cfg.env.image_size, cfg.embedding
    data = {key: e[key] for key in BATCH_SHAPE_KEYS if e[key] is not None}
    ours = {
        "seed": cfg.seed,
        "run": {"root": e.output_root, "name": f"ddpg_pour_{architecture}_{size}px_seed{cfg.seed}"},
        "data": {"root": str(dataset), **data},
        "embedding": {"image_size": size,
                      **({"pretrained": e.pretrained} if e.pretrained else {})},
        "train": {"max_iterations": e.iterations, "eval_every": e.eval_every,
                  "num_threads": cfg.num_threads},
        "logger": {"wandb": cfg.logger.use_wandb},
    }
    apply_layer(trainer, OmegaConf.create(ours), source="the DDPG config")
    apply_overrides(trainer, e.overrides, source="embedding.overrides")
    return trainer


def ensure_embedding(cfg: DDPGConfig, architecture: str, dataset: Path | None,
                     config_dir: Path) -> Path:
    """The embedding checkpoint: :func:`embedding_source`'s, or trained here on ``dataset``
    (and reused when present)."""
    source = embedding_source(cfg, architecture)
    if source is not None:
        return source
    assert dataset is not None, "an embedding trained here needs the demos"
    size = cfg.env.image_size
    result = train_embedding(trainer_config(cfg, architecture, dataset, config_dir))
    check_embedding(load_embedding_net(result.best_checkpoint), architecture, size,
                    str(result.best_checkpoint))
    return Path(result.best_checkpoint)
