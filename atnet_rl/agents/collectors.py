"""Where the DDPG recipe's transitions are collected (``collector.backend``), TorchRL throughout.

==============  ===============================================================================
backend         what runs where
==============  ===============================================================================
``single``      TorchRL's :class:`~torchrl.collectors.Collector` in this process: the env (a
                :class:`~torchrl.envs.ParallelEnv` of ``collector.num_workers`` pour worlds
                when more than one), the embedding (once, for all workers) and the policy.
``pipelined``   TorchRL's :class:`~torchrl.collectors.Collector` in one worker process
                (:class:`PipelinedCollector`), one batch ahead: it collects the next batch
                while this process learns from the last, so both cores work at once.
``multi_sync``  TorchRL's :class:`~torchrl.collectors.MultiSyncCollector`:
                ``collector.num_collectors`` processes on this machine, each building its env
                from a picklable factory (:func:`~atnet_rl.agents.make_worker_env`) with its
                own copy of the embedding network and of the policy.
``ray``         TorchRL's :class:`~torchrl.collectors.distributed.RayCollector` (synchronous):
                the same factories in ``collector.num_collectors`` Ray actors, on a local Ray
                cluster started here or on the nodes of an existing one.
==============  ===============================================================================

In every backend the replay buffer and the learning stay in this process. After the learning of
a batch the recipe calls ``collector.update_policy_weights_()``: the ``single`` collector runs
the learner's policy object itself, the remote ones receive its weights (the actor's parameters and
the exploration noise's annealing buffer) before they collect the next batch, through TorchRL's
default weight-sync scheme for each (shared memory for ``multi_sync``, Ray's object store for
``ray``). The synchronous collectors wait for every worker's share of a batch, so each batch holds
``frames_per_batch / num_collectors`` frames of every collector, stacked in worker order.
The ``pipelined`` collector asks for batch ``b + 1`` itself as soon as batch ``b`` arrives, with
the weights learned up to batch ``b - 1`` (its ``update_policy_weights_()`` does nothing): a lag
of one batch, for the learning that runs meanwhile.
"""

from __future__ import annotations

import copy
import functools
import math
import os
import socket
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import BaseCollector, Collector, MultiSyncCollector
from torchrl.envs import EnvBase

from atnet_rl.agents.throughput import StageTimer
from atnet_rl.agents.worker import Worker
from atnet_rl.config import ConfigError, InputError

BACKENDS = ("single", "pipelined", "multi_sync", "ray")
RAY_INSTALL = 'pip install -e ".[distributed]"'
ADDRESS_TIMEOUT_S = 5.0
SYNC_TIMEOUT_ENV = "ATNET_RL_RAY_SYNC_TIMEOUT_S"  # carries collector.ray.sync_timeout_s to actors


@dataclass(frozen=True)
class RayCluster:
    """Where the ``ray`` backend's actors run.

    Args:
        address: ``host:port`` of a running cluster's head (what ``ray start --head`` prints);
            ``None``: start a local cluster from this process (stopped when the collector ends).
        num_cpus: the local cluster's CPUs (``None``: all of this machine's); unused with an
            address.
        cpus_per_collector: CPUs Ray reserves for each collector actor.
    """

    address: str | None = None
    num_cpus: int | None = None
    cpus_per_collector: float = 1.0
    sync_timeout_s: float = 600.0

    def init_config(self) -> dict[str, Any]:
        """The keyword arguments of ``ray.init`` (RayCollector's ``ray_init_config``).

        A local cluster is asked for as ``address="local"``: with ``None`` Ray would join the
        cluster named by ``RAY_ADDRESS`` or the last one ``ray start`` ran on this machine.
        Every worker process of the job sets the weight sync's timeout at its start
        (:func:`set_weight_sync_timeout`, Ray's ``worker_process_setup_hook``).
        """
        runtime_env = {"env_vars": {SYNC_TIMEOUT_ENV: str(self.sync_timeout_s)},
                       "worker_process_setup_hook": f"{__name__}.set_weight_sync_timeout"}
        if self.address is not None:
            return {"address": self.address, "runtime_env": runtime_env}
        return {"address": "local", "num_cpus": self.num_cpus, "include_dashboard": False,
                "runtime_env": runtime_env}


class WeightSyncTimeoutError(InputError):
    """TorchRL's Ray weight sync timed out (an actor did not join or take its weights in time);
    the message names the key that sets the timeout."""


