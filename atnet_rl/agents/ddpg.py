"""DDPG's learning side, TorchRL throughout: loss, optimisers, the update, checkpoints.

The recipe's loop is::

    for data in collector:                       # frames_per_batch new transitions
        buffer.extend(strip(data))               # prioritised combined replay
        learner.update(buffer, updates)          # DDPGLoss -> Adam -> SoftUpdate -> priorities

:class:`Learner` holds what changes during learning (loss module with actor, critic and their
target copies, both optimisers, the soft update) and :class:`TrainingCheckpoint` writes and reads
everything a killed run needs to go on: the learner, the exploration annealing, the replay buffer,
the counters, the episode history and torch's RNG.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch.optim.lr_scheduler import LambdaLR
from torchrl.data import TensorDictReplayBuffer, TensorSpec
from torchrl.data.postprocs import MultiStep
from torchrl.objectives import DDPGLoss, SoftUpdate, TD3Loss

from atnet_rl.agents.keys import NOT_FOR_BUFFER
from atnet_rl.agents.training_state import load_training_state, save_training_state
from atnet_rl.config import ConfigError
from atnet_rl.files import fsync_path, remove_temp_files
from atnet_rl.nets.checkpoint import CheckpointError
from atnet_rl.replay_files import check_data_dir, load_buffer, save_buffer

LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")
LOSS_KINDS = ("ddpg", "td3")
EVALUATION_KEYS = ("mean_return", "mean_beads_in_target", "success_rate", "mean_joint_distance")


def forced_per_update(frames_per_batch: int, updates_per_batch: int) -> int:
    """New transitions to force into each update so each is forced once over a batch's updates."""
    return max(math.ceil(frames_per_batch / max(updates_per_batch, 1)), 1)


