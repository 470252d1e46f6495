"""Prioritised combined experience replay for TorchRL replay buffers.

Proportional prioritised replay (Schaul et al. 2015) plus Combined Experience Replay (Zhang &
Sutton 2017: every new transition is in a batch right after it arrives), on TorchRL's own
:class:`~torchrl.data.replay_buffers.PrioritizedSampler`; ``docs/replay.md`` explains the design.

Keeping a buffer on disk as data only: :mod:`atnet_rl.replay_files`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

import torch
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import PrioritizedSampler
from torchrl.data.replay_buffers.storages import Storage

Layout = Literal["env_major", "time_major"]
LAYOUTS: tuple[str, ...] = ("env_major", "time_major")
STORAGES: tuple[str, ...] = ("lazy_tensor", "lazy_memmap")
_NEWEST_FILE = "cer_metadata.json"
def _check_int(name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")


def _check_non_negative(name: str, value: float) -> None:
    # `not value >= 0` also rejects NaN
    if not value >= 0 or value == float("inf"):
        raise ValueError(f"{name} must be a finite float >= 0, got {value!r}")


class PrioritizedCombinedSampler(PrioritizedSampler):
    r"""Proportional prioritised sampler that puts every new transition in a batch right away.

    Item ``i`` is drawn with probability :math:`P(i) = p_i^\alpha / \sum_j p_j^\alpha`, where
    :math:`p_i = |\delta_i| + \epsilon` and :math:`\delta_i` is the value under ``priority_key``;
    its weight is :math:`w_i = (p_i^\alpha / \min_j p_j^\alpha)^{-\beta}`, in (0, 1]. Written
    items enter with the largest priority seen so far. Each write (:meth:`extend`; an ``add`` is a
    write of one) replaces the queue of new transitions with its own, in time order; every
    :meth:`sample` puts the next ``forced_per_batch`` of them in the **last** places of the batch,
    and once the queue is empty the newest transition of each env. Forced items get the weight a
    proportional draw of them would get. Draws use the buffer's generator, else torch's global
    one. ``docs/replay.md`` gives the reasons for each choice.

    Args:
        max_capacity (int): the storage capacity (number of transitions).
        alpha (float): priority exponent, >= 0 (0 is uniform sampling).
        beta (float): importance-sampling exponent, >= 0 (0 turns the correction off).
        eps (float, optional): added to ``|td_error|``, > 0, so no item has zero priority.
            Defaults to ``1e-6``.
        num_envs (int, optional): number of envs writing to the buffer; a write must hold a
            multiple of it. Defaults to ``1``.
        layout (str, optional): ``"env_major"`` (default): writes are ``data.reshape(-1)`` of a
            ``[num_envs, T]`` batch; ``"time_major"``: of a ``[T, num_envs]`` one.
        priority_key (str, optional): the key the priorities are read from; used in error
            messages. Defaults to ``"td_error"``.
        forced_per_batch (int, optional): new transitions forced into each batch. Defaults to
            ``num_envs``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> sampler = PrioritizedCombinedSampler(100, alpha=0.6, beta=0.4, num_envs=2,
        ...                                      forced_per_batch=4)
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), sampler=sampler,
        ...                             priority_key="td_error", batch_size=8)
        >>> # a collector batch of 2 envs x 3 steps, flattened env-major: env 0 is 0-2, env 1 3-5
        >>> _ = rb.extend(TensorDict({"obs": torch.arange(6.0)}, [6]))
        >>> rb.sample()["index"][-4:].tolist()  # t=0 and t=1 of both envs
        [0, 3, 1, 4]
        >>> rb.sample()["index"][-4:].tolist()  # t=2 of both, then the queue is empty: newest
        [2, 5, 2, 5]
    """

    def __init__(
        self,
        max_capacity: int,
        alpha: float,
        beta: float,
        eps: float = 1e-6,
        num_envs: int = 1,
        layout: Layout = "env_major",
        priority_key: str = "td_error",
        forced_per_batch: int | None = None,
    ) -> None:
        _check_int("max_capacity", max_capacity, 1)
        _check_int("num_envs", num_envs, 1)
        forced_per_batch = num_envs if forced_per_batch is None else forced_per_batch
        _check_int("forced_per_batch", forced_per_batch, 1)
        if num_envs > max_capacity:
            raise ValueError(f"num_envs ({num_envs}) must not exceed max_capacity ({max_capacity})"
                             ": the newest transition of every env must fit in the storage")
        _check_non_negative("alpha", alpha)
        _check_non_negative("beta", beta)
        if not eps > 0:
            raise ValueError(f"eps must be > 0 so that no priority is zero, got {eps!r}")
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
        # CPU trees always: `sample` reads them on the host, whatever device the storage is on.
        super().__init__(max_capacity, alpha, beta, eps=eps, device="cpu")
        self.num_envs = num_envs
        self.layout = layout
        self.priority_key = priority_key
        self.forced_per_batch = forced_per_batch
        self._set_newest(torch.full((num_envs,), -1, dtype=torch.long))
        self._queue = torch.empty(0, dtype=torch.long)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(alpha={self._alpha}, beta={self._beta}, eps={self._eps}, "
            f"num_envs={self.num_envs}, layout={self.layout!r}, "
            f"forced_per_batch={self.forced_per_batch})"
        )

    @property
    def newest_index(self) -> torch.Tensor:
        """Storage index of the newest transition of each env, ``[num_envs]``; -1: none yet."""
        return self._newest.clone()

    @property
    def queued_index(self) -> torch.Tensor:
        """Storage indices of the new transitions not forced yet, in the order they will be."""
        return self._queue.clone()

    def _enqueue(self, index: torch.Tensor) -> None:
        # A write replaces what is left (docs/replay.md: "What is forced, and when").
        self._queue = index.clone()

    def requeue(self, index: torch.Tensor) -> None:
        """Makes ``index`` (storage indices, e.g. a former :attr:`queued_index`) the queue of new
        transitions again: several learners on one buffer each force the same write's."""
        index = torch.as_tensor(index, dtype=torch.long).reshape(-1)
        if index.numel() and (int(index.min()) < 0 or int(index.max()) >= self.max_size):
            raise ValueError(f"requeue() got indices {index.tolist()} outside the storage's "
                             f"{self.max_size} slots")
        self._enqueue(index)

    def add(self, index: int | torch.Tensor) -> None:
        super().add(index)
        index = torch.as_tensor(index, dtype=torch.long).reshape(-1)
        if index.numel() != 1:
            raise ValueError(f"{type(self).__name__} needs a 1-D storage; add() got index "
                             f"{index.tolist()}")
        self._set_newest(torch.cat([self._newest[1:], index]))
        self._enqueue(index)

    def extend(self, index: torch.Tensor | tuple) -> None:
        super().extend(index)
        if not isinstance(index, torch.Tensor) or index.ndim != 1:
            raise ValueError(f"{type(self).__name__} needs a 1-D storage with a flat batch of "
                             f"transitions; extend() got index {index!r}")
        count = index.numel()
        if count == 0:
            return
        if count % self.num_envs:
            raise ValueError(f"a write of {count} transitions is not a multiple of num_envs="
                             f"{self.num_envs}; extend the buffer with a flattened [num_envs, T] "
                             f"({self.layout}) batch")
        index = index.to("cpu", torch.long)
        # [T, num_envs]: time first, so the queue forces the envs' transitions in time order
        steps = index.view(self.num_envs, -1).T if self.layout == "env_major" else index.view(
            -1, self.num_envs
        )
        self._set_newest(steps[-1].clone())
        self._enqueue(steps.reshape(-1))

    def _empty(self) -> None:
        super()._empty()
        self._set_newest(torch.full((self.num_envs,), -1, dtype=torch.long))
        self._queue = torch.empty(0, dtype=torch.long)

    def _set_newest(self, newest: torch.Tensor) -> None:
        self._newest = newest

    def update_priority(
        self,
        index: int | torch.Tensor,
        priority: float | torch.Tensor,
        *,
        storage: Storage | None = None,
    ) -> None:
        """Sets the priorities at ``index`` to ``|priority|`` (then ``+ eps``, ``** alpha``).

        Args:
            index (int or torch.Tensor): storage indices; -1 entries are skipped (TorchRL's rule).
            priority (float or torch.Tensor): new priorities, one per index or a scalar.
            storage (Storage, optional, keyword-only): passed on to the parent's method.

        Raises:
            ValueError: if any priority is NaN or inf; nothing is updated then.
        """
        priority = torch.as_tensor(priority).detach()
        # a finite sum proves every entry finite, at a quarter of the cost of isfinite().all()
        bad = 0 if math.isfinite(priority.sum()) else int((~torch.isfinite(priority)).sum())
        if bad:
            raise ValueError(f"{bad} of {priority.numel()} priorities under {self.priority_key!r} "
                             f"are NaN or inf; the loss diverged or wrote a bad "
                             f"{self.priority_key!r} into the batch")
        super().update_priority(index, priority.abs(), storage=storage)

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        """Draws ``batch_size`` indices: proportional draws, then the ``forced_per_batch`` forced.

        Args:
            storage (Storage): the buffer's 1-D storage.
            batch_size (int): total number of indices, forced ones included.

        Returns:
            ``(index [batch_size], {"priority_weight": [batch_size]})``.
        """
        if storage.ndim != 1:
            raise ValueError(f"{type(self).__name__} needs a 1-D storage, got one of shape "
                             f"{storage.shape}")
        size = len(storage)
        if size == 0:
            raise RuntimeError("Cannot sample from an empty storage.")
        if batch_size < self.forced_per_batch:
            raise ValueError(f"batch_size ({batch_size}) is smaller than the "
                             f"{self.forced_per_batch} new transitions (forced_per_batch) that "
                             f"every batch must hold")
        forced, queue = self._next_forced()
        if forced.numel() and int(forced.max()) >= size:
            raise RuntimeError(f"forced indices {forced.tolist()} lie beyond the {size} stored "
                               "items: the storage was changed without the sampler seeing the "
                               "writes")
        p_sum = self._sum_tree.query(0, size)
        p_min = self._min_tree.query(0, size)
        if p_sum <= 0 or p_min <= 0:
            raise RuntimeError(f"priorities of the {size} stored items must be > 0, got sum "
                               f"{p_sum}, min {p_min}")
        # float32: the dtype of the trees (TorchRL's float64 trees reject float priorities)
        mass = torch.rand(batch_size - forced.numel(), generator=self._rng)
        drawn = torch.as_tensor(self._sum_tree.scan_lower_bound(mass.mul_(p_sum)))
        self._queue = queue  # taken off only once the batch can be drawn
        index = torch.cat([drawn.clamp_max_(size - 1), forced])
        tree_value = self._tree_value(index)
        zero = tree_value == 0
        while zero.any():
            # a slot with no priority yet (0 in the sum tree) was hit: step back to a written one,
            # as TorchRL does; written slots, the forced ones included, always hold a priority > 0
            index = torch.where(zero, index - 1, index)
            if (index < 0).any():
                raise RuntimeError("no slot with a priority > 0 found below a sampled index")
            tree_value = self._tree_value(index)
            zero = tree_value == 0
        weight = torch.pow(tree_value / p_min, -self._beta)
        return index, {"priority_weight": weight}

    def _next_forced(self) -> tuple[torch.Tensor, torch.Tensor]:
        # (forced, the queue after them): the next queued new transitions, then, once the queue
        # runs dry, the newest of each env
        newest = self._newest[self._newest >= 0]
        if not newest.numel():
            return newest, self._queue
        count = self.forced_per_batch
        forced, queue = self._queue[:count], self._queue[count:]
        missing = count - forced.numel()
        if missing:
            repeats = math.ceil(missing / newest.numel())
            forced = torch.cat([forced, newest.repeat(repeats)[:missing]])
        return forced, queue

    def _tree_value(self, index: torch.Tensor) -> torch.Tensor:
        # the tree returns a 0-d tensor for a one-element index
        return torch.as_tensor(self._sum_tree[index]).reshape(-1)

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["_newest"] = self._newest.clone()
        state["_queue"] = self._queue.clone()
        state["_num_envs"] = self.num_envs
        state["_layout"] = self.layout
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._check_loaded(state_dict.get("_num_envs"), state_dict.get("_layout"), "state_dict")
        super().load_state_dict(state_dict)
        self._set_newest(state_dict["_newest"].clone().to(torch.long))
        self._queue = state_dict["_queue"].clone().to(torch.long)

    def dumps(self, path: str | Path) -> None:
        super().dumps(path)
        metadata = {"newest": self._newest.tolist(), "queue": self._queue.tolist(),
                    "num_envs": self.num_envs, "layout": self.layout}
        with open(Path(path).absolute() / _NEWEST_FILE, "w") as file:
            json.dump(metadata, file)

    def loads(self, path: str | Path) -> None:
        file_path = Path(path).absolute() / _NEWEST_FILE
        if not file_path.exists():
            raise ValueError(f"{file_path} is missing: {path} was not written by "
                             f"{type(self).__name__}.dumps (a plain PrioritizedSampler dump has "
                             "no CER state)")
        with open(file_path) as file:
            metadata = json.load(file)
        self._check_loaded(metadata.get("num_envs"), metadata.get("layout"), str(file_path))
        super().loads(path)
        self._set_newest(torch.as_tensor(metadata["newest"], dtype=torch.long))
        self._queue = torch.as_tensor(metadata["queue"], dtype=torch.long).reshape(-1)

    def _check_loaded(self, num_envs: Any, layout: Any, source: str) -> None:
        if num_envs != self.num_envs or layout != self.layout:
            raise ValueError(f"{source} holds CER state for num_envs={num_envs}, "
                             f"layout={layout!r}; this sampler has num_envs={self.num_envs}, "
                             f"layout={self.layout!r}")