def set_weight_sync_timeout(seconds: float | None = None) -> None:
    """Sets how long TorchRL's Ray weight sync waits (``seconds``; ``None``: the environment's
    :data:`SYNC_TIMEOUT_ENV`, as a Ray worker's setup hook reads it).

    TorchRL 0.14's :class:`~torchrl.weight_update.RayWeightSyncScheme` takes no timeout: both
    sides read the module's ``_DIST_TIMEOUT`` (60 s) when they join and at each transfer, in the
    learner and in every actor process, so it is set in each of them.
    """
    from torchrl.weight_update import _ray

    if seconds is None:
        seconds = float(os.environ[SYNC_TIMEOUT_ENV])
    if not isinstance(getattr(_ray, "_DIST_TIMEOUT", None), timedelta):
        raise RuntimeError("torchrl.weight_update._ray._DIST_TIMEOUT is gone: this TorchRL sets "
                           "its Ray weight sync's timeout otherwise (collectors.py is for 0.14)")
    _ray._DIST_TIMEOUT = timedelta(seconds=seconds)


def check_backend(backend: str, cluster: RayCluster, num_collectors: int) -> None:
    """Raises :class:`~atnet_rl.config.ConfigError` for an unknown backend, a collector count
    that the backend cannot run, a ``ray`` backend without Ray installed, or a cluster address
    that does not answer within a few seconds."""
    if backend not in BACKENDS:
        raise ConfigError(f"collector.backend must be one of {list(BACKENDS)}, got {backend!r}")
    if num_collectors < 1:
        raise ConfigError(f"collector.num_collectors must be >= 1, got {num_collectors}")
    if backend in ("single", "pipelined") and num_collectors != 1:
        raise ConfigError(
            f"collector.num_collectors={num_collectors} needs collector.backend=multi_sync or "
            f"ray; the {backend} backend scales with collector.num_workers (ParallelEnv workers)"
        )
    if backend != "ray":
        return
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ConfigError(
            f"collector.backend=ray needs Ray, which is not installed: {RAY_INSTALL} "
            "(or pip install 'ray>=2.40,<3')"
        ) from None
    if cluster.address is None:
        if (cluster.num_cpus is not None
                and num_collectors * cluster.cpus_per_collector > cluster.num_cpus):
            # Ray would queue the actors that do not fit, and the collector would wait forever.
            raise ConfigError(
                f"collector.num_collectors={num_collectors} actors of "
                f"{cluster.cpus_per_collector} CPU do not fit collector.ray.num_cpus="
                f"{cluster.num_cpus}"
            )
        return
    check_address_answers(cluster.address)


def check_address_answers(address: str, timeout: float = ADDRESS_TIMEOUT_S) -> None:
    """Raises :class:`~atnet_rl.config.ConfigError` unless something accepts a TCP connection at
    ``address`` (``host:port``) within ``timeout`` seconds.

    Why not ``ray.init(address)``: where nothing listens it goes on retrying (measured with
    Ray 2.61: still retrying after 200 s).
    """
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(
            f"collector.ray.address={address!r} is not host:port (the address `ray start --head` "
            "prints, e.g. 10.0.0.1:6379); null starts a local cluster"
        )
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as err:
        raise ConfigError(
            f"collector.ray.address={address}: no Ray cluster answers there ({err}); start one "
            "with `ray start --head` on the head node, or set collector.ray.address=null for a "
            "local cluster"
        ) from None


