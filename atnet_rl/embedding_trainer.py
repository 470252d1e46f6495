"""Training an embedding net (AT-Net or the multi-view TCN baseline) on multi-view videos.

:func:`train_embedding` is the whole job as one library call: it opens the train and validation
splits, builds the net, trains it with the N-pair loss on time-contrastive batches, measures the
validation alignment error every ``train.eval_every`` iterations in eval mode, stops early when
it has not improved by more than ``train.min_delta`` for ``train.patience`` validations, and
writes ``best.pt`` and ``last.pt``, ``metrics.csv`` and ``config.yaml`` into
``<run.root>/<run.name>/``. :class:`EmbeddingTrainer` holds the net, the optimiser and the
:class:`~atnet_rl.embedding_trainer_state.TrainState`; subclass it and override
:meth:`compute_loss` to train with another objective.

Checkpoints are the net's own checkpoint dict (``{"architecture", "config", "state_dict"}``, so
:func:`atnet_rl.nets.load_embedding_net` reads them) plus the optimizer state, the train state,
the torch RNG state of each rank and the training config. The batch sampler needs no saved state:
batch ``k`` is a function of ``(seed + rank, k)`` (:class:`atnet_rl.data.TimeContrastiveSampler`).
So a run killed at any point resumes from ``last.pt`` and reproduces, on the same machine and
thread count, the losses of a run that was never interrupted; a finished run found in its
directory is reused without training.

Under ``torchrun --nproc_per_node=N`` the same call trains with DistributedDataParallel (gloo on
CPU, nccl on GPU); rank 0 validates and writes, and every rank takes the same early-stopping
decision. docs/design.md has the details and the choices of ours.

Examples:
    >>> cfg = load_embedding_config("recipes/configs/embedding", "tcn",
    ...                             ["data.root=runs/datasets/pour"])  # doctest: +SKIP
    >>> result = train_embedding(cfg)  # doctest: +SKIP
    >>> result.best_checkpoint, result.best_val_error  # doctest: +SKIP
    (PosixPath('runs/train_embedding/tcn/best.pt'), 0.071)
"""

from __future__ import annotations

import math
import os
import shutil
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from torch.nn.parallel import DistributedDataParallel
from tqdm.auto import tqdm

from atnet_rl.config import ConfigError, MissingFileError, load_config, save_config, to_dict
from atnet_rl.data import MultiViewVideos, TimeContrastiveSampler, open_split
from atnet_rl.distributed import Distributed, resolve_device, setup_distributed
from atnet_rl.embedding_trainer_config import job_schema
from atnet_rl.embedding_trainer_state import (
    BEST,
    LAST,
    TrainResult,
    TrainState,
    check_resumable,
    config_differences,
    rng_state,
    set_rng_state,
)
from atnet_rl.evaluation import ComparisonResult, compare_runs, embed_dataset
from atnet_rl.files import torch_save
from atnet_rl.losses import time_contrastive_loss
from atnet_rl.memory import peak_memory_bytes
from atnet_rl.metrics import alignment_error
from atnet_rl.nets import EmbeddingNet, build_net
from atnet_rl.nets.checkpoint import read_checkpoint
from atnet_rl.run_logger import RunLogger

__all__ = [
    "BEST", "LAST", "ComparisonResult", "EmbeddingTrainer", "StepCallback", "TrainResult",
    "compare_embeddings", "load_embedding_config", "train_embedding",
]  # fmt: skip

StepCallback = Callable[[int, float, EmbeddingNet], None]
# Blocks that may change between a run and its resume without a warning.
RESUMABLE_BLOCKS = ("train", "run", "logger")


def load_embedding_config(
    config_dir: str | os.PathLike,
    variant: str | None = None,
    overrides: Sequence[str] = (),
    job: str | None = None,
) -> DictConfig:
    """:func:`atnet_rl.config.load_config` on ``<config_dir>/<job or "base">.yaml`` with the
    variant file (``"tcn"``: ``<config_dir>/tcn.yaml``, or a YAML path) as its layer, typed by
    the job's schema (:func:`atnet_rl.embedding_trainer_config.job_schema`)."""
    return load_config(Path(config_dir) / f"{job or 'base'}.yaml", overrides,
                       layers=[variant] if variant is not None else [], schema=job_schema(job))