def make_replay_buffer(
    capacity: int,
    batch_size: int,
    alpha: float = 0.6,
    beta: float = 0.4,
    eps: float = 1e-6,
    num_envs: int = 1,
    device: str | torch.device = "cpu",
    storage: Literal["lazy_tensor", "lazy_memmap"] = "lazy_tensor",
    layout: Layout = "env_major",
    scratch_dir: str | Path | None = None,
    generator: torch.Generator | None = None,
    forced_per_batch: int | None = None,
) -> TensorDictReplayBuffer:
    r"""Builds a prioritised combined replay buffer ready for ``torchrl.objectives.DDPGLoss``.

    A ``TensorDictReplayBuffer`` with ``priority_key="td_error"``, prefetching off and a
    :class:`PrioritizedCombinedSampler`; extend it with the collector's batch flattened,
    ``rb.extend(data.reshape(-1))``. ``rb.sample()`` returns ``batch_size`` transitions with
    ``"index"`` and ``"priority_weight"``; once the loss has written ``"td_error"`` (DDPGLoss: the
    squared TD error, see ``docs/replay.md``), ``rb.update_tensordict_priority(batch)`` sets it.

    Args:
        capacity (int): maximum number of transitions, >= 1.
        batch_size (int): transitions per ``rb.sample()``, in ``[forced_per_batch, capacity]``.
        alpha (float, optional): priority exponent, >= 0. Defaults to ``0.6``.
        beta (float, optional): importance-sampling exponent, >= 0 (anneal ``rb.sampler.beta``).
            Defaults to ``0.4``.
        eps (float, optional): added to ``|td_error|``, > 0. Defaults to ``1e-6``.
        num_envs (int, optional): parallel envs writing to the buffer. Defaults to ``1``.
        device (str or torch.device, optional): device of the stored tensors (the priority trees
            stay on the CPU). Defaults to ``"cpu"``.
        storage (str, optional): ``"lazy_tensor"`` (``LazyTensorStorage``, in memory, default) or
            ``"lazy_memmap"`` (``LazyMemmapStorage``, memory-mapped files).
        layout (str, optional): ``"env_major"`` (default) or ``"time_major"``, how writes are
            flattened (see :class:`PrioritizedCombinedSampler`).
        scratch_dir (str or Path, optional): directory of the memory-mapped files
            (``storage="lazy_memmap"`` only). Defaults to a temporary directory.
        generator (torch.Generator, optional): RNG for sampling; ``None``: torch's global one.
        forced_per_batch (int, optional): new transitions forced into each batch;
            ``ceil(frames_per_batch / updates_per_batch)`` forces each exactly once. Defaults to
            ``num_envs``.

    Returns:
        TensorDictReplayBuffer: the buffer; ``rb.sampler`` is the PrioritizedCombinedSampler.

    Raises:
        ValueError: on an argument out of range or ``scratch_dir`` without ``"lazy_memmap"``;
            later, from ``rb.update_tensordict_priority``, on a NaN or inf ``"td_error"`` (from
            ``rb.extend`` of data that carries one, TorchRL raises a ``RuntimeError`` from it).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> # 20 frames per collector batch, 5 updates after each: ceil(20 / 5) = 4 forced
        >>> rb = make_replay_buffer(capacity=1000, batch_size=32, num_envs=2, forced_per_batch=4)
        >>> data = TensorDict({"observation": torch.randn(2, 10, 3)}, [2, 10])  # [envs, time]
        >>> index = rb.extend(data.reshape(-1))  # env 0 is 0-9, env 1 is 10-19
        >>> batch = rb.sample()
        >>> batch["index"][-4:].tolist()  # steps 0 and 1 of both envs
        [0, 10, 1, 11]
        >>> batch["td_error"] = torch.rand(32)  # DDPGLoss writes this
        >>> rb.update_tensordict_priority(batch)
        >>> rb.sampler.queued_index.numel()  # steps 2-9, forced by the next 4 updates
        16
    """
    _check_int("capacity", capacity, 1)
    _check_int("batch_size", batch_size, 1)
    if batch_size > capacity:
        raise ValueError(f"batch_size ({batch_size}) must not exceed capacity ({capacity})")
    _check_int("num_envs", num_envs, 1)
    if forced_per_batch is not None:
        _check_int("forced_per_batch", forced_per_batch, 1)
    forced = num_envs if forced_per_batch is None else forced_per_batch
    if forced > batch_size:
        raise ValueError(f"{forced} forced new transitions (forced_per_batch, default num_envs) "
                         f"must not exceed batch_size ({batch_size})")
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")
    if scratch_dir is not None and storage != "lazy_memmap":
        raise ValueError(f"scratch_dir is only used with storage='lazy_memmap', got {storage!r}")
    if storage == "lazy_tensor":
        store = LazyTensorStorage(capacity, device=device)
    else:
        store = LazyMemmapStorage(capacity, scratch_dir=scratch_dir, device=device)
    sampler = PrioritizedCombinedSampler(
        capacity, alpha, beta, eps=eps, num_envs=num_envs, layout=layout,
        priority_key="td_error", forced_per_batch=forced_per_batch,
    )
    return TensorDictReplayBuffer(
        storage=store,
        sampler=sampler,
        priority_key="td_error",
        batch_size=batch_size,
        prefetch=None,
        generator=generator,
    )
