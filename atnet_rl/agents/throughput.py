"""Wall-clock accounting for a training run: a stage timer and a compact time format.

The recipe prints where the time of a run went: the pipeline stages (demos, embedding training,
expert, DDPG) and, inside DDPG, collection (env steps, rendering and the embedding forward),
learning and evaluation, each timed around its block of the loop. Where the time of one env step
goes (physics, rendering, embedding) is the business of ``recipes/bench_env.py``.

Examples:
    >>> timer = StageTimer()
    >>> with timer.stage("learning"):
    ...     _ = sum(range(1000))
    >>> timer.seconds["learning"] > 0
    True
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator


class StageTimer:
    """Accumulates wall time per named stage (re-entering a stage adds to it).

    Why not TorchRL's ``torchrl._utils.timeit``: it keeps one registry per process (a class
    attribute, shared by the pipeline's stages and by both runs of ``compare=true``), has no
    ``load_state_dict`` for a resumed run to go on from its checkpoint's seconds, and no way to
    add seconds measured elsewhere (the worker processes' ``collect_worker`` and
    ``eval_worker``).

    Examples:
        >>> timer = StageTimer()
        >>> timer.add("physics", 1.5); timer.add("physics", 0.5)
        >>> timer.seconds
        {'physics': 2.0}
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def add(self, name: str, seconds: float) -> None:
        """Adds ``seconds`` to stage ``name``."""
        self.seconds[name] = self.seconds.get(name, 0.0) + float(seconds)

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Times the ``with`` block into stage ``name`` (also when it raises)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - start)

    def state_dict(self) -> dict[str, float]:
        return dict(self.seconds)

    def load_state_dict(self, state: dict[str, float]) -> None:
        self.seconds = {str(k): float(v) for k, v in state.items()}


def format_seconds(seconds: float) -> str:
    """``75.3`` -> ``'1m15.3s'``; under a minute ``'12.4s'``."""
    minutes, rest = divmod(float(seconds), 60.0)
    return f"{int(minutes)}m{rest:04.1f}s" if minutes else f"{rest:.1f}s"