@dataclass
class Learner:
    """DDPG's update: critic regression, then the actor, then the targets and the priorities.

    ``kind="td3"`` swaps in TorchRL's :class:`~torchrl.objectives.TD3Loss` (Fujimoto et al. 2018:
    two critics and the smaller of their targets, noise on the target action, the actor updated
    every ``policy_delay`` updates); the rest of the update is the same.

    Args:
        actor, critic: from :func:`atnet_rl.agents.make_actor` / :func:`make_critic`.
        action_spec: the env's action spec (``td3``'s target noise is clipped to it).
        kind: ``"ddpg"`` (the paper's) or ``"td3"``.
        gamma: discount.
        loss_function: the critic's regression loss (``l2``, ``l1``, ``smooth_l1``).
        target_update_eps: :class:`~torchrl.objectives.SoftUpdate`'s ``eps`` (target <- eps *
            target + (1 - eps) * online).
        lr_actor, lr_critic, weight_decay: Adam's.
        max_grad_norm: gradient clipping per network; 0 turns it off.
        lr_decay_to: the learning rates at ``total_updates`` as a fraction of their start values,
            reached along a half cosine (1: constant). Computed from the update count, so a
            resumed run follows the same schedule.
        total_updates: the updates of the whole run (the schedule's length).
        policy_noise, noise_clip, policy_delay: ``td3`` only.
        horizon: the step at which every episode ends, or ``None``. Given, a sample whose
            bootstrap observation (``("next", "step_count")``, the n-step one with TorchRL's
            ``MultiStep``) is at ``horizon`` gets no value after it: the time limit ends the task,
            as it does when time is in the state and the reward is indexed by it (Pardo et al.
            2018). ``None``: TorchRL's rule, a time-out bootstraps from the last observation.
    """

    actor: TensorDictSequential
    critic: TensorDictModule
    action_spec: TensorSpec | None = None
    kind: str = "ddpg"
    gamma: float = 0.99
    loss_function: str = "l2"
    target_update_eps: float = 0.995
    lr_actor: float = 3e-4
    lr_critic: float = 1e-3
    weight_decay: float = 0.0
    max_grad_norm: float = 10.0
    lr_decay_to: float = 1.0
    total_updates: int = 1
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    horizon: int | None = None
    updates: int = 0
    loss: DDPGLoss = field(init=False)

    def __post_init__(self) -> None:
        if self.loss_function not in LOSS_FUNCTIONS:
            raise ValueError(
                f"loss_function must be one of {LOSS_FUNCTIONS}, got {self.loss_function!r}"
            )
        if self.kind not in LOSS_KINDS:
            raise ValueError(f"loss kind must be one of {LOSS_KINDS}, got {self.kind!r}")
        if self.kind == "ddpg":
            self.loss = DDPGLoss(self.actor, self.critic, loss_function=self.loss_function,
                                 delay_actor=True, delay_value=True)
            critic_params = self.loss.value_network_params
        else:
            self.loss = TD3Loss(self.actor, self.critic, action_spec=self.action_spec,
                                num_qvalue_nets=2, policy_noise=self.policy_noise,
                                noise_clip=self.noise_clip, loss_function=self.loss_function,
                                delay_actor=True, delay_qvalue=True)
            critic_params = self.loss.qvalue_network_params
        self.loss.make_value_estimator(gamma=self.gamma)
        self.target_update = SoftUpdate(self.loss, eps=self.target_update_eps)
        # foreach: one kernel per step for all tensors; on the CPU torch defaults to a loop per
        # tensor, which gives the same bits (measured) and costs more of an update's time
        self.optim_actor = torch.optim.Adam(
            self.loss.actor_network_params.flatten_keys().values(), lr=self.lr_actor,
            weight_decay=self.weight_decay, foreach=True,
        )
        self.optim_critic = torch.optim.Adam(
            critic_params.flatten_keys().values(), lr=self.lr_critic,
            weight_decay=self.weight_decay, foreach=True,
        )
        # stepped once per update, so that a scheduler's epoch is the learner's update count
        self.schedulers = [LambdaLR(optim, self.lr_factor_at)
                           for optim in (self.optim_actor, self.optim_critic)]

    def _losses(self, batch: TensorDictBase, actor_step: bool) -> tuple[torch.Tensor, ...]:
        if self.kind == "ddpg":
            value_loss, _ = self.loss.loss_value(batch)  # writes "td_error" into batch
            self._step(self.optim_critic, value_loss)
            actor_loss, _ = self.loss.loss_actor(batch)
            self._step(self.optim_actor, actor_loss)
            return value_loss, actor_loss
        value_loss, metadata = self.loss.value_loss(batch)
        batch.set("td_error", metadata["td_error"].max(0)[0])  # what TD3Loss.forward writes
        self._step(self.optim_critic, value_loss)
        actor_loss = torch.zeros(())
        if actor_step:
            actor_loss, _ = self.loss.actor_loss(batch)
            self._step(self.optim_actor, actor_loss)
        return value_loss, actor_loss

    def end_at_horizon(self, batch: TensorDictBase) -> TensorDictBase:
        """``batch`` with the samples whose bootstrap observation is at the horizon marked
        terminated; each update does this to the batch it samples."""
        if self.horizon is not None:
            ends = batch["next", "step_count"] >= self.horizon
            batch.set(("next", "terminated"), batch["next", "terminated"] | ends)
        return batch

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        optimizer.zero_grad()
        loss.backward()
        if self.max_grad_norm > 0:
            params = [p for group in optimizer.param_groups for p in group["params"]]
            torch.nn.utils.clip_grad_norm_(params, self.max_grad_norm)
        optimizer.step()

    def lr_factor_at(self, updates: int) -> float:
        """The learning rates' fraction of their start values after ``updates`` updates."""
        progress = min(updates / max(self.total_updates, 1), 1.0)
        cosine = 0.5 * (1.0 + math.cos(math.pi * progress))
        return self.lr_decay_to + (1.0 - self.lr_decay_to) * cosine

    def lr_factor(self) -> float:
        """The learning rates' current fraction of their start values."""
        return self.lr_factor_at(self.updates)

    def update(self, buffer: TensorDictReplayBuffer, count: int) -> dict[str, float]:
        """``count`` updates on batches of ``buffer``, all at the rates of the update count
        before them; returns the mean losses."""
        value_total = actor_total = 0.0
        factor = self.lr_factor()
        for k in range(count):
            batch = self.end_at_horizon(buffer.sample())
            actor_step = (self.updates + k) % self.policy_delay == 0
            value_loss, actor_loss = self._losses(batch, actor_step)
            self.target_update.step()
            buffer.update_tensordict_priority(batch)
            value_total += value_loss.item()
            actor_total += actor_loss.item()
        self.updates += count
        for scheduler in self.schedulers:
            for _ in range(count):
                scheduler.step()
        count = max(count, 1)
        return {"loss_value": value_total / count, "loss_actor": actor_total / count,
                "updates": self.updates, "lr_factor": factor}

    def state_dict(self) -> dict[str, Any]:
        return {"loss": self.loss.state_dict(), "optim_actor": self.optim_actor.state_dict(),
                "optim_critic": self.optim_critic.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])
        self.updates = int(state["updates"])
        # The rates as the scheduler would set them now: a checkpoint of another schedule length
        # (total_updates), or written before the rates were set after each call, holds others.
        for scheduler in self.schedulers:
            scheduler.last_epoch = self.updates
            for group, base in zip(scheduler.optimizer.param_groups, scheduler.base_lrs,
                                   strict=True):
                group["lr"] = base * self.lr_factor()