def make_collector(
    env: EnvBase | Sequence[Callable[[], EnvBase]],
    policy: TensorDictModuleBase,
    frames_per_batch: int,
    total_frames: int,
    init_random_frames: int,
    backend: str = "single",
    cluster: RayCluster | None = None,
    seed: int = 0,
    first_batch: int = 0,
    in_flight: dict[str, Any] | None = None,
    prepare: Callable[[int], None] | None = None,
    timer: StageTimer | None = None,
) -> BaseCollector | PipelinedCollector:
    """The recipe's collector for ``backend`` (see the module docstring).

    Args:
        env: the env (``single``), or one env factory per collector (``multi_sync``, ``ray``),
            each picklable and seeding its own episodes.
        policy: the learner's exploration policy; the remote backends copy it into each
            collector and take its weights at every ``update_policy_weights_()``.
        frames_per_batch: frames of one batch, all collectors together.
        total_frames: frames to collect.
        init_random_frames: frames of uniformly random actions first (0: none).
        backend: ``"single"``, ``"multi_sync"`` or ``"ray"``.
        cluster: where the ``ray`` backend's actors run (default: a local cluster).
        seed, first_batch, in_flight, prepare, timer: the ``pipelined`` backend's
            (:class:`PipelinedCollector`).
    """
    if backend == "single":
        return Collector(env, policy, frames_per_batch=frames_per_batch,
                         total_frames=total_frames, init_random_frames=init_random_frames or None)
    if backend == "multi_sync":
        return MultiSyncCollector(list(env), policy, frames_per_batch=frames_per_batch,
                                  total_frames=total_frames,
                                  init_random_frames=init_random_frames or None,
                                  cat_results="stack")
    if backend == "pipelined":
        (make_env,) = env
        return PipelinedCollector(make_env, policy, frames_per_batch, total_frames,
                                  init_random_frames, seed, first_batch, in_flight,
                                  prepare=prepare, timer=timer)
    if backend != "ray":
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    from torch.distributed import DistError
    from torchrl.collectors.distributed import RayCollector

    cluster = cluster or RayCluster()
    set_weight_sync_timeout(cluster.sync_timeout_s)
    collector = RayCollector(list(env), policy, frames_per_batch=frames_per_batch,
                             total_frames=total_frames, init_random_frames=init_random_frames,
                             sync=True, collector_class=Collector,
                             ray_init_config=cluster.init_config(),
                             remote_configs={"num_cpus": cluster.cpus_per_collector})
    # Connects the weight sync now: the actors start from the learner's weights, and the first
    # batch is not collected by a policy that has never been synchronised (RayCollector warns).
    try:
        collector.update_policy_weights_()
    except DistError as err:  # DistStoreError: an actor did not join in time
        collector.shutdown()
        raise WeightSyncTimeoutError(
            f"the Ray weight sync timed out after collector.ray.sync_timeout_s="
            f"{cluster.sync_timeout_s:g} s (a busy machine or cluster starts its actors slowly): "
            f"raise collector.ray.sync_timeout_s ({type(err).__name__}: "
            f"{str(err).splitlines()[0]})") from None
    return collector



def batch_seed(seed: int, batch: int) -> int:
    """The torch seed of collector batch ``batch`` in the ``pipelined`` backend's worker."""
    return int(np.random.SeedSequence([seed, batch]).generate_state(1)[0])


def _collection_server(make_env: Callable[[], EnvBase], policy: TensorDictModuleBase,
                       frames_per_batch: int, total_frames: int, init_random_frames: int,
                       seed: int) -> Callable[[tuple[int, dict[str, Any]]],
                                              tuple[TensorDictBase, float]]:
    """Builds, in the worker, the function that collects one batch ``(index, weights)`` and
    says how many seconds it took."""
    env = make_env()
    collector = Collector(env, policy, frames_per_batch=frames_per_batch,
                          total_frames=total_frames, init_random_frames=init_random_frames or None)
    batches = iter(collector)

    def collect(request: tuple[int, dict[str, Any]]) -> tuple[TensorDictBase, float]:
        start = time.perf_counter()
        index, weights = request
        policy.load_state_dict(weights)
        torch.manual_seed(batch_seed(seed, index))
        return next(batches), time.perf_counter() - start

    return collect