def training_record(data: MultiViewVideos) -> dict[str, Any]:
    """What a checkpoint keeps of its training demos' meta.json: ``cameras``, the camera specs
    (eye, target, field of view) by camera, ``demo_seeds``, their reset seeds, and
    ``rendering``, how the pour world drew them (``envs.scene.rendering``; None for demos
    recorded before it was kept; absent for videos without camera specs, a user's own data set,
    whose cameras and seeds are empty too). An env whose cameras or drawing differ is told so
    before it uses the embedding, and an expert video is checked to be none of the training
    demos."""
    cameras: dict[str, dict[str, Any]] = {}
    seeds: set[int] = set()
    renderings: list[dict[str, Any] | None] = []
    for index in range(len(data)):
        meta = data.meta(index)
        cameras.update(meta.get("camera_specs", {}))
        if meta.get("seed") is not None:
            seeds.add(int(meta["seed"]))
        if meta.get("camera_specs"):
            drawn = meta.get("rendering")
            if drawn not in renderings:
                renderings.append(drawn)
    if len(renderings) > 1:
        raise ValueError(
            f"the training demos were drawn in {len(renderings)} ways ({renderings}): record "
            "them again with one (envs.make_dataset keeps only demos drawn as today)"
        )
    record: dict[str, Any] = {"cameras": cameras, "demo_seeds": sorted(seeds)}
    if renderings:
        record["rendering"] = renderings[0]
    return record