@dataclass
class Progress:
    """The counters and histories of a run (all of it goes into the checkpoint)."""

    frames: int = 0
    episodes: list[dict[str, float]] = field(default_factory=list)
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)

    def add_batch(self, data: TensorDictBase, member: int | None = None) -> list[dict[str, float]]:
        """Counts a collector batch's frames and keeps its finished episodes (their accumulated
        reward and final beads, and ``member``, the population member whose turn the batch
        was, when given); returns them as metrics rows."""
        self.frames += data.numel()
        done = data["next", "done"].squeeze(-1)
        rows = []
        for reward, beads in zip(data["next", "episode_reward"][done].squeeze(-1).tolist(),
                                 data["next", "beads_in_target"][done].tolist(), strict=True):
            episode = {"frames": self.frames, "reward": reward, "beads_in_target": beads}
            row = {"episode": len(self.episodes) + 1, "episode_reward": reward,
                   "episode_beads_in_target": beads}
            if member is not None:
                episode["member"] = row["episode_member"] = member
            self.episodes.append(episode)
            rows.append(row)
        return rows

    def add_evaluation(self, members: Sequence[dict[str, Any]], member: int = 0,
                       frames: int | None = None) -> dict[str, float]:
        """Keeps an evaluation made at ``frames`` (``None``: the current frame count; one run in
        the background is kept when its result arrives, later): ``members`` holds each population
        member's :meth:`EvaluationResult.summary` (one for a plain run), and the row holds
        ``member``'s numbers. With several members the row also names ``member`` and holds
        every member's numbers as ``member<k>_<key>``. Returns the row's numbers as ``eval_*``
        metrics and ``eval_frames``."""
        summary = members[member]
        row = {key: summary[key] for key in EVALUATION_KEYS}
        if len(members) > 1:
            row["member"] = member
            row.update({f"member{k}_{key}": each[key]
                        for k, each in enumerate(members) for key in EVALUATION_KEYS})
        frames = self.frames if frames is None else int(frames)
        self.evaluations.append({"frames": frames, **row})
        return {"eval_frames": frames, **{f"eval_{k}": v for k, v in row.items()}}

    def state_dict(self) -> dict[str, Any]:
        return {"frames": self.frames, "episodes": self.episodes, "evaluations": self.evaluations,
                "seconds": self.seconds}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.frames = int(state["frames"])
        self.episodes = list(state["episodes"])
        self.evaluations = list(state["evaluations"])
        self.seconds = dict(state["seconds"])


