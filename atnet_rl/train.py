"""Training an embedding net (AT-Net or the multi-view TCN baseline) on multi-view videos.

:func:`train_embedding` is the whole job as one library call: it opens the train and validation
splits, builds the net, trains it with the N-pair loss (REFERENCE 3) on time-contrastive batches,
measures the validation alignment error (REFERENCE 4) every ``train.eval_every`` iterations in
eval mode, stops early when it has not improved for ``train.patience`` evaluations, and writes
``best.pt`` and ``last.pt``, ``metrics.csv`` and ``config.yaml`` into ``<run.root>/<run.name>/``.

Checkpoints are the net's own checkpoint dict (``{"architecture", "config", "state_dict"}``, so
:func:`atnet_rl.nets.load_embedding_net` reads them) plus the optimizer state, the step, the torch
RNG state, the early-stopping state, the validation history and the training config. The batch
sampler needs no saved state: batch ``k`` is a function of ``(seed + rank, k)``
(:class:`atnet_rl.data.TimeContrastiveSampler`). So a run killed at any point resumes from
``last.pt`` and reproduces, on the same machine and thread count, the losses of a run that was
never interrupted; a finished run found in its directory is reused without training.

Under ``torchrun --nproc_per_node=N`` the same call trains with DistributedDataParallel (gloo on
CPU, nccl on GPU): every rank draws its own batches (sampler seed ``seed + rank``), gradients are
averaged, rank 0 validates, logs and writes the checkpoints, and the early-stopping decision is
broadcast so every rank stops at the same step. The N-pair negatives of a rank are the other pairs
of its own batch (no cross-rank gathering), as in single-process training with that batch size.

Choices of ours: the anchors and positives go through the net as one batch of 2N images (one set
of batch-norm statistics, as the TCN reference's 32-image batches); the default learning rate of
the ``small`` backbone trained from scratch is 1e-3 (the TCN reference's 1e-4 with a frozen
pretrained Inception is the ``paper`` preset), since a randomly initialised backbone at 1e-4
learns several times slower on two CPU cores.

Examples:
    >>> cfg = load_embedding_config("recipes/configs/embedding", "tcn",
    ...                             ["data.root=runs/datasets/pour"])  # doctest: +SKIP
    >>> result = train_embedding(cfg)  # doctest: +SKIP
    >>> result.best_checkpoint, result.best_val_error  # doctest: +SKIP
    (PosixPath('runs/train_embedding/tcn/best.pt'), 0.071)
"""

from __future__ import annotations

import json
import math
import os
import random
import resource
import shutil
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from omegaconf import DictConfig, OmegaConf
from torch.nn.parallel import DistributedDataParallel
from tqdm.auto import tqdm

from atnet_rl import viz
from atnet_rl.config import ConfigError, apply_overrides, save_config, to_dict
from atnet_rl.data import MultiViewVideos, TimeContrastiveSampler
from atnet_rl.evaluation import (
    embed_dataset,
    evaluate_checkpoint,
    evaluation_options,
    write_tables,
)
from atnet_rl.logging import RunLogger
from atnet_rl.losses import npairs_loss
from atnet_rl.metrics import alignment_error
from atnet_rl.nets import TCN, ATNet, EmbeddingNet
from atnet_rl.nets.checkpoint import read_checkpoint, write_atomic

BASE_CONFIG = "base.yaml"
StepCallback = Callable[[int, float, EmbeddingNet], None]
BEST, LAST = "best.pt", "last.pt"
ARCHITECTURES: dict[str, type[EmbeddingNet]] = {"ATNet": ATNet, "TCN": TCN}
# Keys of the ``embedding`` block that only one architecture takes; the other ignores them.
ONLY_KEYS = {"ATNet": ("levels", "normalization", "extended", "width"), "TCN": ("bn_momentum",)}


# -- config ------------------------------------------------------------------------------------