class EmbeddingTrainer:
    """Trains one embedding net on time-contrastive batches of ``cfg``'s dataset.

    Construction checks everything that can be wrong (settings, data splits, a ``last.pt`` of
    another net) before any training; :meth:`fit` resumes what it finds and trains. Attributes:
    ``cfg``, ``net`` (the bare net), ``model`` (``net``, or its DDP wrapper), ``optimizer``,
    ``sampler``, ``val_data``, ``state``, ``run_dir``, ``device``, ``distributed``.

    To train with another objective, override :meth:`compute_loss`.
    """

    def __init__(self, cfg: DictConfig, distributed: Distributed | None = None,
                 callback: StepCallback | None = None) -> None:
        self.cfg = cfg
        self.distributed = distributed or Distributed()
        self.callback = callback
        self.run_dir = Path(cfg.run.root) / cfg.run.name
        self.max_iterations = cfg.train.max_iterations
        self.eval_every = cfg.train.eval_every
        if self.max_iterations < 1 or self.eval_every < 1:
            raise ValueError(
                f"train.max_iterations and train.eval_every must be >= 1, got "
                f"{self.max_iterations} and {self.eval_every}"
            )
        if cfg.train.num_threads > 0:
            torch.set_num_threads(cfg.train.num_threads)
        self.device = resolve_device(cfg.train.device, self.distributed.local_rank)
        train_data = self._open(cfg.data.train_split, "data.train_split")
        self.record = training_record(train_data)
        self.val_data = self._open(cfg.data.val_split, "data.val_split")
        seed = cfg.seed
        torch.manual_seed(seed)  # the net's initial weights
        self.net = build_net(to_dict(cfg.embedding))
        if cfg.train.init_from is not None:
            self.record = self._start_from(Path(cfg.train.init_from))
        self.sampler = TimeContrastiveSampler(
            train_data, sequences_per_batch=cfg.data.sequences_per_batch,
            steps_per_sequence=cfg.data.steps_per_sequence, augment=cfg.data.augment,
            seed=seed + self.distributed.rank, window=cfg.data.window,
            align_successes=cfg.data.align_successes,
        )
        self.checkpoint: dict[str, Any] | None = None
        last = self.run_dir / LAST
        if cfg.run.resume and last.is_file():
            self.checkpoint = read_checkpoint(last)
            check_resumable(self.checkpoint, self.net, last, self.record)
        self.state = TrainState(trainable_parameters=self.net.num_trainable_parameters())
        self.model: torch.nn.Module = self.net
        self.optimizer: torch.optim.Optimizer | None = None
        self.logger: RunLogger  # made by fit(): it needs the resumed step

    def _start_from(self, path: Path) -> dict[str, Any]:
        """Loads the weights of the embedding checkpoint ``path`` (``train.init_from``) into the
        net, and returns the training record widened by what that checkpoint was trained on:
        its demos' seeds and cameras are the fine-tuned net's too (an expert video must be none
        of them)."""
        if not path.is_file():
            raise MissingFileError(f"train.init_from={path} does not exist")
        checkpoint = read_checkpoint(path)
        differences = config_differences(checkpoint["config"], self.net.config)
        if checkpoint["architecture"] != self.net.architecture or differences:
            found = [f"architecture {checkpoint['architecture']} != {self.net.architecture}"]
            raise ConfigError(
                f"train.init_from={path} holds another net than the config asks for: "
                + "; ".join(differences or found)
            )
        self.net.load_state_dict(checkpoint["state_dict"])
        record = dict(self.record)
        record["cameras"] = {**(checkpoint.get("cameras") or {}), **record["cameras"]}
        record["demo_seeds"] = sorted({*checkpoint.get("demo_seeds", []), *record["demo_seeds"]})
        return record

    def _open(self, split: str, setting: str) -> MultiViewVideos:
        return open_split(
            self.cfg.data.root, split, self.cfg.embedding.image_size, setting,
            max_length_diff=self.cfg.data.max_length_diff, cache_bytes=self.cfg.data.cache_bytes,
        )

    # -- the method to override ----------------------------------------------------------------

    def compute_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The training loss of one sampler batch (``anchor``, ``positive``, ``labels``):
        :func:`atnet_rl.losses.time_contrastive_loss`."""
        return time_contrastive_loss(self.model, batch, self.cfg.loss.reg_lambda, self.device,
                                     self.cfg.loss.view_gap)

    # -- resume --------------------------------------------------------------------------------

    def _resume(self) -> bool:
        """Restore ``last.pt`` (or start fresh); True when it holds a finished run."""
        cfg, checkpoint, last = self.cfg, self.checkpoint, self.run_dir / LAST
        if checkpoint is not None:
            if TrainState.from_checkpoint(checkpoint).finished(self.max_iterations):
                return True
            if int(checkpoint.get("world_size", 1)) != self.distributed.world_size:
                raise ValueError(
                    f"{last} was written by a run of {checkpoint.get('world_size', 1)} "
                    f"processes, this one has {self.distributed.world_size}; resume with the "
                    "same number of processes, or use run.resume=false to start over"
                )
            changed = config_differences(
                {k: v for k, v in checkpoint["train_config"].items() if k not in RESUMABLE_BLOCKS},
                {k: v for k, v in to_dict(cfg).items() if k not in RESUMABLE_BLOCKS},
            )
            if changed and self.distributed.main:
                warnings.warn(f"resuming {last} with a changed config: {'; '.join(changed)}",
                              stacklevel=3)
        elif self.distributed.main and self.run_dir.exists() and not cfg.run.resume:
            for name in (BEST, LAST, "metrics.csv"):
                (self.run_dir / name).unlink(missing_ok=True)
            shutil.rmtree(self.run_dir / "wandb", ignore_errors=True)
        self.net.to(self.device)
        self.optimizer = torch.optim.Adam(self.net.param_groups(), lr=cfg.optim.lr)
        if checkpoint is not None:
            self.net.load_state_dict(checkpoint["state_dict"])
            self.optimizer.load_state_dict(checkpoint["optimizer"])
            self.state = TrainState.from_checkpoint(checkpoint)
            set_rng_state(checkpoint["rng"][self.distributed.rank])
        else:
            torch.manual_seed(cfg.seed + self.distributed.rank)  # dropout: one stream per rank
        if self.distributed.active:
            self.model = DistributedDataParallel(
                self.net, device_ids=[self.device.index] if self.device.type == "cuda" else None
            )
        return False

    # -- the loop ------------------------------------------------------------------------------

    def fit(self) -> TrainResult:
        """Resume or start, train to ``train.max_iterations`` or an early stop; reuse a finished
        run. The callback's exception stops training as a kill would, without a checkpoint."""
        cfg, main = self.cfg, self.distributed.main
        if self._resume():
            state = TrainState.from_checkpoint(self.checkpoint or {})
            if main:
                print(f"{self.run_dir}: finished run found (step {state.step}), reused")
            return TrainResult.of(self.run_dir, state, reused=True)
        if main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            save_config(cfg, self.run_dir / "config.yaml")
        self.logger = RunLogger(
            self.run_dir, project=cfg.logger.project, name=cfg.run.name,
            config=to_dict(cfg), use_wandb=cfg.logger.wandb, enabled=main,
            resume_step=self.state.step if self.checkpoint is not None else None,
        )
        try:
            return self._loop()
        finally:
            self.logger.close()

    def _loop(self) -> TrainResult:
        cfg, main = self.cfg, self.distributed.main
        log_every = max(1, cfg.train.log_every)
        start_step, start_time = self.state.step, self.state.train_time_s
        losses_since_eval: list[float] = []
        window: list[float] = []
        train_time = 0.0
        started = time.perf_counter()
        progress = tqdm(
            total=self.max_iterations, initial=start_step, unit="it", dynamic_ncols=True,
            disable=not (main and cfg.train.progress), desc=f"train {cfg.run.name}",
        )
        self.net.train()
        batches: Iterator[dict[str, torch.Tensor]] = self.sampler.iterate(start_step)
        step = start_step
        while step < self.max_iterations:
            tick = time.perf_counter()
            value = self._train_step(next(batches), step)
            step += 1
            train_time += time.perf_counter() - tick
            losses_since_eval.append(value)
            window.append(value)
            progress.update(1)
            if self.callback is not None:
                self.callback(step, value, self.net)
            # Loss and validation of one step go into one metrics row.
            metrics: dict[str, float] = {}
            if step % log_every == 0 or step == self.max_iterations:
                metrics["loss"] = sum(window) / len(window)
                window = []
            stop = False
            if step % self.eval_every == 0 or step == self.max_iterations:
                mean_loss = (sum(losses_since_eval) / len(losses_since_eval)
                             if losses_since_eval else math.nan)
                stop = self.validate_and_checkpoint(step, mean_loss, start_time + train_time,
                                                    metrics)
                losses_since_eval = []
            elif metrics:
                self.logger.log(metrics, step)
            if "loss" in metrics:
                progress.set_postfix(loss=f"{metrics['loss']:.4f}",
                                     best=f"{self.state.best_val_error:.4f}")
            if stop:
                break
        progress.close()
        return self._summary(step - start_step, train_time, time.perf_counter() - started)

    def _train_step(self, batch: dict[str, torch.Tensor], step: int) -> float:
        assert self.optimizer is not None
        loss = self.compute_loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        value = float(loss.detach())
        if not math.isfinite(value):
            raise FloatingPointError(
                f"training loss became {value} at step {step + 1} of {self.run_dir}; lower "
                f"optim.lr (now {self.cfg.optim.lr}) or resume from {self.run_dir / LAST}"
            )
        return value

    def validation_error(self) -> float:
        """Alignment error of the validation split (eval mode, ``eval`` block's stride)."""
        embeddings = embed_dataset(
            self.net, self.val_data, batch_size=self.cfg.eval.batch_size,
            device=self.device, frame_stride=self.cfg.eval.frame_stride,
            max_sequences=self.cfg.eval.max_sequences,
        )
        return float(alignment_error(embeddings))

    def validate_and_checkpoint(self, step: int, mean_loss: float, train_time: float,
                                metrics: dict[str, float]) -> bool:
        """Validate on rank 0, update early stopping, log ``metrics`` with the validation
        results, write ``last.pt`` (and ``best.pt`` on an improvement); returns whether to stop.
        ``train_time``: training seconds over all resumes."""
        dist = self.distributed
        error = dist.broadcast_float(self.validation_error() if dist.main else 0.0, self.device)
        improved = self.state.record_validation(
            step, error, mean_loss, train_time, patience=self.cfg.train.patience,
            min_delta=self.cfg.train.min_delta,
        )
        rngs = dist.gather(rng_state())
        if dist.main:
            metrics.update(val_alignment_error=error,
                           best_val_alignment_error=self.state.best_val_error)
            self.logger.log(metrics, step)
            assert self.optimizer is not None
            checkpoint = {
                **self.net.checkpoint(), **self.state.as_dict(),
                "optimizer": self.optimizer.state_dict(), "rng": rngs,
                "world_size": dist.world_size, "name": self.cfg.run.name, **self.record,
                "train_config": to_dict(self.cfg),
            }
            if improved:
                torch_save(checkpoint, self.run_dir / BEST)
            torch_save(checkpoint, self.run_dir / LAST)
        return self.state.stopped_early

    def _summary(self, trained: int, train_time: float, wall: float) -> TrainResult:
        speed = trained / train_time if train_time > 0 else 0.0
        peak = peak_memory_bytes()["self"] / 2**20
        if self.distributed.main:
            gpu = (f", GPU {torch.cuda.max_memory_allocated(self.device) / 2**20:.0f} MiB"
                   if self.device.type == "cuda" else "")
            print(
                f"{self.run_dir}: {trained} iterations in {wall:.1f} s ({speed:.2f} it/s "
                f"training, {trained / wall if wall > 0 else 0.0:.2f} it/s with validation); "
                f"best validation alignment error {self.state.best_val_error:.4f} at step "
                f"{self.state.best_step}{' (early stop)' if self.state.stopped_early else ''}; "
                f"peak memory {peak:.0f} MiB{gpu}"
            )
        return TrainResult.of(self.run_dir, self.state, iterations_per_second=speed,
                              wall_time_s=wall, peak_memory_mib=peak)