@dataclass
class TrainingCheckpoint:
    """``run_dir/checkpoint.pt`` plus the replay buffer's directory it names, replaced so that a
    run killed at any instant leaves a complete pair.

    Each save writes the buffer under a temporary name, flushes it to the disk and renames it to
    a name no directory has (``replay_buffer_<frames>``, ``replay_buffer_<frames>_1`` for a second
    save at the same frame count: the directory the checkpoint names is never overwritten), then
    replaces the checkpoint file (which names the new directory) in one step, and only then
    removes the older directories. :meth:`clean` removes what a kill left behind.
    """

    run_dir: Path
    name: str = "checkpoint.pt"

    @property
    def path(self) -> Path:
        return self.run_dir / self.name

    def exists(self) -> bool:
        return self.path.is_file()

    def save(self, buffer: TensorDictReplayBuffer, frames: int, **parts: Any) -> Path:
        """Writes ``parts`` (objects with ``state_dict``, or plain state) and the buffer."""
        buffer_dir, k = f"replay_buffer_{frames}", 0
        while (self.run_dir / buffer_dir).exists():
            k += 1
            buffer_dir = f"replay_buffer_{frames}_{k}"
        partial = self.run_dir / f".{buffer_dir}.partial"
        shutil.rmtree(partial, ignore_errors=True)
        save_buffer(buffer, partial)
        partial.rename(self.run_dir / buffer_dir)
        fsync_path(self.run_dir)
        state = {k: v.state_dict() if hasattr(v, "state_dict") else v for k, v in parts.items()}
        save_training_state(self.path, replay_buffer=buffer_dir, torch_rng=torch.get_rng_state(),
                            **state)
        self._remove_buffers(keep=buffer_dir)
        return self.path

    def clean(self) -> None:
        """Removes what a run killed while saving left in ``run_dir``: temp files, a partial
        buffer directory, buffer directories the checkpoint does not name. Call it at the start
        of a run, once the run is accepted."""
        remove_temp_files(self.run_dir)
        self._remove_buffers(keep=self.peek()["replay_buffer"] if self.exists() else None)

    def _remove_buffers(self, keep: str | None) -> None:
        for old in [*self.run_dir.glob("replay_buffer_*"),
                    *self.run_dir.glob(".replay_buffer_*.partial")]:
            if old.name != keep and old.is_dir() and not old.is_symlink():
                shutil.rmtree(old)

    def peek(self) -> dict[str, Any]:
        """The stored state, restoring nothing."""
        return load_training_state(self.path)

    def resumable(self, population_size: int, background: bool,
                  embedding_digest: str | None = None) -> dict[str, Any] | None:
        """The stored state, once checked to be one a run can continue: a readable checkpoint
        naming a buffer of data inside ``run_dir``, of a population of ``population_size``, an
        evaluation under way only where one can run (``background``), and, given, trained with
        the embedding (and reward ensemble) whose files hash to ``embedding_digest``; None for
        a new run. Reads only.

        Raises:
            ConfigError: the run's config cannot continue this checkpoint (the message names
                the key); :class:`~atnet_rl.nets.checkpoint.CheckpointError`: it is unreadable.
        """
        if not self.exists():
            return None
        stored = self.peek()
        self.buffer_dir(stored)
        stored_size = 1 + sum(key.startswith("learner_") for key in stored)
        if stored_size != population_size:
            raise ConfigError(f"{self.path} holds a population of {stored_size}, the config "
                              f"asks for population.size={population_size}: use another "
                              "run.name")
        if stored.get("pending_evaluation") is not None and not background:
            raise ConfigError(f"{self.path} holds an evaluation that was running in the "
                              "background: resume with eval.background=true")
        if embedding_digest is not None \
                and stored.get("embedding_digest", embedding_digest) != embedding_digest:
            raise ConfigError(f"{self.path} was trained with another embedding (or reward "
                              "ensemble) than this run's (its states and rewards would not "
                              "match): use another run.name")
        return stored

    def start(self, population_size: int, background: bool,
              embedding_digest: str | None = None) -> dict[str, Any] | None:
        """:meth:`resumable`, then the run directory made (only now: a refused resume leaves it
        as it was) and cleaned (:meth:`clean`)."""
        stored = self.resumable(population_size, background, embedding_digest)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.clean()
        return stored

    def buffer_dir(self, state: Mapping[str, Any]) -> Path:
        """The replay buffer directory ``state`` (:meth:`peek`) names, once checked to lie in
        ``run_dir`` and to hold only data (:func:`atnet_rl.replay_files.check_data_dir`)."""
        name = state.get("replay_buffer")
        if not isinstance(name, str):
            raise CheckpointError(f"{self.path} names no replay buffer directory "
                                  f"(replay_buffer={name!r})")
        return check_data_dir(self.run_dir / name, self.run_dir)

    def load(self, buffer: TensorDictReplayBuffer, **parts: Any) -> dict[str, Any]:
        """Restores ``parts`` and the buffer; returns the whole stored state.

        torch's RNG state is not restored here: call ``torch.set_rng_state(state["torch_rng"])``
        once everything that draws at construction (the collector) is built.
        """
        state = load_training_state(self.path)
        directory = self.buffer_dir(state)
        for key, part in parts.items():
            part.load_state_dict(state[key])
        load_buffer(buffer, directory, self.run_dir)
        return state


def strip_for_buffer(data: TensorDictBase, keys: tuple[str, ...]) -> TensorDictBase:
    """The collector batch flattened, without the per-step entries the buffer does not need."""
    return data.reshape(-1).exclude(*keys, *[("next", key) for key in keys])


def buffer_rows(data: TensorDictBase, nstep: MultiStep | None) -> TensorDictBase:
    """What the replay buffer keeps of collector batch ``data``: with ``nstep`` (TorchRL's
    ``MultiStep``) its n-step targets, which no batch cuts short since batches end at episode
    ends, then flattened without :data:`~atnet_rl.agents.keys.NOT_FOR_BUFFER`."""
    if nstep is not None:  # MultiStep wants a time dimension last, and changes its input
        data = nstep(data.clone() if data.ndim > 1 else data.unsqueeze(0))
    return strip_for_buffer(data, NOT_FOR_BUFFER)