def _as_overrides(node: Any, prefix: str = "") -> list[str]:
    """A nested mapping as ``key=value`` strings (values JSON, which YAML parses back)."""
    if isinstance(node, Mapping):
        items = []
        for key, value in node.items():
            items.extend(_as_overrides(value, f"{prefix}{key}."))
        return items
    return [f"{prefix[:-1]}={json.dumps(node)}"]


def _load_yaml(path: Path) -> DictConfig:
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    node = OmegaConf.load(path)
    if not isinstance(node, DictConfig):
        raise ConfigError(f"config file {path} does not hold a mapping")
    return node


def _resolve_file(config_dir: Path, name: str) -> Path:
    path = Path(name)
    if path.suffix in (".yaml", ".yml") and path.is_file():
        return path
    path = config_dir / f"{name}.yaml"
    if not path.is_file():
        names = sorted(p.stem for p in config_dir.glob("*.yaml") if p.name != BASE_CONFIG)
        raise ConfigError(f"no config '{name}': {path} does not exist; available: {names}")
    return path


def load_embedding_config(
    config_dir: str | os.PathLike,
    variant: str | None = None,
    overrides: Sequence[str] = (),
    job: str | None = None,
) -> DictConfig:
    """The resolved embedding-training config: ``base.yaml`` and its layers.

    Layers, in order: ``base.yaml``; the job file (``job``, e.g. ``compare``: it may add its own
    top-level blocks and change base keys); the ``preset=NAME`` block of ``base.yaml``'s
    ``presets``; the variant file (``variant``, e.g. ``tcn``: only keys that exist in the base);
    the remaining ``key=value`` overrides. The preset comes before the variant so that a variant's
    defining keys (``resnet``'s backbone) survive ``preset=paper``.

    Args:
        config_dir: the folder holding ``base.yaml`` and the variant files.
        variant: a variant name (file ``<config_dir>/<variant>.yaml``) or a path to a YAML file;
            None trains the base config (AT-Net Att123).
        overrides: ``key=value`` strings, ``preset=NAME`` among them.
        job: a job file name whose extra blocks the calling recipe reads.

    Raises:
        ConfigError: a missing file, unknown preset, or unknown key (named, with the nearest
            valid one).
    """
    config_dir = Path(config_dir)
    cfg = _load_yaml(config_dir / BASE_CONFIG)
    if job is not None:
        cfg = OmegaConf.merge(cfg, _load_yaml(_resolve_file(config_dir, job)))
    presets = cfg.pop("presets", None) or {}
    OmegaConf.set_struct(cfg, True)
    rest = []
    for text in overrides:
        key, sep, value = text.partition("=")
        if key.strip() != "preset":
            rest.append(text)
            continue
        if value not in presets:
            raise ConfigError(f"unknown preset '{value}'; available: {sorted(presets) or 'none'}")
        apply_overrides(cfg, _as_overrides(presets[value]), source=f"preset '{value}'")
    if variant is not None:
        path = _resolve_file(config_dir, variant)
        layer = OmegaConf.to_container(_load_yaml(path))
        apply_overrides(cfg, _as_overrides(layer), source=f"variant file {path}")
    apply_overrides(cfg, rest)
    return cfg


def parse_cli(argv: Sequence[str]) -> tuple[str | None, list[str], list[str]]:
    """Split recipe arguments into (``config=NAME`` value, ``key=value`` overrides, positionals).

    Examples:
        >>> parse_cli(["config=tcn", "seed=1", "runs/x/best.pt"])
        ('tcn', ['seed=1'], ['runs/x/best.pt'])
    """
    variant, overrides, positional = None, [], []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep:
            positional.append(arg)
        elif key == "config":
            variant = value
        else:
            overrides.append(arg)
    return variant, overrides, positional


# -- building ----------------------------------------------------------------------------------


