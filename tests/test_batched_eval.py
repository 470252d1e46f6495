"""The batched evaluation (``evaluate_policy`` on a ``SerialEnv`` of pour worlds) against the one
episode after the other: the default run's env (shipped nets, reward ensemble, fused forward)."""

import numpy as np
import pytest
import torch
from torchrl.envs import SerialEnv

import envs
from atnet_rl.agents import ExpertVideo, alignment_target, evaluate_policy, make_actor
from atnet_rl.agents import make_pour_env as pour_env
from atnet_rl.agents.reward_sources import AlignmentTarget
from atnet_rl.assets import shipped_checkpoint, shipped_ensemble
from atnet_rl.nets import load_embedding_net
from atnet_rl.transforms import ATNetEmbedding

STEPS = 6


@pytest.fixture(scope="module")
def make_env():
    nets = [load_embedding_net(path).eval()
            for path in (shipped_checkpoint("atnet"), *shipped_ensemble())]
    frames = np.random.default_rng(0).integers(0, 256, (STEPS + 1, 64, 64, 3), dtype=np.uint8)
    video = ExpertVideo(frames, np.zeros((STEPS + 1, 6)), envs.__path__[0])
    target = alignment_target("embedding", video, ATNetEmbedding(nets[0]))
    ensemble = tuple(
        (net, AlignmentTarget("embedding", f"ensemble_embedding_{k}", alignment_target(
            "embedding", video, ATNetEmbedding(net)).trajectory))
        for k, net in enumerate(nets[1:]))

    def make(workers: int):
        return pour_env(ATNetEmbedding(nets[0], keep_pixels=True), target, image_size=64,
                        policy_camera="third_person_0", num_beads=4, max_episode_steps=STEPS,
                        layout_seed=10007, reward_normalize=True, reward_scale=0.1,
                        reward_ensemble=ensemble, fuse_embeddings=True, num_workers=workers,
                        serial_workers=True)

    return make


@pytest.mark.parametrize("workers", [3, 2])  # one round; two rounds, the last one partial
def test_batched_episodes_are_the_serial_ones(make_env, workers):
    serial, batched = make_env(1), make_env(workers)
    try:
        assert isinstance(batched.base_env, SerialEnv) and batched.batch_size == (workers,)
        torch.manual_seed(0)
        actor = make_actor(serial.observation_spec["observation"].shape[-1],
                           serial.action_spec_unbatched, (32, 32))
        results = [evaluate_policy(env, actor, 3, STEPS, np.zeros((STEPS + 1, 6)), seed=11,
                                   progress=False) for env in (serial, batched)]
        again = evaluate_policy(batched, actor, 3, STEPS, np.zeros((STEPS + 1, 6)), seed=11,
                                progress=False)
    finally:
        serial.close()
        batched.close()
    one, many = results
    assert len(many.returns) == 3
    np.testing.assert_allclose(many.returns, one.returns, rtol=1e-5)
    np.testing.assert_allclose(many.beads_in_target, one.beads_in_target)
    np.testing.assert_allclose(many.joint_distances, one.joint_distances, rtol=1e-6)
    np.testing.assert_array_equal(many.frames, one.frames)
    assert many.frames.shape == (STEPS + 1, 64, 64, 3)
    # the episodes differ (three start poses), and a second evaluation replays them
    assert len(set(np.round(one.joint_distances, 6))) == 3
    assert again.returns == many.returns


def test_a_batched_evaluation_without_a_seed_runs_on(make_env):
    batched = make_env(2)
    try:
        torch.manual_seed(0)
        actor = make_actor(batched.observation_spec["observation"].shape[-1],
                           batched.action_spec_unbatched, (32, 32))
        first, second = (evaluate_policy(batched, actor, 2, STEPS, keep_frames=False,
                                         progress=False) for _ in range(2))
    finally:
        batched.close()
    assert first.frames is None and len(second.returns) == 2
    assert first.returns != second.returns  # the worlds' episode sequences go on
