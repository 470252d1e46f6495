"""One metrics logger for every recipe: a CSV file always, Weights & Biases when available.

``metrics.csv`` is the record a run can always be read back from (one row per :meth:`log` call,
one column per metric name seen so far, blank where a row has no value). Weights & Biases is an
optional mirror: it runs ``offline`` unless the user has logged in (an API key in
``WANDB_API_KEY`` or in ``~/.netrc``) or chose a mode with ``WANDB_MODE`` (the tests set
``disabled``); offline runs land in ``<run_dir>/wandb`` and can be synced later with
``wandb sync``. No network is needed for either.

A resumed run passes ``resume_step``: rows logged after that step (written after the checkpoint
the run resumes from, so about to be logged again) are dropped, and the curve continues without
duplicates.

Examples:
    >>> import tempfile
    >>> run = tempfile.mkdtemp()
    >>> with RunLogger(run, config={"lr": 1e-3}, use_wandb=False) as log:
    ...     log.log({"loss": 2.0}, step=1)
    ...     log.log({"loss": 1.5, "val_error": 0.3}, step=2)
    >>> open(f"{run}/metrics.csv").read().splitlines()
    ['step,loss,val_error', '1,2.0,', '2,1.5,0.3']
"""

from __future__ import annotations

import csv
import hashlib
import math
import netrc
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from atnet_rl.files import atomic_open

METRICS_FILE = "metrics.csv"
WANDB_HOST = "api.wandb.ai"


def wandb_mode() -> str:
    """``WANDB_MODE`` if set, else ``online`` when the user has logged in, else ``offline``."""
    mode = os.environ.get("WANDB_MODE")
    if mode:
        return mode
    if os.environ.get("WANDB_API_KEY"):
        return "online"
    try:
        logged_in = netrc.netrc().authenticators(WANDB_HOST) is not None
    except (OSError, netrc.NetrcParseError):
        logged_in = False
    return "online" if logged_in else "offline"


class RunLogger:
    """Scalar metrics of one run, to ``<run_dir>/metrics.csv`` and (optionally) wandb.

    Args:
        run_dir: the run's directory; created if missing.
        project: the wandb project name.
        name: the wandb run name (default: the run directory's name).
        config: the resolved config, stored with the wandb run.
        use_wandb: mirror to wandb (mode from :func:`wandb_mode`; ``disabled`` skips the import).
        resume_step: continue an existing ``metrics.csv``, keeping only its rows with
            ``step <= resume_step``; ``None`` starts a new file.
        enabled: ``False`` makes every call a no-op (non-zero ranks of a distributed run).

    Examples:
        >>> import tempfile
        >>> run = tempfile.mkdtemp()
        >>> with RunLogger(run, use_wandb=False) as log:
        ...     log.log({"loss": 1.0}, step=1); log.log({"loss": 0.5}, step=2)
        >>> with RunLogger(run, use_wandb=False, resume_step=1) as log:
        ...     log.log({"loss": 0.7}, step=2)
        >>> [r["loss"] for r in log.rows]
        ['1.0', '0.7']
    """

    def __init__(
        self,
        run_dir: str | os.PathLike,
        project: str = "atnet-rl",
        name: str | None = None,
        config: Mapping[str, Any] | None = None,
        use_wandb: bool = True,
        resume_step: int | None = None,
        enabled: bool = True,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / METRICS_FILE
        self.enabled = enabled
        self.columns: list[str] = ["step"]
        self.rows: list[dict[str, str]] = []
        self._wandb_run = None
        if not enabled:
            return
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if resume_step is not None and self.path.is_file():
            self._load(resume_step)
        self._rewrite()
        if use_wandb and wandb_mode() != "disabled":
            import wandb  # slow to import: only when it will be used

            self._wandb_run = wandb.init(
                project=project,
                name=name or self.run_dir.name,
                dir=str(self.run_dir),
                config=dict(config or {}),
                mode=wandb_mode(),
                resume="allow" if resume_step is not None else None,
                id=_wandb_id(self.run_dir),
            )

    def _load(self, resume_step: int) -> None:
        with open(self.path, newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None or reader.fieldnames[0] != "step":
                raise ValueError(
                    f"{self.path}: expected a header starting with 'step', got {reader.fieldnames}"
                )
            self.columns = list(reader.fieldnames)
            self.rows = [r for r in reader if int(r["step"]) <= resume_step]

    def _rewrite(self) -> None:
        with atomic_open(self.path, "w", newline="") as f:
            writer = csv.DictWriter(f, self.columns, restval="")
            writer.writeheader()
            writer.writerows(self.rows)

    def log(self, metrics: Mapping[str, float], step: int) -> None:
        """Record ``metrics`` at ``step`` (appended to the CSV; a new metric name rewrites it)."""
        if not self.enabled:
            return
        row = {"step": str(int(step))}
        for key, value in metrics.items():
            if key == "step":
                raise ValueError("'step' is the logger's own column; pass it as step=")
            value = float(value)
            row[key] = repr(value) if math.isfinite(value) else str(value)
        new = [k for k in row if k not in self.columns]
        self.rows.append(row)
        if new:
            self.columns.extend(new)
            self._rewrite()
        else:
            with open(self.path, "a", newline="") as f:
                csv.DictWriter(f, self.columns, restval="").writerow(row)
        if self._wandb_run is not None:
            self._wandb_run.log(dict(metrics), step=int(step))

    def close(self) -> None:
        """Finish the wandb run (the CSV is complete after every :meth:`log`)."""
        if self._wandb_run is not None:
            self._wandb_run.finish()
            self._wandb_run = None

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _wandb_id(run_dir: Path) -> str:
    # A stable id per run directory lets a resumed run continue the same wandb run.
    return hashlib.sha1(str(run_dir.resolve()).encode()).hexdigest()[:16]
