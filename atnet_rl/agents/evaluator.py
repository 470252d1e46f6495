"""The evaluations during training and the actor a run keeps, behind one object.

:class:`Evaluator` runs each evaluation the recipe's loop asks for, in the learner's process or
in a worker process (``eval.background``, :class:`~atnet_rl.agents.background_eval.
BackgroundEvaluator`), scores every population member, offers the best member's weights to the
kept actor (:class:`BestActor`) and records the evaluation in the run's
:class:`~atnet_rl.agents.ddpg.Progress`. Both ways give the same numbers; the background one
hands each result back at the next evaluation point (or at :meth:`Evaluator.finish`).

Why not TorchRL 0.14's :class:`torchrl.collectors.Evaluator`: it collects its episodes with a
``Collector`` from wherever the eval env's episodes stand, with no seed per evaluation, while
every evaluation here replays the same seeded start poses (so that evaluations compare); it
runs one set of weights per request, where each evaluation here scores every population
member; and its ``state_dict`` refuses to be taken while an evaluation is pending, where a
checkpoint here must hold the evaluation under way (:meth:`Evaluator.state_dict`) for a killed
run to resume to the numbers of an uninterrupted one.

Examples:
    >>> import torch
    >>> best = BestActor()
    >>> best.offer({"w": torch.zeros(1)}, -5.0, frames=100)
    True
    >>> best.offer({"w": torch.ones(1)}, -6.0, frames=200), best.frames
    (False, 100)
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs import EnvBase

from atnet_rl.agents.background_eval import (
    BackgroundEvaluator,
    EvaluationRequest,
    EvaluationSettings,
    evaluate_request,
)
from atnet_rl.agents.ddpg import Progress
from atnet_rl.agents.policy_evaluation import EvaluationResult, evaluate_policy
from atnet_rl.agents.throughput import StageTimer


@dataclass
class BestActor:
    """The kept actor's weights (``None`` before any): the recipe offers each evaluation's mean
    return (the agent's own reward), in the order of the evaluations.

    ``tolerance=0`` keeps the actor with the highest score so far. ``tolerance=f`` keeps the
    newest actor whose score was, when offered, within ``f * |best|`` of the best score so far
    (``top``): of two actors that pour alike, which returns a little more on an evaluation's
    start poses says little about other start poses, and the later one has learned longer
    (measured in docs/results.md, "The kept actor").

    Args:
        tolerance: the fraction ``f`` (``eval.keep_tolerance`` of the recipe), in ``[0, 1)``.
    """

    tolerance: float = 0.0
    score: float = -math.inf  # the kept actor's
    top: float = -math.inf  # the best score offered so far
    frames: int = 0
    weights: dict[str, torch.Tensor] | None = None
    member: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.tolerance < 1.0:
            raise ValueError(f"tolerance must be in [0, 1), got {self.tolerance!r}")

    def offer(self, weights: Mapping[str, torch.Tensor], score: float, frames: int,
              member: int = 0) -> bool:
        """Keeps a copy of the actor ``weights`` (a state dict; population ``member``'s at
        ``frames``) if ``score`` beats the best, or with a ``tolerance`` comes within it of the
        best; returns whether it did."""
        top = max(self.top, float(score))
        if not (score > self.top if self.tolerance == 0 else
                score >= top - self.tolerance * abs(top)):
            return False
        self.top = top
        self.score, self.frames, self.member = float(score), int(frames), int(member)
        self.weights = copy.deepcopy(dict(weights))
        return True

    def state_dict(self) -> dict[str, Any]:
        return {"score": self.score, "top": self.top, "frames": self.frames,
                "weights": self.weights, "member": self.member}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.score, self.frames = float(state["score"]), int(state["frames"])
        self.top = float(state.get("top", self.score))  # older checkpoints kept the best only
        self.weights = state["weights"]
        self.member = int(state.get("member", 0))


class Evaluator:
    """Every evaluation of a run: during training (in this process, or in ``background``) and
    the final one, and the kept actor (:attr:`best`).

    Args:
        env: the eval env of this process (the final evaluation, and the ones during training
            without ``background``).
        actors: the population's actors, in member order.
        settings: what each evaluation during training runs.
        progress: where each evaluation is recorded (:meth:`Progress.add_evaluation`).
        timer: the run's stage timer; the background worker's seconds go to ``eval_worker``.
        every_frames: an evaluation after each collector batch of ``frames_per_batch`` frames
            that ends at or past a multiple of it (0: none during training).
        background: the worker process, or ``None`` to evaluate in this process.
        keep_tolerance: :class:`BestActor`'s ``tolerance``.
    """

    def __init__(self, env: EnvBase, actors: list[TensorDictSequential],
                 settings: EvaluationSettings, progress: Progress, timer: StageTimer,
                 every_frames: int, frames_per_batch: int,
                 background: BackgroundEvaluator | None = None,
                 keep_tolerance: float = 0.0) -> None:
        self.env, self.actors, self.settings = env, actors, settings
        self.progress, self.timer, self.background = progress, timer, background
        self.every_frames, self.frames_per_batch = every_frames, frames_per_batch
        self.best = BestActor(keep_tolerance)
        self._scratch = copy.deepcopy(actors[0])  # loaded with each member's weights in turn

    def after_batch(self, frames: int, last: bool) -> list[dict[str, float]]:
        """What the loop runs after the batch that brought the run to ``frames``: the
        evaluation due there, if one is, and for the ``last`` batch the wait for the one in the
        background (so that the last checkpoint holds its result); returns the metrics of each
        evaluation whose result is in."""
        due = self.every_frames and frames % self.every_frames < self.frames_per_batch
        return (self.evaluate(frames) if due else []) + (self.finish() if last else [])

    def evaluate(self, frames: int) -> list[dict[str, float]]:
        """Evaluates every member as it is now (due at ``frames``); returns the metrics of each
        evaluation whose result is in: this one in this process, the one before it in the
        background (this one's result comes at the next call or at :meth:`finish`)."""
        request = EvaluationRequest.of(frames, self.actors)
        if self.background is None:
            return [self._keep(request, evaluate_request(self.env, self._scratch, request,
                                                         self.settings))]
        done = self.finish()
        self.background.submit(request)
        return done

    def finish(self) -> list[dict[str, float]]:
        """Waits for the evaluation under way in the background, if any, and keeps it."""
        if self.background is None or self.background.pending is None:
            return []
        request, members, seconds = self.background.collect()
        self.timer.add("eval_worker", seconds)
        return [self._keep(request, members)]

    def _keep(self, request: EvaluationRequest, members: list[dict[str, Any]]) -> dict[str, float]:
        """Records an evaluation (each member's summary) and offers the best member's weights."""
        top = max(range(len(members)), key=lambda k: members[k]["mean_return"])
        self.best.offer(request.weights[top], members[top]["mean_return"], request.frames,
                        member=top)
        return self.progress.add_evaluation(members, top, frames=request.frames)

    def final(self, episodes: int, seed: int, keep_best: bool) -> tuple[EvaluationResult, str]:
        """The final evaluation, of the kept actor (``keep_best``, once there is one) or member
        0's last one, with the first episode's frames; returns it and which actor it was."""
        actor, label = self.actors[0], "last"
        if keep_best and self.best.weights is not None:
            actor.load_state_dict(self.best.weights)
            label = (f"best (evaluation return at {self.best.frames} frames"
                     + (f", member {self.best.member}" if len(self.actors) > 1 else "") + ")")
        result = evaluate_policy(self.env, actor, episodes, self.settings.max_steps,
                                 self.settings.expert_joint_pos, self.settings.success_threshold,
                                 keep_frames=True, seed=seed)
        return result, label

    def state_dict(self) -> dict[str, Any]:
        """The kept actor and the evaluation under way in the background (``None`` if none)."""
        pending = self.background.pending if self.background is not None else None
        return {"best_actor": self.best.state_dict(),
                "pending_evaluation": None if pending is None else pending.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restores the kept actor and submits again an evaluation that was under way (due
        before the checkpoint, its result not yet kept)."""
        self.best.load_state_dict(state["best_actor"])
        pending = state.get("pending_evaluation")
        if pending is not None:
            assert self.background is not None, "TrainingCheckpoint.resumable refuses this"
            self.background.submit(EvaluationRequest.from_state_dict(pending))

    def close(self) -> None:
        """Stops the background worker (a pending evaluation is dropped) and closes the env."""
        if self.background is not None:
            self.background.close()
        self.env.close(raise_if_closed=False)  # a batched env never stepped is closed already
