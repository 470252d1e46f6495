"""Time-contrastive batches: the same instant seen from two views (multi-view TCN, N-pairs).

Batch ``step`` is drawn from a ``torch.Generator`` seeded with ``(seed, step)`` alone, so a batch
does not depend on the ones before it: iterating twice gives the same stream, and a resumed run
continues with :meth:`TimeContrastiveSampler.iterate` from its step.

One batch (the TCN reference's, see docs/design.md): ``S`` distinct sequences; in each, a window
of ``window`` consecutive frames at a uniformly random start, and ``K`` distinct time steps in it;
per pair an anchor view at random and a positive view drawn from the other views. Labels are
``0 .. N-1`` (N = S*K), so they are unique across the whole batch. With ``augment`` each of the
2N images is augmented on its own (:class:`atnet_rl.data.augment.TCNAugmentation`).

``align_successes`` (ours, beyond the paper) changes two things: the K steps are the same in
every sequence of the batch, and the pairs of the sequences whose ``meta.json`` says
``"success": true`` share one label per time step. The N-pair loss then pulls the successful
demos' frames at step t together, whatever differs between them (start pose, the path of the
arm), and pushes every other sequence's frame at the same step away from them: the intent is an
embedding of how far the task has got (the tilt over the target, where the beads are) rather
than of which demo it is watching, with the failed and agent videos' frames at the same instant
as the hard negatives. It needs demos that pour on the same schedule (the expert's script does,
within a few steps) and an outcome per video, a weak label the user gives or the simulator
knows. docs/results.md ("Successful demos aligned by step") has what it did: better on the
scripted pours, not on the agents' own episodes.

Examples:
    >>> ds = MultiViewVideos("runs/demos", split="train")  # doctest: +SKIP
    >>> batch = next(iter(TimeContrastiveSampler(ds, 2, 16)))  # doctest: +SKIP
    >>> batch["anchor"].shape, batch["labels"][:3]  # doctest: +SKIP
    (torch.Size([32, 3, 64, 64]), tensor([0, 1, 2]))
"""

from __future__ import annotations

from collections.abc import Iterator

import torch

from atnet_rl.data.augment import TCNAugmentation
from atnet_rl.data.videos import MultiViewVideos, frames_to_tensor

# Mixes (seed, step) into one 63-bit generator seed; a large odd multiplier keeps streams apart.
_STEP_MIX = 0x9E3779B97F4A7C15