def train_embedding(
    cfg: DictConfig,
    callback: StepCallback | None = None,
    trainer: type[EmbeddingTrainer] = EmbeddingTrainer,
) -> TrainResult:
    """Train (or resume, or reuse) the embedding run ``cfg`` describes.

    Args:
        cfg: a config with the blocks of ``recipes/configs/embedding/base.yaml`` (``seed``,
            ``run``, ``data``, ``embedding``, ``loss``, ``optim``, ``train``, ``eval``, ``logger``;
            see :func:`load_embedding_config`).
        callback: called as ``callback(step, loss, net)`` after every iteration on every rank
            (progress hooks, tests; ``net`` is the bare net, not the DDP wrapper); an exception it
            raises stops training as a kill would, without writing a checkpoint.
        trainer: the trainer class (a subclass overriding :meth:`EmbeddingTrainer.compute_loss`).

    Returns:
        A :class:`TrainResult` (the same on every rank).

    Raises:
        ValueError: before any training: a data split that is missing or empty, sequences too
            short or single-view for the batch settings, a ``last.pt`` of another architecture or
            net config than ``cfg`` asks for (with ``run.resume=true``), an unknown
            ``embedding.architecture``, bad settings.
    """
    distributed = setup_distributed(cfg.train.device)
    try:
        return trainer(cfg, distributed, callback).fit()
    finally:
        distributed.close()