class PipelinedCollector:
    """TorchRL's :class:`~torchrl.collectors.Collector` in a worker process, one batch ahead of
    the learner: batch ``b + 1`` is collected while the learner learns from batch ``b``.

    As batch ``b`` arrives, before it is handed to the learner, ``prepare(b + 1)`` readies the
    policy for the next batch (the population's member whose turn it is) and the worker is asked
    for batch ``b + 1`` with a copy of the policy's weights as they are then: those learned up
    to batch ``b - 1``. Why not TorchRL's :class:`~torchrl.collectors.AsyncCollector`: it hands
    over whichever batch is ready with whatever weights the worker last received, so which
    weights collect a batch depends on timing and a run cannot be replayed or resumed to the
    same numbers; here nothing is timed:
    which weights collect which batch is fixed by the schedule, and the worker seeds torch for
    batch ``b`` from ``(seed, b)`` (:func:`batch_seed`), so a run gives the same numbers every
    time. :meth:`state_dict` is the next batch and the weights it is (or, after the last batch,
    would be) collected with: passed back as ``in_flight``, it makes a resumed run, or one
    continued with a larger budget, collect what the uninterrupted run collects.

    Args:
        make_env: a picklable factory of the env (:func:`~atnet_rl.agents.make_worker_env`).
        policy: the learner's exploration policy; the worker gets a copy, loaded with the
            weights of each request.
        frames_per_batch: frames of one batch.
        total_frames: frames to collect.
        init_random_frames: frames of uniformly random actions first (0: none).
        seed: the run's seed (:func:`batch_seed`).
        first_batch: the index of the first batch (a resumed run's batches so far).
        in_flight: a resumed run's :meth:`state_dict`: its first batch is asked for with the
            weights stored there instead of the policy's.
        prepare: called with a batch's index just before it is asked for (None: nothing).
        timer: adds the worker's seconds on each batch to its ``collect_worker`` stage.
        num_threads: torch intra-op threads of the worker.

    Raises:
        ValueError: ``in_flight`` is for another batch than ``first_batch``.
    """

    def __init__(self, make_env: Callable[[], EnvBase], policy: TensorDictModuleBase,
                 frames_per_batch: int, total_frames: int, init_random_frames: int, seed: int,
                 first_batch: int = 0, in_flight: dict[str, Any] | None = None,
                 num_threads: int = 1, prepare: Callable[[int], None] | None = None,
                 timer: StageTimer | None = None) -> None:
        if in_flight is not None and in_flight["batch"] != first_batch:
            raise ValueError(f"the stored next batch is {in_flight['batch']}, the run resumes "
                             f"at batch {first_batch}")
        self.policy = policy
        self.end = first_batch + math.ceil(total_frames / frames_per_batch)  # as Collector's
        self.next: dict[str, Any] | None = in_flight
        self._asked = first_batch  # batches asked for so far, counted from 0
        self._received = first_batch
        self._prepare = prepare or (lambda batch: None)
        self._timer = timer or StageTimer()
        # A copy: spawning pickles a module's tensors into shared memory, and the worker's
        # policy would then change whenever the learner's does, in the middle of a batch.
        self._worker = Worker(
            functools.partial(_collection_server, make_env, copy.deepcopy(policy),
                              frames_per_batch, total_frames, init_random_frames, seed),
            "pipelined collector", num_threads)
        if in_flight is not None:
            self._ask()

    def _ask(self) -> None:
        if self.next["batch"] < self.end:
            self._worker.send((self.next["batch"], self.next["weights"]))
            self._asked += 1

    def _ask_next(self) -> None:
        """Asks for the next batch, collected with a copy of the policy's weights once
        ``prepare`` has readied it (after the last batch: only keeps them, for
        :meth:`state_dict`)."""
        self._prepare(self._asked)
        self.next = {"batch": self._asked,
                     "weights": {k: v.clone() for k, v in self.policy.state_dict().items()}}
        self._ask()

    def update_policy_weights_(self) -> None:
        """Nothing: each batch is asked for with its weights as the one before it arrives."""

    def __iter__(self) -> Iterator[TensorDictBase]:
        if self._asked == self._received:
            self._ask_next()
        while self._received < self._asked:
            batch, seconds = self._worker.receive(
                f"collector batch {self._received}",
                "collector.backend=single collects in the learner's process")
            self._timer.add("collect_worker", seconds)
            self._received += 1
            self._ask_next()
            yield batch

    def state_dict(self) -> dict[str, Any] | None:
        """The next batch and its weights (``{"batch", "weights"}``; None before the first)."""
        return self.next

    def shutdown(self) -> None:
        self._worker.close()


def in_flight(collector: BaseCollector | PipelinedCollector) -> dict[str, Any] | None:
    """What a checkpoint keeps of ``collector``: the batch a :class:`PipelinedCollector` asked
    for and has not handed over, with its weights; None for the others, which ask for nothing
    ahead."""
    return collector.state_dict() if isinstance(collector, PipelinedCollector) else None


def shutdown(collector: BaseCollector | PipelinedCollector | None,
             env: EnvBase | Sequence[Callable[[], EnvBase]], num_threads: int) -> None:
    """Stops ``collector`` (None: a run that had nothing left to collect) and closes ``env``
    where it lives in this process (the other backends' envs lived in their workers); this
    process's torch threads go back to ``num_threads``, the count before the collector was
    built (MultiSyncCollector's construction and shutdown change it)."""
    if collector is not None:
        collector.shutdown()
    torch.set_num_threads(num_threads)
    if isinstance(env, EnvBase):
        env.close(raise_if_closed=False)
