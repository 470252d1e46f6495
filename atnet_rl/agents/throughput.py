"""Wall-clock accounting for a training run: stage timers, a forward-pass timer, peak memory.

The recipe prints where the time of a run went: the pipeline stages (demos, embedding training,
expert, DDPG, evaluation) and, inside DDPG, collection split into rendering, physics and embedding
versus learning. Rendering and physics are measured inside the env (see
:class:`atnet_rl.agents.pour_env.TimedPourEnv`), the embedding forward with
:class:`ForwardTimer` hooks on the network, learning by the recipe around its update loop.

Examples:
    >>> import torch
    >>> timer = StageTimer()
    >>> with timer.stage("learning"):
    ...     _ = sum(range(1000))
    >>> timer.seconds["learning"] > 0
    True
    >>> net = torch.nn.Linear(2, 2)
    >>> forward = ForwardTimer(net)
    >>> _ = net(torch.zeros(1, 2))
    >>> forward.calls, forward.seconds > 0
    (1, True)
    >>> forward.remove()
"""

from __future__ import annotations

import contextlib
import resource
import sys
import time
from collections.abc import Iterator
from typing import Any

from torch import nn


class StageTimer:
    """Accumulates wall time per named stage (re-entering a stage adds to it).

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


class ForwardTimer:
    """Times every forward pass of ``module`` with forward hooks (no change to the module).

    The hooks nest correctly only for a module that is not re-entered inside its own forward,
    which holds for an embedding network. ``seconds`` / ``calls`` accumulate until :meth:`reset`.

    Args:
        module (nn.Module): the module to time, e.g. ``ATNetEmbedding.model``.
    """

    def __init__(self, module: nn.Module) -> None:
        self.seconds = 0.0
        self.calls = 0
        self._start: float | None = None
        self._handles = [
            module.register_forward_pre_hook(self._before),
            module.register_forward_hook(self._after),
        ]

    def _before(self, module: nn.Module, args: Any) -> None:
        self._start = time.perf_counter()

    def _after(self, module: nn.Module, args: Any, output: Any) -> None:
        if self._start is not None:
            self.seconds += time.perf_counter() - self._start
            self.calls += 1
            self._start = None

    def reset(self) -> None:
        self.seconds, self.calls = 0.0, 0

    def remove(self) -> None:
        """Removes the hooks."""
        for handle in self._handles:
            handle.remove()
        self._handles = []


def peak_memory_bytes() -> dict[str, int]:
    """Peak resident set size of this process and of its finished children, in bytes.

    ``ru_maxrss`` is in kilobytes on Linux and in bytes on macOS. The children's figure is the
    largest single child (``RUSAGE_CHILDREN`` reports the maximum, not the sum), e.g. a demo
    recording worker or an env worker that has exited.
    """
    scale = 1 if sys.platform == "darwin" else 1024
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * scale
    return {"self": int(own), "largest_child": int(children)}


def format_seconds(seconds: float) -> str:
    """``75.3`` -> ``'1m15.3s'``; under a minute ``'12.4s'``."""
    minutes, rest = divmod(float(seconds), 60.0)
    return f"{int(minutes)}m{rest:04.1f}s" if minutes else f"{rest:.1f}s"
