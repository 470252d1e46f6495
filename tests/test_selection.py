"""The evaluation's return seen from other cameras (``atnet_rl.agents.selection``): exact values on
constructed episodes, and on the real pour env the same return as the env's own reward."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

import envs
from atnet_rl.agents import ExpertVideo, alignment_target, evaluate_policy, make_actor
from atnet_rl.agents.imitation_env import make_pour_env, view_keys
from atnet_rl.agents.selection import ViewReturn, selection_score
from atnet_rl.nets import ATNet
from atnet_rl.transforms import ATNetEmbedding, embed_trajectory

T = 6


@pytest.fixture(scope="module")
def embedding():
    torch.manual_seed(0)
    return ATNetEmbedding(ATNet(backbone="small", image_size=32).eval())


@pytest.fixture(scope="module")
def expert_frames():
    return np.random.default_rng(3).integers(0, 256, size=(T, 32, 32, 3), dtype=np.uint8)


def episode(frames: np.ndarray, steps: list[int]) -> TensorDict:
    """An env.rollout-like episode whose ``("next", "pixels_cam")`` frames are ``frames``."""
    n = len(steps)
    step = TensorDict(pixels_cam=torch.as_tensor(frames),
                      step_count=torch.tensor(steps).unsqueeze(-1), batch_size=[n])
    return TensorDict(next=step, batch_size=[n])


def test_the_experts_own_view_scores_zero_and_one_step_late_scores_one_step_per_step(
        embedding, expert_frames):
    score = ViewReturn(embedding, expert_frames, "pixels_cam", scale=0.1, window=0, normalize=True)
    steps = list(range(1, T))
    assert score(episode(expert_frames[1:], steps)) == pytest.approx(0.0, abs=1e-5)
    # frame t - 1 at step t: each distance is one expert step, normalised by their mean, so the
    # T - 1 steps sum to exactly T - 1 mean steps
    assert score(episode(expert_frames[:-1], steps)) == pytest.approx(-0.1 * (T - 1), rel=1e-5)
    forgiving = ViewReturn(embedding, expert_frames, "pixels_cam", scale=0.1, window=1,
                           normalize=True)
    assert forgiving(episode(expert_frames[:-1], steps)) == pytest.approx(0.0, abs=1e-5)


def test_unnormalised_distances_are_the_embeddings(embedding, expert_frames):
    score = ViewReturn(embedding, expert_frames, "pixels_cam", scale=2.0, window=0,
                       normalize=False)
    frames = expert_frames[::-1].copy()[: T - 1]
    expert = embed_trajectory(expert_frames, embedding)
    expected = -2.0 * (embed_trajectory(frames, embedding) - expert[1:]).norm(dim=-1).sum()
    assert score(episode(frames, list(range(1, T)))) == pytest.approx(float(expected), rel=1e-5)


def test_an_episode_without_the_cameras_frames_is_named(embedding, expert_frames):
    score = ViewReturn(embedding, expert_frames, "pixels_other", scale=1.0, window=0,
                       normalize=False)
    with pytest.raises(KeyError, match="no \\('next', 'pixels_other'\\) frames"):
        score(episode(expert_frames[1:], list(range(1, T))))


def test_selection_score_is_the_mean_over_cameras():
    assert selection_score(-3.0, {}) == -3.0
    assert selection_score(-3.0, {"a": -6.0, "b": 0.0}) == pytest.approx(-3.0)
    assert selection_score(-1.0, {"a": -2.0}) == pytest.approx(-1.5)


def test_in_the_pour_env_a_view_of_the_policy_camera_returns_the_envs_reward(embedding):
    """Seen from the policy camera itself, the view's return is the env's; rendering two seen
    cameras more changes neither the returns nor the beads of these episodes."""
    world = envs.PourEnv(image_size=32, num_beads=4)
    try:
        frames = []
        world.reset(seed=5, options={"layout_seed": 5})
        for _ in range(5):
            frames.append(world.render_camera("third_person_0"))
            world.step(np.zeros(6, np.float32))
    finally:
        world.close()
    video = ExpertVideo(np.stack(frames), np.zeros((5, 6)), envs.__path__[0])
    target = alignment_target("embedding", video, embedding)
    common = dict(image_size=32, policy_camera="third_person_0", num_beads=4,
                  max_episode_steps=4, layout_seed=5, reward_scale=0.1, reward_normalize=True)
    plain = make_pour_env(ATNetEmbedding(embedding.model), target, **common)
    rendered = make_pour_env(ATNetEmbedding(embedding.model), target,
                             extra_cameras=("third_person_0", "third_person_3"), **common)
    torch.manual_seed(1)
    actor = make_actor(plain.observation_spec["observation"].shape[-1],
                       plain.action_spec_unbatched, [16, 16], "relu", False)
    scorers = {
        "policy": ViewReturn(embedding, video.frames, view_keys("third_person_0")[0],
                             scale=0.1, window=0, normalize=True),
        "other": ViewReturn(embedding, video.frames, view_keys("third_person_3")[0],
                            scale=0.1, window=0, normalize=True),
    }
    try:
        alone = evaluate_policy(plain, actor, 2, 4, keep_frames=False, seed=7)
        scored = evaluate_policy(rendered, actor, 2, 4, keep_frames=False, seed=7,
                                 scorers=scorers)
    finally:
        plain.close()
        rendered.close()
    assert scored.returns == alone.returns and scored.beads_in_target == alone.beads_in_target
    # (the env embeds one frame per step, the view all at once: float round-off differs)
    assert scored.view_returns["policy"] == pytest.approx(scored.returns, rel=1e-4)
    assert scored.view_returns["other"] != pytest.approx(scored.returns, rel=1e-3)
    summary = scored.summary()
    means = {name: float(np.mean(r)) for name, r in scored.view_returns.items()}
    assert summary["mean_view_returns"] == means
    assert summary["selection_score"] == pytest.approx(
        (summary["mean_return"] + means["policy"] + means["other"]) / 3)
    assert alone.summary()["selection_score"] == alone.summary()["mean_return"]