def _gather(views: list[torch.Tensor], view: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
    """Frames ``views[view[j]][time[j]]`` stacked, without copying whole views."""
    out = torch.empty((len(view), *views[0].shape[1:]), dtype=views[0].dtype)
    for v, frames in enumerate(views):
        mask = view == v
        out[mask] = frames[time[mask]]
    return out


class TimeContrastiveSampler:
    """An infinite, seeded iterable of multi-view time-contrastive batches.

    Args:
        dataset: the videos; every sequence needs at least ``steps_per_sequence`` frames and
            two views.
        sequences_per_batch: ``S``, distinct sequences per batch (at most ``len(dataset)``).
        steps_per_sequence: ``K``, distinct time steps per sequence.
        augment: apply ``augmentation`` to every image.
        seed: seeds every random choice (sequences, window, times, views, augmentation).
        window: TCN draws the K steps from a window of this many consecutive frames (580).
        augmentation: the augmentation to use when ``augment``; TCN's defaults if None.
        align_successes: the same K steps in every sequence, one label per step for the
            successful sequences (see the module docstring); at least two sequences must be
            successful.

    Yields:
        dicts with ``anchor`` and ``positive`` float ``[N, 3, S, S]`` in [0, 1], ``labels``
        ``[N]`` (0..N-1), and ``sequence``, ``time``, ``anchor_view``, ``positive_view`` ``[N]``
        (long): where each pair came from.

    Examples:
        >>> sampler = TimeContrastiveSampler(ds, 2, 16, seed=0)  # doctest: +SKIP
        >>> batch = sampler.batch(0)  # doctest: +SKIP
    """

    def __init__(
        self,
        dataset: MultiViewVideos,
        sequences_per_batch: int = 2,
        steps_per_sequence: int = 16,
        augment: bool = True,
        seed: int = 0,
        window: int = 580,
        augmentation: TCNAugmentation | None = None,
        align_successes: bool = False,
    ):
        if not 1 <= sequences_per_batch <= len(dataset):
            raise ValueError(
                f"sequences_per_batch must be in [1, {len(dataset)}] (the dataset size), got "
                f"{sequences_per_batch}"
            )
        if steps_per_sequence < 1 or window < steps_per_sequence:
            raise ValueError(
                f"need 1 <= steps_per_sequence <= window, got {steps_per_sequence} and {window}"
            )
        for i in range(len(dataset)):
            if dataset.num_views(i) < 2:
                raise ValueError(f"sequence {dataset.names[i]!r} has one view, two are needed")
            if dataset.length(i) < steps_per_sequence:
                raise ValueError(
                    f"sequence {dataset.names[i]!r} has {dataset.length(i)} frames, fewer than "
                    f"steps_per_sequence={steps_per_sequence}"
                )
        self.align_successes = align_successes
        self.dataset = dataset
        if align_successes:
            successful = sum(self.is_successful(i) for i in range(len(dataset)))
            if successful < 2:
                raise ValueError(
                    f"align_successes needs at least two sequences whose meta.json has "
                    f"\"success\": true, got {successful} of {len(dataset)}"
                )
        self.sequences_per_batch = sequences_per_batch
        self.steps_per_sequence = steps_per_sequence
        self.augment = augment
        self.seed = seed
        self.window = window
        self.augmentation = augmentation if augmentation is not None else TCNAugmentation()

    def is_successful(self, index: int) -> bool:
        """Whether sequence ``index`` counts as successful: its meta's ``"success"``. Read per
        batch, since a pool that grows has new outcomes; only with
        ``align_successes``, since other pools need no meta."""
        return bool(self.dataset.meta(index).get("success", False))

    @property
    def batch_size(self) -> int:
        """Pairs per batch, ``N = S * K``."""
        return self.sequences_per_batch * self.steps_per_sequence

    def generator(self, step: int) -> torch.Generator:
        """The generator batch ``step`` draws from."""
        return torch.Generator().manual_seed((self.seed * _STEP_MIX + step) % 2**63)

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        return self.iterate(0)

    def iterate(self, start: int = 0) -> Iterator[dict[str, torch.Tensor]]:
        """Batches ``start``, ``start + 1``, ... (forever)."""
        step = start
        while True:
            yield self.batch(step)
            step += 1

    def batch(self, step: int) -> dict[str, torch.Tensor]:
        """Batch number ``step`` of this sampler's stream."""
        g = self.generator(step)
        ds, k = self.dataset, self.steps_per_sequence
        chosen = torch.randperm(len(ds), generator=g)[: self.sequences_per_batch].tolist()
        decoded = [ds.views(index) for index in chosen]  # decoded first: exact lengths
        for index, views in zip(chosen, decoded, strict=True):
            if views[0].shape[0] < k:
                raise ValueError(
                    f"sequence {ds.names[index]!r} has {views[0].shape[0]} decoded frames, fewer "
                    f"than steps_per_sequence={k}"
                )
        shared_t = None
        if self.align_successes:
            shortest = min(views[0].shape[0] for views in decoded)
            shared_t = torch.randperm(shortest, generator=g)[:k]
        anchors, positives, sequences, times, anchor_views, positive_views = [], [], [], [], [], []
        for index, views in zip(chosen, decoded, strict=True):
            length = views[0].shape[0]
            if shared_t is None:
                span = min(self.window, length)
                start = int(torch.randint(length - span + 1, (1,), generator=g))
                t = start + torch.randperm(span, generator=g)[:k]
            else:
                t = shared_t
            num_views = len(views)
            a = torch.randint(num_views, (k,), generator=g)
            p = (a + 1 + torch.randint(num_views - 1, (k,), generator=g)) % num_views
            anchors.append(_gather(views, a, t))
            positives.append(_gather(views, p, t))
            sequences.append(torch.full((k,), index, dtype=torch.long))
            times.append(t)
            anchor_views.append(a)
            positive_views.append(p)
        anchor = frames_to_tensor(torch.cat(anchors))
        positive = frames_to_tensor(torch.cat(positives))
        if self.augment:
            both = self.augmentation(torch.cat([anchor, positive]), g)
            anchor, positive = both[: len(anchor)], both[len(anchor) :]
        labels = torch.arange(self.batch_size)
        if self.align_successes:
            successful = torch.tensor([self.is_successful(i) for i in chosen]).repeat_interleave(k)
            # A successful pair's label is its step's position in the shared K (0..K-1); the
            # others keep their unique labels, all >= K.
            step_of_pair = torch.arange(self.batch_size) % k
            labels = torch.where(successful, step_of_pair, labels + k)
        return {
            "anchor": anchor,
            "positive": positive,
            "labels": labels,
            "sequence": torch.cat(sequences),
            "time": torch.cat(times),
            "anchor_view": torch.cat(anchor_views),
            "positive_view": torch.cat(positive_views),
        }

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(sequences={len(self.dataset)}, S={self.sequences_per_batch}, "
            f"K={self.steps_per_sequence}, augment={self.augment}, seed={self.seed})"
        )
