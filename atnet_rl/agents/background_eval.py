"""The evaluations during training in a second process, while the learner goes on.

The recipe's evaluations during training do not feed back into learning: they only choose the
actor the run keeps. They take a quarter to a third of a run's time (10 episodes of 80 steps
per member every 2000 frames), on the core the learner runs on, while the single-process
collector leaves the machine's other core idle. :class:`BackgroundEvaluator`
runs each of them in a worker process of its own, on the weights the actors had when it was
due, and hands the result back at the next evaluation point. The learner waits only when an
evaluation is not done by then.

The numbers are those of an evaluation in the learner's process: the worker builds the same
env (the same embedding networks, expert trajectories and reward rule, from a picklable
factory), replays the same seeded start poses and runs the same deterministic actor with the
same number of torch threads. An evaluation draws nothing from the learner's random
generators, so moving it out of the learner's process leaves training unchanged.

A checkpoint taken while an evaluation is under way stores it as :attr:`pending` (the frame
count and the weights); a resumed run submits it again and gets the same result.

Examples:
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> from atnet_rl.agents import make_actor
    >>> actor = make_actor(3, Bounded(-1.0, 1.0, shape=(2,)), (8,))
    >>> request = EvaluationRequest.of(2000, [actor])
    >>> request.frames, len(request.weights)
    (2000, 1)
"""

from __future__ import annotations

import copy
import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torchrl.envs import EnvBase

from atnet_rl.agents.policy_evaluation import evaluate_policy
from atnet_rl.agents.worker import Worker


@dataclass(frozen=True)
class EvaluationRequest:
    """One evaluation: the frame count it is due at and each population member's weights."""

    frames: int
    weights: tuple[dict[str, torch.Tensor], ...]

    @classmethod
    def of(cls, frames: int, actors: Sequence[torch.nn.Module]) -> EvaluationRequest:
        """A request for ``actors`` as they are now (their weights copied)."""
        return cls(int(frames), tuple(copy.deepcopy(actor.state_dict()) for actor in actors))

    def state_dict(self) -> dict[str, Any]:
        return {"frames": self.frames, "weights": list(self.weights)}

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> EvaluationRequest:
        return cls(int(state["frames"]), tuple(state["weights"]))


@dataclass(frozen=True)
class EvaluationSettings:
    """What every evaluation during training runs (:func:`evaluate_policy`'s arguments)."""

    episodes: int
    max_steps: int
    seed: int
    success_threshold: float
    expert_joint_pos: np.ndarray | None = None


def evaluate_request(env: EnvBase, actor: torch.nn.Module, request: EvaluationRequest,
                     settings: EvaluationSettings, progress: bool = True) -> list[dict[str, Any]]:
    """Each member's :meth:`EvaluationResult.summary` of ``request``; ``actor`` (any member's
    architecture) is loaded with each member's weights in turn."""
    summaries = []
    for weights in request.weights:
        actor.load_state_dict(weights)
        summaries.append(evaluate_policy(
            env, actor, settings.episodes, settings.max_steps, settings.expert_joint_pos,
            settings.success_threshold, keep_frames=False, seed=settings.seed,
            progress=progress).summary())
    return summaries


def _evaluation_server(make_env: Callable[[], EnvBase], actor: torch.nn.Module,
                       settings: EvaluationSettings) -> Callable[[dict[str, Any]], tuple]:
    """Builds, in the worker, the function that answers one request's state dict with its
    frame count, each member's summary and the seconds it took."""
    env = make_env()

    def evaluate(state: dict[str, Any]) -> tuple[int, list[dict[str, Any]], float]:
        request = EvaluationRequest.from_state_dict(state)
        start = time.perf_counter()
        summaries = evaluate_request(env, actor, request, settings, progress=False)
        return request.frames, summaries, time.perf_counter() - start

    return evaluate


class BackgroundEvaluator:
    """Evaluations during training in one worker process, one at a time.

    :meth:`submit` hands the worker the actors' weights and returns at once; :meth:`collect`
    waits for that evaluation's result. The recipe collects each evaluation at the next
    evaluation point, so the worker has the training between two of them to finish it.

    Args:
        make_env: a picklable factory of the eval env
            (:func:`~atnet_rl.agents.make_worker_env` with the eval env's arguments).
        actor: a module of the actors' architecture; the worker gets a copy.
        settings: what each evaluation runs.
        num_threads: torch intra-op threads of the worker; 0: torch's default.
    """

    def __init__(self, make_env: Callable[[], EnvBase], actor: torch.nn.Module,
                 settings: EvaluationSettings, num_threads: int = 1):
        self._worker = Worker(
            functools.partial(_evaluation_server, make_env, copy.deepcopy(actor), settings),
            "background evaluation", num_threads)
        self.pending: EvaluationRequest | None = None

    def submit(self, request: EvaluationRequest) -> None:
        """Starts ``request``'s evaluation in the worker."""
        if self.pending is not None:
            raise RuntimeError(f"the evaluation at {self.pending.frames} frames is still "
                               "pending: collect() it before submitting another")
        self._worker.send(request.state_dict())
        self.pending = request

    def collect(self) -> tuple[EvaluationRequest, list[dict[str, Any]], float]:
        """Waits for the pending evaluation; returns its request, each member's summary and
        the seconds the worker spent on it.

        Raises:
            RuntimeError: nothing is pending, the evaluation raised in the worker (its
                traceback in the message), or the worker died.
        """
        if self.pending is None:
            raise RuntimeError("no evaluation is pending")
        frames, summaries, seconds = self._worker.receive(
            f"the evaluation at {self.pending.frames} frames",
            "eval.background=false evaluates in the learner's process")
        request, self.pending = self.pending, None
        if frames != request.frames:
            raise RuntimeError(f"the background evaluation answered for {frames} frames, "
                               f"expected {request.frames}")
        return request, summaries, seconds

    def close(self) -> None:
        """Stops the worker (a pending evaluation is dropped)."""
        self._worker.close()
        self.pending = None