def compare_embeddings(
    config_dir: str | os.PathLike, overrides: Sequence[str] = ()
) -> ComparisonResult:
    """Train every ``compare.variants`` net on the same data, seed and budget; compare them.

    Each variant's config is ``load_embedding_config(config_dir, variant, overrides,
    job="compare")`` with its run dir inside ``<compare.root>/<compare.name>/`` (so an interrupted
    comparison resumes, and a finished one is reused); then
    :func:`atnet_rl.evaluation.compare_runs` evaluates the best checkpoints and writes the tables
    and the validation-curve figure there.

    Args:
        config_dir: the folder of ``base.yaml``, ``compare.yaml`` and the variant files.
        overrides: ``key=value`` overrides for every variant (``preset=paper`` among them) and
            for the ``compare`` block.
    """
    setup = load_embedding_config(config_dir, None, overrides, job="compare")
    variants = list(setup.compare.variants)
    reference = setup.compare.reference
    if reference not in variants:
        raise ConfigError(f"compare.reference={reference!r} is not in compare.variants={variants}")
    out_dir = Path(setup.compare.root) / setup.compare.name
    configs = {
        v: load_embedding_config(config_dir, v, [*overrides, f"run.root={out_dir}"], job="compare")
        for v in variants
    }
    names = [c.run.name for c in configs.values()]
    if len(set(names)) != len(names):
        raise ConfigError(f"compare.variants give run names {names}; they must differ")
    results = {v: train_embedding(c) for v, c in configs.items()}
    return compare_runs(results, configs, reference, out_dir,
                        resolve_device(setup.train.device))