def build_net(embedding: Mapping[str, Any]) -> EmbeddingNet:
    """The net an ``embedding`` config block describes (``architecture`` ATNet or TCN).

    Keys meant for the other architecture are left out, and so is every key set to null (the
    constructor's default applies: all of them default to None except TCN's ``bn_momentum``).
    """
    options = {k: v for k, v in dict(embedding).items() if v is not None}
    name = options.pop("architecture")
    if name not in ARCHITECTURES:
        raise ConfigError(
            f"embedding.architecture must be one of {sorted(ARCHITECTURES)}, got {name!r}"
        )
    for other, keys in ONLY_KEYS.items():
        if other != name:
            for key in keys:
                options.pop(key, None)
    if "levels" in options:
        options["levels"] = tuple(options["levels"])
    return ARCHITECTURES[name](**options)


def _device(setting: str, local_rank: int) -> torch.device:
    if setting == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    device = torch.device(setting)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", local_rank)
    return device


@dataclass
class _Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    owns_group: bool = False

    @property
    def active(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _setup_distributed(device_setting: str) -> _Distributed:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if dist.is_available() and dist.is_initialized():
        return _Distributed(dist.get_rank(), dist.get_world_size(),
                            int(os.environ.get("LOCAL_RANK", dist.get_rank())))
    if world <= 1:
        return _Distributed()
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    uses_cuda = _device(device_setting, local_rank).type == "cuda"
    if uses_cuda:
        torch.cuda.set_device(local_rank)
    dist.init_process_group(backend="nccl" if uses_cuda else "gloo")
    return _Distributed(dist.get_rank(), dist.get_world_size(), local_rank, owns_group=True)


# -- checkpoints -------------------------------------------------------------------------------


def _rng_state() -> dict[str, Any]:
    state: dict[str, Any] = {"torch": torch.get_rng_state(), "python": list(random.getstate()[1])}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    random.setstate((3, tuple(state["python"]), None))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _differences(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str = "") -> list[str]:
    keys = sorted(set(a) | set(b))
    out = []
    for key in keys:
        x, y = a.get(key), b.get(key)
        if isinstance(x, Mapping) and isinstance(y, Mapping):
            out.extend(_differences(x, y, f"{prefix}{key}."))
        elif (list(x) if isinstance(x, tuple) else x) != (list(y) if isinstance(y, tuple) else y):
            out.append(f"{prefix}{key}: checkpoint {x!r}, config {y!r}")
    return out


def _check_resumable(checkpoint: Mapping[str, Any], net: EmbeddingNet, path: Path) -> None:
    if checkpoint["architecture"] != net.architecture:
        raise ValueError(
            f"{path} holds a {checkpoint['architecture']} checkpoint but the config asks for "
            f"{net.architecture} (embedding.architecture); use another run.name, or "
            "run.resume=false to start over"
        )
    differences = _differences(checkpoint["config"], net.config)
    if differences:
        raise ValueError(
            f"{path} was trained with another net config than the one asked for: "
            f"{'; '.join(differences)}; use another run.name, or run.resume=false to start over"
        )


def _peak_memory_mib() -> float:
    # ru_maxrss is in KiB on Linux.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# -- training ----------------------------------------------------------------------------------


@dataclass
class TrainResult:
    """What :func:`train_embedding` returns.

    Attributes:
        run_dir: the run directory.
        best_checkpoint: ``best.pt`` (lowest validation alignment error).
        last_checkpoint: ``last.pt`` (the state training stopped in).
        step: iterations trained in all (over resumes).
        best_step: the iteration of ``best.pt``.
        best_val_error: its validation alignment error.
        history: one dict per validation: ``step``, ``val_alignment_error``, ``loss`` (mean
            training loss since the previous validation), ``time_s`` (training seconds so far).
        stopped_early: stopped by early stopping (not by ``train.max_iterations``).
        reused: a finished run was found and nothing was trained.
        iterations_per_second: training iterations per second of this call (validation excluded).
        wall_time_s: seconds this call spent training and validating.
        peak_memory_mib: peak resident memory of this process (``ru_maxrss``).
        trainable_parameters: the net's trainable parameter count.
        train_time_s: training seconds over all calls that trained this run (validation
            excluded), as of the last checkpoint.
    """

    run_dir: Path
    best_checkpoint: Path
    last_checkpoint: Path
    step: int
    best_step: int
    best_val_error: float
    history: list[dict[str, Any]] = field(default_factory=list)
    stopped_early: bool = False
    reused: bool = False
    iterations_per_second: float = 0.0
    wall_time_s: float = 0.0
    peak_memory_mib: float = 0.0
    trainable_parameters: int = 0
    train_time_s: float = 0.0


def _open_split(cfg: DictConfig, split: str, role: str) -> MultiViewVideos:
    root = Path(cfg.data.root)
    try:
        dataset = MultiViewVideos(
            root, split=split, image_size=int(cfg.embedding.image_size),
            max_length_diff=int(cfg.data.max_length_diff), cache_bytes=int(cfg.data.cache_bytes),
        )
    except FileNotFoundError as err:
        raise ValueError(
            f"data.root={root} has no {role} split '{split}' (data.{role}_split): {err}; record "
            "demos first (envs.make_dataset) or point data.root at a folder of multi-view videos"
        ) from err
    if len(dataset) == 0:
        raise ValueError(f"the {role} split '{split}' of data.root={root} holds no sequences")
    return dataset


def _result(run_dir: Path, state: Mapping[str, Any], **extra: Any) -> TrainResult:
    return TrainResult(
        run_dir=run_dir, best_checkpoint=run_dir / BEST, last_checkpoint=run_dir / LAST,
        step=int(state["step"]), best_step=int(state["best_step"]),
        best_val_error=float(state["best_val_error"]),
        history=[dict(h) for h in state["history"]],
        stopped_early=bool(state["stopped_early"]),
        trainable_parameters=int(state["trainable_parameters"]),
        train_time_s=float(state["train_time_s"]), **extra,
    )


def _finished(state: Mapping[str, Any], max_iterations: int) -> bool:
    return bool(state["stopped_early"]) or int(state["step"]) >= max_iterations


def train_embedding(
    cfg: DictConfig,
    callback: StepCallback | None = None,
) -> TrainResult:
    """Train (or resume, or reuse) the embedding run ``cfg`` describes.

    Args:
        cfg: a config with the blocks of ``recipes/configs/embedding/base.yaml`` (``seed``,
            ``run``, ``data``, ``embedding``, ``loss``, ``optim``, ``train``, ``eval``, ``logger``;
            see :func:`load_embedding_config`).
        callback: called as ``callback(step, loss, net)`` after every iteration on every rank
            (progress hooks, tests; ``net`` is the bare net, not the DDP wrapper); an exception it
            raises stops training as a kill would, without writing a checkpoint.

    Returns:
        A :class:`TrainResult` (the same on every rank).

    Raises:
        ValueError: before any training: a data split that is missing or empty, sequences too
            short or single-view for the batch settings, a ``last.pt`` of another architecture or
            net config than ``cfg`` asks for (with ``run.resume=true``), bad settings.
        ConfigError: an unknown ``embedding.architecture``.
    """
    distributed = _setup_distributed(str(cfg.train.device))
    try:
        return _train(cfg, distributed, callback)
    finally:
        if distributed.owns_group:
            dist.destroy_process_group()


def _train(
    cfg: DictConfig, distributed: _Distributed, callback: StepCallback | None
) -> TrainResult:
    main = distributed.main
    run_dir = Path(cfg.run.root) / str(cfg.run.name)
    max_iterations = int(cfg.train.max_iterations)
    eval_every = int(cfg.train.eval_every)
    if max_iterations < 1 or eval_every < 1:
        raise ValueError(
            f"train.max_iterations and train.eval_every must be >= 1, got {max_iterations} and "
            f"{eval_every}"
        )
    if int(cfg.train.num_threads) > 0:
        torch.set_num_threads(int(cfg.train.num_threads))
    device = _device(str(cfg.train.device), distributed.local_rank)

    # Everything that can be wrong is checked before the first iteration.
    train_data = _open_split(cfg, str(cfg.data.train_split), "train")
    val_data = _open_split(cfg, str(cfg.data.val_split), "val")
    seed = int(cfg.seed)
    torch.manual_seed(seed)
    net = build_net(to_dict(cfg.embedding))
    sampler = TimeContrastiveSampler(
        train_data, sequences_per_batch=int(cfg.data.sequences_per_batch),
        steps_per_sequence=int(cfg.data.steps_per_sequence), augment=bool(cfg.data.augment),
        seed=seed + distributed.rank, window=int(cfg.data.window),
    )
    last_path = run_dir / LAST
    checkpoint = None
    if bool(cfg.run.resume) and last_path.is_file():
        checkpoint = read_checkpoint(last_path)
        _check_resumable(checkpoint, net, last_path)
        if _finished(checkpoint, max_iterations):
            if main:
                print(f"{run_dir}: finished run found (step {checkpoint['step']}), reused")
            return _result(run_dir, checkpoint, reused=True)
        if int(checkpoint.get("world_size", 1)) != distributed.world_size:
            raise ValueError(
                f"{last_path} was written by a run of {checkpoint.get('world_size', 1)} processes, "
                f"this one has {distributed.world_size}; resume with the same number of "
                "processes, or use run.resume=false to start over"
            )
        saved = checkpoint["train_config"]
        changed = _differences(
            {k: v for k, v in saved.items() if k not in ("train", "run", "logger")},
            {k: v for k, v in to_dict(cfg).items() if k not in ("train", "run", "logger")},
        )
        if changed and main:
            warnings.warn(f"resuming {last_path} with a changed config: {'; '.join(changed)}",
                          stacklevel=2)
    elif main and run_dir.exists() and not bool(cfg.run.resume):
        for name in (BEST, LAST, "metrics.csv"):
            (run_dir / name).unlink(missing_ok=True)
        shutil.rmtree(run_dir / "wandb", ignore_errors=True)

    net.to(device)
    optimizer = torch.optim.Adam(net.param_groups(), lr=float(cfg.optim.lr))
    state: dict[str, Any] = {
        "step": 0, "best_step": 0, "best_val_error": math.inf, "evals_since_best": 0,
        "stopped_early": False, "history": [], "train_time_s": 0.0,
        "trainable_parameters": net.num_trainable_parameters(),
    }
    if checkpoint is not None:
        net.load_state_dict(checkpoint["state_dict"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        for key in state:
            state[key] = checkpoint[key]
        _set_rng_state(checkpoint["rng"][distributed.rank])
    else:
        # Dropout draws from the global generator: one stream per rank.
        torch.manual_seed(seed + distributed.rank)
    model: torch.nn.Module = net
    if distributed.active:
        model = DistributedDataParallel(
            net, device_ids=[device.index] if device.type == "cuda" else None
        )

    if main:
        run_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, run_dir / "config.yaml")
    logger = RunLogger(
        run_dir, project=str(cfg.logger.project), name=str(cfg.run.name), config=to_dict(cfg),
        use_wandb=bool(cfg.logger.wandb), enabled=main,
        resume_step=int(state["step"]) if checkpoint is not None else None,
    )
    try:
        return _loop(cfg, net, model, optimizer, sampler, val_data, state, run_dir, device,
                     distributed, logger, callback)
    finally:
        logger.close()


def _validate(net: EmbeddingNet, val_data: MultiViewVideos, cfg: DictConfig,
              device: torch.device) -> float:
    embeddings = embed_dataset(
        net, val_data, batch_size=int(cfg.eval.batch_size), device=device,
        frame_stride=int(cfg.eval.frame_stride), max_sequences=int(cfg.eval.max_sequences),
    )
    return float(alignment_error(embeddings))


def _loop(
    cfg: DictConfig,
    net: EmbeddingNet,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    sampler: TimeContrastiveSampler,
    val_data: MultiViewVideos,
    state: dict[str, Any],
    run_dir: Path,
    device: torch.device,
    distributed: _Distributed,
    logger: RunLogger,
    callback: StepCallback | None,
) -> TrainResult:
    main = distributed.main
    max_iterations = int(cfg.train.max_iterations)
    eval_every = int(cfg.train.eval_every)
    log_every = max(1, int(cfg.train.log_every))
    patience = int(cfg.train.patience)
    min_delta = float(cfg.train.min_delta)
    reg_lambda = float(cfg.loss.reg_lambda)
    start_step = int(state["step"])
    start_time = float(state["train_time_s"])
    losses_since_eval: list[float] = []
    window: list[float] = []
    train_time = 0.0
    started = time.perf_counter()
    progress = tqdm(
        total=max_iterations, initial=start_step, disable=not (main and bool(cfg.train.progress)),
        desc=f"train {cfg.run.name}", unit="it", dynamic_ncols=True,
    )
    net.train()
    batches = sampler.iterate(start_step)
    step = start_step
    while step < max_iterations:
        tick = time.perf_counter()
        batch = next(batches)
        anchor = batch["anchor"].to(device, non_blocking=True)
        positive = batch["positive"].to(device, non_blocking=True)
        embeddings = model(torch.cat([anchor, positive]))
        n = len(anchor)
        loss = npairs_loss(embeddings[:n], embeddings[n:], batch["labels"].to(device), reg_lambda)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        value = float(loss.detach())
        if not math.isfinite(value):
            raise FloatingPointError(
                f"training loss became {value} at step {step + 1} of {run_dir}; lower optim.lr "
                f"(now {cfg.optim.lr}) or resume from {run_dir / LAST}"
            )
        step += 1
        train_time += time.perf_counter() - tick
        losses_since_eval.append(value)
        window.append(value)
        progress.update(1)
        if callback is not None:
            callback(step, value, net)
        # Loss and validation of one step go into one metrics row.
        metrics: dict[str, float] = {}
        if step % log_every == 0 or step == max_iterations:
            metrics["loss"] = sum(window) / len(window)
            window = []
        if step % eval_every == 0 or step == max_iterations:
            stop = _evaluate_and_checkpoint(
                cfg, net, optimizer, val_data, state, run_dir, device, distributed, logger,
                step, losses_since_eval, start_time + train_time, patience, min_delta, metrics,
            )
            losses_since_eval = []
        else:
            stop = False
            if metrics:
                logger.log(metrics, step)
        if "loss" in metrics:
            progress.set_postfix(loss=f"{metrics['loss']:.4f}",
                                 best=f"{state['best_val_error']:.4f}")
        if stop:
            break
    progress.close()
    wall = time.perf_counter() - started
    trained = step - start_step
    speed = trained / train_time if train_time > 0 else 0.0
    peak = _peak_memory_mib()
    if main:
        print(
            f"{run_dir}: {trained} iterations in {wall:.1f} s ({speed:.2f} it/s training, "
            f"{trained / wall if wall > 0 else 0.0:.2f} it/s with validation); best validation "
            f"alignment error {state['best_val_error']:.4f} at step {state['best_step']}"
            f"{' (early stop)' if state['stopped_early'] else ''}; peak memory {peak:.0f} MiB"
            + (f", GPU {torch.cuda.max_memory_allocated(device) / 2**20:.0f} MiB"
               if device.type == "cuda" else "")
        )
    return _result(run_dir, state, iterations_per_second=speed, wall_time_s=wall,
                   peak_memory_mib=peak)


def _evaluate_and_checkpoint(
    cfg: DictConfig,
    net: EmbeddingNet,
    optimizer: torch.optim.Optimizer,
    val_data: MultiViewVideos,
    state: dict[str, Any],
    run_dir: Path,
    device: torch.device,
    distributed: _Distributed,
    logger: RunLogger,
    step: int,
    losses: list[float],
    train_time: float,  # training seconds over all resumes
    patience: int,
    min_delta: float,
    metrics: dict[str, float],
) -> bool:
    """Validate on rank 0, update early stopping, log ``metrics`` with the validation results,
    write the checkpoints; returns whether to stop."""
    main = distributed.main
    error = _validate(net, val_data, cfg, device) if main else 0.0
    if distributed.active:
        shared = torch.tensor([error], dtype=torch.float64, device=device)
        dist.broadcast(shared, src=0)
        error = float(shared.item())
    mean_loss = sum(losses) / len(losses) if losses else math.nan
    state["step"] = step
    state["train_time_s"] = train_time
    improved = error < float(state["best_val_error"]) - min_delta
    if improved:
        state["best_val_error"], state["best_step"], state["evals_since_best"] = error, step, 0
    else:
        state["evals_since_best"] = int(state["evals_since_best"]) + 1
    state["stopped_early"] = patience > 0 and int(state["evals_since_best"]) >= patience
    state["history"] = [*state["history"], {
        "step": step, "val_alignment_error": error, "loss": mean_loss,
        "time_s": train_time,
    }]
    rngs = [_rng_state()]
    if distributed.active:
        gathered: list[Any] = [None] * distributed.world_size
        dist.all_gather_object(gathered, rngs[0])
        rngs = gathered
    if main:
        metrics.update(val_alignment_error=error,
                       best_val_alignment_error=float(state["best_val_error"]))
        logger.log(metrics, step)
        checkpoint = {
            **net.checkpoint(),
            **state,
            "optimizer": optimizer.state_dict(),
            "rng": rngs,
            "world_size": distributed.world_size,
            "name": str(cfg.run.name),
            "train_config": to_dict(cfg),
        }
        if improved:
            write_atomic(checkpoint, run_dir / BEST)
        write_atomic(checkpoint, run_dir / LAST)
    return bool(state["stopped_early"])


# -- comparing nets ----------------------------------------------------------------------------


def iterations_to_reach(history: Sequence[Mapping[str, float]], target: float) -> int | None:
    """The first validated step whose alignment error is <= ``target`` (None: never).

    Examples:
        >>> iterations_to_reach([{"step": 100, "val_alignment_error": 0.3},
        ...                      {"step": 200, "val_alignment_error": 0.1}], 0.2)
        200
    """
    for entry in history:
        if float(entry["val_alignment_error"]) <= target:
            return int(entry["step"])
    return None


@dataclass
class ComparisonResult:
    """What :func:`compare_embeddings` returns.

    Attributes:
        out_dir: ``<compare.root>/<compare.name>``: one run dir per variant, the tables, figures.
        rows: one dict per variant: the :func:`~atnet_rl.evaluation.evaluate_checkpoint` row of
            its best checkpoint plus ``iterations_to_reference``, ``best_step``,
            ``best_val_error``, ``train_time_s``, ``iterations_per_second``, ``stopped_early``.
        reference: the variant whose best validation error is the target.
        target: that error.
        markdown: the side-by-side table. ``comparison.md`` holds it followed by the
            paper-layout table, ``comparison.json`` the rows; ``table.md``/``table.json`` are the
            paper-layout table alone.
        figure: ``validation_curves.png``.
    """

    out_dir: Path
    rows: list[dict[str, Any]]
    reference: str
    target: float
    markdown: str
    figure: Path


def comparison_markdown(rows: Sequence[Mapping[str, Any]], reference: str, target: float) -> str:
    """The side-by-side comparison table of :func:`compare_embeddings`."""

    def pct(value: float | None) -> str:
        return "n/a" if value is None else f"{100 * value:.2f}%"

    lines = [
        f"| Network | Iterations to reach {reference}'s best val. error ({pct(target)}) | "
        "Best val. error (iteration) | Alignment error seen | Alignment error unseen | "
        "Classification error | Training time | Training it/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        reach = r["iterations_to_reference"]
        lines.append(
            f"| {r['network']} | {'not reached' if reach is None else reach} | "
            f"{pct(r['best_val_error'])} ({r['best_step']}"
            f"{', early stop' if r['stopped_early'] else ''}) | "
            f"{pct(r['alignment_error_seen'])} | {pct(r['alignment_error_unseen'])} | "
            f"{pct(r['classification_error'])} | {r['train_time_s']:.0f} s | "
            f"{r['iterations_per_second']:.2f} |"
        )
    return "\n".join(lines)


def compare_embeddings(
    config_dir: str | os.PathLike, overrides: Sequence[str] = ()
) -> ComparisonResult:
    """Train every ``compare.variants`` net on the same data, seed and budget; compare them.

    Each variant's config is ``load_embedding_config(config_dir, variant, overrides,
    job="compare")`` with its run dir inside ``<compare.root>/<compare.name>/`` (so an interrupted
    comparison resumes, and a finished one is reused). Then each best checkpoint is evaluated
    (:func:`~atnet_rl.evaluation.evaluate_checkpoint`, the ``eval`` block), and the tables and
    the validation-curve figure are written.

    Args:
        config_dir: the folder of ``base.yaml``, ``compare.yaml`` and the variant files.
        overrides: ``key=value`` overrides for every variant (``preset=paper`` among them) and
            for the ``compare`` block.

    Returns:
        A :class:`ComparisonResult`.
    """
    config_dir = Path(config_dir)
    setup = load_embedding_config(config_dir, None, overrides, job="compare")
    variants = [str(v) for v in setup.compare.variants]
    reference = str(setup.compare.reference)
    if reference not in variants:
        raise ConfigError(f"compare.reference={reference!r} is not in compare.variants={variants}")
    out_dir = Path(setup.compare.root) / str(setup.compare.name)
    configs = {
        v: load_embedding_config(config_dir, v, [*overrides, f"run.root={out_dir}"], job="compare")
        for v in variants
    }
    names = [str(c.run.name) for c in configs.values()]
    if len(set(names)) != len(names):
        raise ConfigError(f"compare.variants give run names {names}; they must differ")
    results = {v: train_embedding(c) for v, c in configs.items()}
    target = results[reference].best_val_error
    device = _device(str(setup.train.device), 0)
    rows = []
    for variant, result in results.items():
        row = evaluate_checkpoint(
            result.best_checkpoint, configs[variant].data.root, name=variant,
            figures_dir=out_dir, **evaluation_options(configs[variant], device),
        )
        row.update(
            iterations_to_reference=iterations_to_reach(result.history, target),
            best_step=result.best_step, best_val_error=result.best_val_error,
            train_time_s=result.train_time_s, stopped_early=result.stopped_early,
            iterations_per_second=result.step / result.train_time_s if result.train_time_s else 0.0,
        )
        rows.append(row)
    write_tables(rows, out_dir)
    markdown = comparison_markdown(rows, reference, target)
    write_tables(rows, out_dir, stem="comparison", preamble=markdown)
    figure = viz.validation_curve_figure(
        {v: ([h["step"] for h in r.history], [h["val_alignment_error"] for h in r.history])
         for v, r in results.items()},
        out_dir / "validation_curves.png", target=target,
        title=f"validation alignment error ({out_dir.name})",
    )
    return ComparisonResult(out_dir, rows, reference, target, markdown, figure)
