"""What an embedding run carries from one validation to the next, across a resume, and returns.

:class:`TrainState` is the counters, the early-stopping state and the validation history; it is
saved flat into every checkpoint beside the net, the optimiser and the RNG states, so
``TrainState.from_checkpoint(torch.load(...))`` restores it. :func:`check_resumable` refuses a
``last.pt`` that holds another net than the config asks for, before anything is trained.
:class:`TrainResult` is what a finished (or reused) run returns.

Examples:
    >>> state = TrainState()
    >>> [state.record_validation(step, error, loss=1.0, train_time_s=0.0, patience=2,
    ...                          min_delta=0.05)
    ...  for step, error in ((10, 0.4), (20, 0.38), (30, 0.3))]
    [True, False, True]
    >>> state.best_step, state.evals_since_best, state.stopped_early
    (30, 0, False)
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch

from atnet_rl.nets import EmbeddingNet

BEST, LAST = "best.pt", "last.pt"


@dataclass
class TrainState:
    """Counters and early stopping of one run.

    Attributes:
        step: iterations trained so far (over resumes).
        best_step: the step of ``best.pt``.
        best_val_error: its validation alignment error (``inf`` before the first validation).
        evals_since_best: validations since the last improvement.
        stopped_early: early stopping ended the run.
        history: one dict per validation: ``step``, ``val_alignment_error``, ``loss`` (mean
            training loss since the previous validation), ``time_s`` (training seconds so far).
        train_time_s: training seconds over all resumes, validation excluded.
        trainable_parameters: the net's trainable parameter count.
    """

    step: int = 0
    best_step: int = 0
    best_val_error: float = math.inf
    evals_since_best: int = 0
    stopped_early: bool = False
    history: list[dict[str, float]] = field(default_factory=list)
    train_time_s: float = 0.0
    trainable_parameters: int = 0

    def record_validation(self, step: int, error: float, loss: float, train_time_s: float,
                          patience: int, min_delta: float) -> bool:
        """Record a validation at ``step``; returns whether it improved on the best.

        An improvement lowers the best error by more than ``min_delta``; ``patience``
        validations in a row without one stop the run (``patience=0``: never).
        """
        self.step, self.train_time_s = int(step), float(train_time_s)
        improved = error < self.best_val_error - min_delta
        if improved:
            self.best_val_error, self.best_step, self.evals_since_best = float(error), int(step), 0
        else:
            self.evals_since_best += 1
        self.stopped_early = patience > 0 and self.evals_since_best >= patience
        self.history = [*self.history, {"step": int(step), "val_alignment_error": float(error),
                                        "loss": float(loss), "time_s": float(train_time_s)}]
        return improved

    def finished(self, max_iterations: int) -> bool:
        return self.stopped_early or self.step >= max_iterations

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_checkpoint(cls, checkpoint: Mapping[str, Any]) -> TrainState:
        """The state saved in a checkpoint dict (its other keys are ignored)."""
        state = cls(**{f.name: checkpoint[f.name] for f in fields(cls)})
        state.history = [dict(h) for h in state.history]
        return state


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
        history: one dict per validation (:attr:`TrainState.history`).
        stopped_early: stopped by early stopping (not by ``train.max_iterations``).
        reused: a finished run was found and nothing was trained.
        iterations_per_second: training iterations per second of this call (validation excluded).
        wall_time_s: seconds this call spent training and validating.
        peak_memory_mib: peak resident memory of this process.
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

    @classmethod
    def of(cls, run_dir: Path, state: TrainState, **extra: Any) -> TrainResult:
        return cls(
            run_dir=run_dir, best_checkpoint=run_dir / BEST, last_checkpoint=run_dir / LAST,
            step=state.step, best_step=state.best_step, best_val_error=state.best_val_error,
            history=[dict(h) for h in state.history], stopped_early=state.stopped_early,
            trainable_parameters=state.trainable_parameters, train_time_s=state.train_time_s,
            **extra,
        )


def rng_state() -> dict[str, Any]:
    """This process's torch (CPU and CUDA) and Python RNG states, JSON/tensor only."""
    state: dict[str, Any] = {"torch": torch.get_rng_state(), "python": list(random.getstate()[1])}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    random.setstate((3, tuple(state["python"]), None))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def config_differences(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str = "") -> list[str]:
    """``"key: checkpoint A, config B"`` for every dotted key whose values differ.

    Examples:
        >>> config_differences({"net": {"levels": [1, 2], "dim": 32}},
        ...                    {"net": {"levels": (1, 2), "dim": 16}})
        ['net.dim: checkpoint 32, config 16']
    """
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, Mapping) and isinstance(y, Mapping):
            out.extend(config_differences(x, y, f"{prefix}{key}."))
        elif (list(x) if isinstance(x, tuple) else x) != (list(y) if isinstance(y, tuple) else y):
            out.append(f"{prefix}{key}: checkpoint {x!r}, config {y!r}")
    return out


def check_resumable(checkpoint: Mapping[str, Any], net: EmbeddingNet, path: Path,
                    record: Mapping[str, Any] | None = None) -> None:
    """Raise ValueError unless ``checkpoint`` holds ``net``'s architecture and config, and (when
    both say) was trained on the demos of ``record``
    (``atnet_rl.embedding_trainer.training_record``: their cameras, seeds and drawing), so that a
    run is never continued on another data set."""
    if checkpoint["architecture"] != net.architecture:
        raise ValueError(
            f"{path} holds a {checkpoint['architecture']} checkpoint but the config asks for "
            f"{net.architecture} (embedding.architecture); use another run.name, or "
            "run.resume=false to start over"
        )
    differences = config_differences(checkpoint["config"], net.config)
    if differences:
        raise ValueError(
            f"{path} was trained with another net config than the one asked for: "
            f"{'; '.join(differences)}; use another run.name, or run.resume=false to start over"
        )
    record = record or {}
    differ = [key for key in ("cameras", "demo_seeds")
              if checkpoint.get(key) and record.get(key) and checkpoint[key] != record[key]]
    if record.get("cameras") and checkpoint.get("rendering") != record.get("rendering"):
        differ.append("rendering")  # a checkpoint that keeps none was drawn the earlier way
    if differ:
        raise ValueError(
            f"{path} was trained on other demos than data.root holds now (their "
            f"{' and '.join(differ)} differ: re-recorded, or another data set); use another "
            "run.name, or run.resume=false to start over"
        )
