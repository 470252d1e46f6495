"""Where the DDPG recipe's transitions are collected (``collector.backend``), TorchRL throughout.

==============  ===============================================================================
backend         what runs where
==============  ===============================================================================
``single``      TorchRL's :class:`~torchrl.collectors.Collector` in this process: the env (a
                :class:`~torchrl.envs.ParallelEnv` of ``collector.num_workers`` pour worlds
                when more than one), the embedding (once, for all workers) and the policy.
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
the learner's policy object itself, the others receive its weights (the actor's parameters and
the exploration noise's annealing buffer) before they collect the next batch, through TorchRL's
default weight-sync scheme for each (shared memory for ``multi_sync``, Ray's object store for
``ray``). The synchronous collectors wait for every worker's share of a batch, so each batch holds
``frames_per_batch / num_collectors`` frames of every collector, stacked in worker order.
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import BaseCollector, Collector, MultiSyncCollector
from torchrl.envs import EnvBase

from atnet_rl.config import ConfigError

BACKENDS = ("single", "multi_sync", "ray")
RAY_INSTALL = 'pip install -e ".[distributed]"'
ADDRESS_TIMEOUT_S = 5.0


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

    def init_config(self) -> dict[str, Any]:
        """The keyword arguments of ``ray.init`` (RayCollector's ``ray_init_config``).

        A local cluster is asked for as ``address="local"``: with ``None`` Ray would join the
        cluster named by ``RAY_ADDRESS`` or the last one ``ray start`` ran on this machine.
        """
        if self.address is not None:
            return {"address": self.address}
        return {"address": "local", "num_cpus": self.num_cpus, "include_dashboard": False}


def check_backend(backend: str, cluster: RayCluster, num_collectors: int) -> None:
    """Raises :class:`~atnet_rl.config.ConfigError` for an unknown backend, a collector count
    that the backend cannot run, a ``ray`` backend without Ray installed, or a cluster address
    that does not answer within a few seconds."""
    if backend not in BACKENDS:
        raise ConfigError(f"collector.backend must be one of {list(BACKENDS)}, got {backend!r}")
    if num_collectors < 1:
        raise ConfigError(f"collector.num_collectors must be >= 1, got {num_collectors}")
    if backend == "single" and num_collectors != 1:
        raise ConfigError(
            f"collector.num_collectors={num_collectors} needs collector.backend=multi_sync or "
            "ray; the single backend scales with collector.num_workers (ParallelEnv workers)"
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
) -> BaseCollector:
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
    """
    if backend == "single":
        return Collector(env, policy, frames_per_batch=frames_per_batch,
                         total_frames=total_frames, init_random_frames=init_random_frames or None)
    if backend == "multi_sync":
        return MultiSyncCollector(list(env), policy, frames_per_batch=frames_per_batch,
                                  total_frames=total_frames,
                                  init_random_frames=init_random_frames or None,
                                  cat_results="stack")
    if backend != "ray":
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    from torchrl.collectors.distributed import RayCollector

    cluster = cluster or RayCluster()
    collector = RayCollector(list(env), policy, frames_per_batch=frames_per_batch,
                             total_frames=total_frames, init_random_frames=init_random_frames,
                             sync=True, collector_class=Collector,
                             ray_init_config=cluster.init_config(),
                             remote_configs={"num_cpus": cluster.cpus_per_collector})
    # Connects the weight sync now: the actors start from the learner's weights, and the first
    # batch is not collected by a policy that has never been synchronised (RayCollector warns).
    collector.update_policy_weights_()
    return collector
