"""Refreshing the reward's embedding on the agent's own rollouts during RL (beyond the paper).

The paper trains the embedding once, on demos, and keeps it fixed. Whatever the demos, the agent
trained on its reward finds states that the embedding maps next to the expert's frames without
pouring (docs/results.md: every offline round of agent demos removed the last agent's trick and
the next agent found another). A refresh follows the agent as it learns: every
``every_frames`` frames the reward's network goes on training, with the same time-contrastive
N-pair loss, on the demo dataset and the agent's latest episodes seen from two cameras (the
policy camera and ``camera``; the train env renders the second one), then the expert video is
embedded again and every reward in the replay buffer is recomputed with the new network.

With ``align_successes`` the batches are those of the embedding trainer's
``data.align_successes``: the agent's episodes that poured (at least ``success_fraction`` of the
beads in the target) and the demos' successful ones share a label per step, so a refresh pulls
the agent's pours towards the expert's frames instead of pushing every agent frame away.

What stays fixed: the agent's *state* keeps the embedding it started with (a second copy of
the network), so the transitions in the buffer stay valid states; only their rewards change.

One refresh, as :meth:`EmbeddingRefresh.refresh` runs it::

    pool = demos + the last `episodes` agent episodes (two views each)
    for k in range(iterations):                   # batches drawn as the embedding trainer's
        loss = npairs(net(anchor), net(positive))  # anchor and positive: one instant, two views
        adam.step()
    E_expert = net(expert frames)                 # every reward transform's target
    buffer rewards = n-step sums of -scale * ||net(next pixels) - E_expert[t]|| / norm

Examples:
    >>> import torch
    >>> from atnet_rl.agents.refresh import nstep_returns
    >>> rewards = torch.tensor([1.0, 2.0, 4.0])
    >>> nstep_returns(rewards, torch.tensor([0, 1, 2]), torch.tensor([2, 2, 1]), gamma=0.5)
    tensor([2., 4., 4.])
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorDictReplayBuffer

from atnet_rl.data import MultiViewVideos, TimeContrastiveSampler
from atnet_rl.losses import time_contrastive_loss
from atnet_rl.nets import EmbeddingNet
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward, embed_trajectory
from envs.recording import SUCCESS_FRACTION

FRAME_INDEX_KEY = "frame_index"  # a transition's row in the refresh's frame store
EMBED_CHUNK = 1024  # frames per forward when the buffer's rewards are recomputed


def check_refresh_every(every: object) -> None:
    """Raises ``ValueError`` unless ``every`` is ``None`` (off) or a positive integer."""
    if every is None:
        return
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(
            f"refresh.every_frames must be a positive integer (frames between refreshes) or "
            f"null (no refresh), got {every!r}"
        )


def nstep_returns(rewards: torch.Tensor, index: torch.Tensor, steps: torch.Tensor,
                  gamma: float) -> torch.Tensor:
    """``sum_{k < steps_i} gamma^k rewards[index_i + k]`` per transition ``i``.

    ``rewards`` are the one-step rewards of the frame store, in the order they were collected
    (one episode's steps in consecutive rows); ``index`` and ``steps`` are the transitions' rows
    and their ``steps_to_next_obs`` (TorchRL's ``MultiStep``: 1 at an episode's last step).
    """
    steps = steps.reshape(-1).long()
    index = index.reshape(-1).long()
    total = torch.zeros(index.shape, dtype=rewards.dtype)
    for k in range(int(steps.max()) if len(steps) else 0):
        inside = steps > k
        total[inside] += gamma**k * rewards[index[inside] + k]
    return total


class EpisodePool:
    """The videos a refresh trains on: the demo dataset's sequences, then the agent's latest
    ``max_episodes`` episodes, with the interface :class:`~atnet_rl.data.TimeContrastiveSampler`
    reads (``len``, ``names``, ``num_views``, ``length``, ``views``, ``meta``: an episode's is
    ``{"success": ...}`` as it was added).

    Args:
        demos: the demo dataset (its train split).
        max_episodes: agent episodes kept; the oldest goes when one more arrives.
    """

    def __init__(self, demos: MultiViewVideos, max_episodes: int) -> None:
        if max_episodes < 1:
            raise ValueError(f"max_episodes must be >= 1, got {max_episodes}")
        self.demos = demos
        self.max_episodes = max_episodes
        self.episodes: list[list[torch.Tensor]] = []
        self.successes: list[bool] = []
        self.added = 0

    def add(self, views: Sequence[torch.Tensor], success: bool = False) -> None:
        """One agent episode: two or more uint8 ``[T, H, W, 3]`` views of the same frames, and
        whether it succeeded."""
        views = [torch.as_tensor(v).clone() for v in views]  # not views of a collector's batch
        if len(views) < 2 or any(v.shape != views[0].shape for v in views):
            raise ValueError(f"an episode needs two or more views of one shape, got "
                             f"{[tuple(v.shape) for v in views]}")
        self.episodes.append(views)
        self.successes.append(bool(success))
        self.added += 1
        drop = max(len(self.episodes) - self.max_episodes, 0)
        del self.episodes[:drop], self.successes[:drop]

    def __len__(self) -> int:
        return len(self.demos) + len(self.episodes)

    @property
    def names(self) -> list[str]:
        first = self.added - len(self.episodes)
        return [*self.demos.names, *(f"agent_{first + i}" for i in range(len(self.episodes)))]

    def views(self, index: int) -> list[torch.Tensor]:
        if index < len(self.demos):
            return self.demos.views(index)
        return self.episodes[index - len(self.demos)]

    def num_views(self, index: int) -> int:
        return len(self.views(index)) if index >= len(self.demos) else self.demos.num_views(index)

    def length(self, index: int) -> int:
        if index < len(self.demos):
            return self.demos.length(index)
        return int(self.episodes[index - len(self.demos)][0].shape[0])

    def meta(self, index: int) -> dict[str, Any]:
        if index < len(self.demos):
            return self.demos.meta(index)
        return {"success": self.successes[index - len(self.demos)]}

    def state_dict(self) -> dict[str, Any]:
        return {"episodes": self.episodes, "successes": self.successes, "added": self.added}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.episodes = [list(views) for views in state["episodes"]]
        self.successes = list(state["successes"])
        self.added = int(state["added"])


class EmbeddingRefresh:
    """Trains the reward's network on the agent's rollouts and relabels the buffer (see the
    module docstring).

    Args:
        net: the reward's network (the one the ``rewards``' embedding transforms run); trained in
            place.
        rewards: every reward transform that compares with the expert (the train env's and the
            eval env's); each gets the new expert trajectory.
        expert_frames: the expert video, uint8 ``[T, H, W, 3]`` from the policy camera.
        demos: the demo dataset's train split.
        pixels_key, view_key: the policy camera's pixels and the second camera's in a
            collector batch (``("next", key)``).
        capacity: frames the store holds (the run's total frames).
        iterations: training iterations per refresh.
        episodes: agent episodes kept in the pool.
        sequences_per_batch, steps_per_sequence: the time-contrastive batches'.
        lr: Adam's learning rate.
        reg_lambda: the N-pair loss's embedding-norm regulariser.
        gamma: the n-step returns' discount (``loss.gamma``).
        seed: seeds the batches (refresh ``r``'s iteration ``k`` is batch
            ``r * iterations + k`` of one stream).
        align_successes: the batches of ``data.align_successes``: the same steps in every
            sequence, one label per step for the successful ones, which are the demos whose
            meta says so and the agent's episodes that end with at least ``success_fraction`` of
            the beads in the target (``("next", "beads_in_target")`` of the collector batch).
        success_fraction: see ``align_successes``; the recordings' rule by default.
    """

    def __init__(
        self,
        net: EmbeddingNet,
        rewards: Sequence[ExpertAlignmentReward],
        expert_frames: torch.Tensor,
        demos: MultiViewVideos,
        *,
        pixels_key: str,
        view_key: str,
        capacity: int,
        iterations: int,
        episodes: int,
        sequences_per_batch: int,
        steps_per_sequence: int,
        lr: float,
        reg_lambda: float,
        gamma: float,
        seed: int,
        align_successes: bool = False,
        success_fraction: float = SUCCESS_FRACTION,
    ) -> None:
        if iterations < 1:
            raise ValueError(f"refresh iterations must be >= 1, got {iterations}")
        self.net = net
        self.embedding = ATNetEmbedding(net)
        self.rewards = list(rewards)
        self.expert_frames = torch.as_tensor(expert_frames)
        self.pool = EpisodePool(demos, episodes)
        self.pixels_key, self.view_key = pixels_key, view_key
        self.iterations = iterations
        self.reg_lambda = reg_lambda
        self.gamma = gamma
        self.sampler = TimeContrastiveSampler(
            self.pool, sequences_per_batch=min(sequences_per_batch, len(demos)),
            steps_per_sequence=steps_per_sequence, augment=False, seed=seed,
            align_successes=align_successes)
        self.success_fraction = success_fraction
        self.optimizer = torch.optim.Adam(net.param_groups(), lr=lr)
        size = self.expert_frames.shape[1:]
        self.frames = torch.zeros((capacity, *size), dtype=torch.uint8)
        self.steps = torch.zeros(capacity, dtype=torch.long)
        self.stored = 0
        self.count = 0

    def add_batch(self, data: TensorDictBase) -> torch.Tensor:
        """Keeps a collector batch's next frames (for relabelling) and its finished episodes'
        two views (for training); returns each transition's row in the frame store, shaped as
        ``data``'s batch, to be stored with it as ``FRAME_INDEX_KEY``."""
        pixels = data["next", self.pixels_key]
        n = data.numel()
        if self.stored + n > len(self.frames):
            raise ValueError(f"the frame store holds {len(self.frames)} frames, this batch would "
                             f"make {self.stored + n}")
        index = torch.arange(self.stored, self.stored + n).reshape(data.batch_size)
        self.frames[self.stored: self.stored + n] = pixels.reshape(-1, *pixels.shape[-3:])
        self.steps[self.stored: self.stored + n] = data["next", "step_count"].reshape(-1)
        self.stored += n
        rows = data if data.ndim > 1 else data.unsqueeze(0)
        for row in rows.unbind(0):
            ends = row["next", "done"].reshape(-1).nonzero().reshape(-1).tolist()
            start = 0
            for end in ends:
                episode = row[start: end + 1]
                # whole episodes only, long enough for a batch's time steps (an episode that
                # terminate_on_failure ended early may not be)
                if bool((episode["step_count"][0] == 0).all()) \
                        and len(episode) >= self.sampler.steps_per_sequence:
                    # the outcome only matters (and is only read) when the batches align by it
                    success = self.sampler.align_successes and float(
                        episode["next", "beads_in_target"].reshape(-1)[-1]) >= self.success_fraction
                    self.pool.add([episode["next", self.pixels_key],
                                   episode["next", self.view_key]], success=success)
                start = end + 1
        return index

    def train(self) -> float:
        """``iterations`` N-pair steps on the pool; returns the mean loss."""
        self.net.train()
        total = 0.0
        for k in range(self.iterations):
            batch = self.sampler.batch(self.count * self.iterations + k)
            loss = time_contrastive_loss(self.net, batch, self.reg_lambda)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            value = float(loss.detach())
            if not math.isfinite(value):
                raise FloatingPointError(f"refresh {self.count + 1}: the N-pair loss became "
                                         f"{value}; lower refresh.lr")
            total += value
        self.net.eval()
        return total / self.iterations

    def retarget(self) -> torch.Tensor:
        """Embeds the expert video with the network as it is now; every reward compares with it."""
        trajectory = embed_trajectory(self.expert_frames, self.embedding)
        for reward in self.rewards:
            reward.set_expert(trajectory)
        return trajectory

    def frame_rewards(self) -> torch.Tensor:
        """The one-step reward of every stored frame under the current network and target."""
        reward = self.rewards[0]
        out = torch.empty(self.stored)
        for start in range(0, self.stored, EMBED_CHUNK):
            stop = min(start + EMBED_CHUNK, self.stored)
            step = TensorDict({reward.in_key: self.embedding.embed(self.frames[start:stop]),
                               reward.step_key: self.steps[start:stop]}, [stop - start])
            out[start:stop] = reward(TensorDict(next=step, batch_size=[stop - start]))[
                "next", reward.out_key].reshape(-1)
        return out

    def relabel(self, buffer: TensorDictReplayBuffer) -> int:
        """Recomputes the reward of every transition in ``buffer``; returns how many."""
        count = len(buffer)
        if count == 0:
            return 0
        stored = buffer.storage[:count].clone()  # ~0.5 kB per transition: the pixels are not in it
        rewards = self.frame_rewards()
        index = stored[FRAME_INDEX_KEY].reshape(-1)
        shape = stored["next", "reward"].shape
        if "steps_to_next_obs" in stored.keys():  # MultiStep's n-step sums
            stored["next", "original_reward"] = rewards[index].reshape(shape)
            new = nstep_returns(rewards, index, stored["steps_to_next_obs"], self.gamma)
        else:
            new = rewards[index]
        stored["next", "reward"] = new.reshape(shape)
        buffer.storage[torch.arange(count)] = stored
        return count

    def refresh(self, buffer: TensorDictReplayBuffer) -> dict[str, float]:
        """One refresh: train, retarget, relabel; returns its metrics."""
        loss = self.train()
        self.retarget()
        relabelled = self.relabel(buffer)
        self.count += 1
        return {"refresh_loss": loss, "refreshes": self.count,
                "refresh_relabelled": relabelled, "refresh_agent_episodes": len(self.pool.episodes)}

    def checkpoint(self, base: dict[str, Any]) -> dict[str, Any]:
        """The refreshed network as an embedding checkpoint: ``base`` (the checkpoint the run
        started from, whose cameras, demo seeds and drawing it keeps) with the trained weights
        and the number of refreshes, readable by :func:`atnet_rl.nets.load_embedding_net` and
        ``recipes/bench_reward.py``."""
        return {**base, "state_dict": copy.deepcopy(self.net.state_dict()),
                "refreshes": self.count}

    def state_dict(self) -> dict[str, Any]:
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(),
                "pool": self.pool.state_dict(), "frames": self.frames[: self.stored].clone(),
                "steps": self.steps[: self.stored].clone(), "count": self.count}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["net"])
        self.net.eval()
        self.optimizer.load_state_dict(state["optimizer"])
        self.pool.load_state_dict(state["pool"])
        self.stored = len(state["frames"])
        self.frames[: self.stored] = state["frames"]
        self.steps[: self.stored] = state["steps"]
        self.count = int(state["count"])
        self.retarget()  # the expert trajectory follows from the network
