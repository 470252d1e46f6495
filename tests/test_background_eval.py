"""The background evaluator's protocol and failures (its numbers: tests/test_ddpg_recipe.py)."""

from __future__ import annotations

import functools
import operator
import os

import pytest
import torch
from torchrl.data import Bounded

from atnet_rl.agents import make_actor
from atnet_rl.agents.background_eval import (
    BackgroundEvaluator,
    EvaluationRequest,
    EvaluationSettings,
)

SETTINGS = EvaluationSettings(episodes=1, max_steps=4, seed=0, success_threshold=0.7)


def actor():
    return make_actor(3, Bounded(-1.0, 1.0, shape=(2,)), hidden_sizes=(4,))


def test_a_request_copies_the_weights_and_survives_a_checkpoint():
    members = [actor(), actor()]
    request = EvaluationRequest.of(800, members)
    with torch.no_grad():
        for p in members[1].parameters():
            p.add_(1.0)
    assert not all(torch.equal(request.weights[1][k], v)
                   for k, v in members[1].state_dict().items())
    restored = EvaluationRequest.from_state_dict(request.state_dict())
    assert restored.frames == 800 and len(restored.weights) == 2
    for ours, theirs in zip(restored.weights, request.weights, strict=True):
        assert all(torch.equal(ours[k], theirs[k]) for k in theirs)


def test_an_evaluation_that_raises_in_the_worker_is_raised_with_its_traceback():
    evaluator = BackgroundEvaluator(functools.partial(operator.truediv, 1, 0), actor(), SETTINGS)
    try:
        with pytest.raises(RuntimeError, match="no evaluation is pending"):
            evaluator.collect()
        evaluator.submit(EvaluationRequest.of(80, [actor()]))
        with pytest.raises(RuntimeError, match="at 80 frames is still pending"):
            evaluator.submit(EvaluationRequest.of(160, [actor()]))
        with pytest.raises(RuntimeError, match="(?s)at 80 frames failed in the background "
                                               "evaluation process.*ZeroDivisionError"):
            evaluator.collect()
    finally:
        evaluator.close()


def test_a_worker_that_dies_is_named_with_its_exit_code():
    evaluator = BackgroundEvaluator(functools.partial(os._exit, 3), actor(), SETTINGS)
    try:
        evaluator.submit(EvaluationRequest.of(160, [actor()]))
        with pytest.raises(RuntimeError, match=r"process died \(exit code 3\) during the "
                                               "evaluation at 160 frames"):
            evaluator.collect()
    finally:
        evaluator.close()
    assert evaluator.pending is None
