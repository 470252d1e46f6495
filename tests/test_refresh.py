"""atnet_rl.agents.refresh: the reward's network trained on the agent's rollouts during RL, on a
real pour env, a real replay buffer and TorchRL's MultiStep; the n-step sums and the pool on
constructed cases."""

import copy

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from torchrl.data.postprocs import MultiStep

import envs
from atnet_rl.agents import ExpertVideo, alignment_target, make_pour_env, strip_for_buffer
from atnet_rl.agents.imitation_env import NOT_FOR_BUFFER, view_keys
from atnet_rl.agents.refresh import (
    FRAME_INDEX_KEY,
    EmbeddingRefresh,
    EpisodePool,
    check_refresh_every,
    nstep_returns,
)
from atnet_rl.agents.reward_sources import REWARD_EMBEDDING_KEY
from atnet_rl.data import MultiViewVideos, TimeContrastiveSampler, write_demo
from atnet_rl.nets import ATNet
from atnet_rl.replay import make_replay_buffer
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward, embed_trajectory

STEPS = 4  # per episode
CAMERA = "first_person"


def random_demos(root, successes: tuple[bool, ...] | None = None) -> MultiViewVideos:
    """Three demos of 10 random frames in two views; ``successes`` their meta's outcomes."""
    rng = np.random.default_rng(0)
    for k in range(3):
        views = [rng.integers(0, 256, (10, 32, 32, 3), dtype=np.uint8) for _ in range(2)]
        meta = {"seed": k} if successes is None else {"seed": k, "success": successes[k]}
        write_demo(root / "train" / f"demo{k}", views, [{}] * 10, meta)
    return MultiViewVideos(root, split="train", image_size=32)


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> MultiViewVideos:
    return random_demos(tmp_path_factory.mktemp("demos"))


@pytest.fixture(scope="module")
def outcome_demos(tmp_path_factory) -> MultiViewVideos:
    """The first two successful."""
    return random_demos(tmp_path_factory.mktemp("outcome_demos"), (True, True, False))


def test_nstep_returns_are_torchrls_multistep_sums():
    torch.manual_seed(0)
    rewards = torch.randn(1, 11, 1)
    done = torch.zeros(1, 11, 1, dtype=torch.bool)
    done[0, [4, 10]] = True  # two episodes, 5 and 6 steps
    data = TensorDict({"observation": torch.randn(1, 11, 2),
                       "next": {"observation": torch.randn(1, 11, 2), "reward": rewards,
                                "done": done, "terminated": torch.zeros_like(done),
                                "truncated": done.clone()}}, [1, 11])
    summed = MultiStep(gamma=0.9, n_steps=3)(data)
    ours = nstep_returns(rewards.reshape(-1), torch.arange(11), summed["steps_to_next_obs"], 0.9)
    assert torch.allclose(ours, summed["next", "reward"].reshape(-1), atol=1e-6)
    # by hand: the step before an episode's end sums two rewards, the last one its own
    r = rewards.reshape(-1)
    assert torch.isclose(ours[3], r[3] + 0.9 * r[4]) and torch.isclose(ours[4], r[4])


@pytest.mark.parametrize("every", [0, -2, 2.5, True, "often"])
def test_a_refresh_interval_must_be_a_positive_integer(every):
    with pytest.raises(ValueError, match="positive integer"):
        check_refresh_every(every)
    check_refresh_every(None)
    check_refresh_every(3)


def test_the_pool_keeps_the_latest_episodes_and_the_sampler_draws_them(demos):
    pool = EpisodePool(demos, max_episodes=2)
    for k in range(3):  # each episode's two views filled with their own values
        pool.add([torch.full((6, 32, 32, 3), 10 * k + v, dtype=torch.uint8) for v in range(2)])
    assert len(pool) == 5 and pool.names[-2:] == ["agent_1", "agent_2"]
    assert pool.length(4) == 6 and pool.num_views(4) == 2 and pool.length(0) == 10
    sampler = TimeContrastiveSampler(pool, sequences_per_batch=5, steps_per_sequence=2,
                                     augment=False)
    batch = sampler.batch(0)
    for k, index in ((1, 3), (2, 4)):
        rows = batch["sequence"] == index
        assert rows.sum() == 2  # all five sequences are drawn
        views = batch["anchor_view"][rows]
        assert torch.allclose(batch["anchor"][rows].amax((1, 2, 3)), (10 * k + views) / 255)
    with pytest.raises(ValueError, match="two or more views"):
        pool.add([torch.zeros(6, 32, 32, 3, dtype=torch.uint8)])
    restored = EpisodePool(demos, 2)
    restored.load_state_dict(pool.state_dict())
    assert restored.names == pool.names and torch.equal(restored.views(4)[1], pool.views(4)[1])


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1), st.booleans())
def test_set_expert_is_a_reward_built_with_that_expert(seed, normalize):
    g = torch.Generator().manual_seed(seed)
    first, second = torch.randn(6, 3, generator=g), torch.randn(6, 3, generator=g)
    reward = ExpertAlignmentReward(first, normalize=normalize, scale=0.5, window=1)
    reward.set_expert(second)
    fresh = ExpertAlignmentReward(second, normalize=normalize, scale=0.5, window=1)
    step = TensorDict(atnet_embedding=torch.randn(5, 3, generator=g),
                      step_count=torch.randint(0, 8, (5, 1), generator=g), batch_size=[5])
    assert torch.allclose(reward(TensorDict(next=step.clone(), batch_size=[5]))["next", "reward"],
                          fresh(TensorDict(next=step.clone(), batch_size=[5]))["next", "reward"])
    with pytest.raises(ValueError, match=r"finite \(6, 3\) tensor"):
        reward.set_expert(torch.zeros(5, 3))


def make_envs(net: ATNet, expert: ExpertVideo):
    """The recipe's refresh setup: the state on ``net``, the reward on a copy of it."""
    reward_net = copy.deepcopy(net).eval()
    target = alignment_target("embedding", expert, ATNetEmbedding(reward_net))
    target = type(target)(target.source, REWARD_EMBEDDING_KEY, target.trajectory)
    common = dict(image_size=32, policy_camera="third_person_0", num_beads=4,
                  max_episode_steps=STEPS, layout_seed=5, reward_scale=0.1,
                  reward_normalize=True, reward_net=reward_net)
    train = make_pour_env(ATNetEmbedding(net, keep_pixels=True), target, seed=3,
                          extra_cameras=(CAMERA,), **common)
    evaluation = make_pour_env(ATNetEmbedding(net, keep_pixels=True), target, **common)
    return reward_net, train, evaluation


def make_refresh(net: ATNet, rewards, expert: ExpertVideo, demos) -> EmbeddingRefresh:
    """Two iterations at a high learning rate, so that one refresh surely changes the net."""
    return EmbeddingRefresh(
        net, rewards, expert.frames, demos, pixels_key="pixels", view_key=view_keys(CAMERA)[0],
        capacity=4 * STEPS, iterations=2, episodes=4, sequences_per_batch=2,
        steps_per_sequence=2, lr=1e-2, reg_lambda=0.002, gamma=0.9, seed=0)


def rewards_of(*envs_):
    return [t for env in envs_ for t in env.transform if isinstance(t, ExpertAlignmentReward)]


def test_a_refresh_trains_the_rewards_network_retargets_and_relabels_the_buffer(demos):
    torch.manual_seed(0)
    net = ATNet(backbone="small", image_size=32).eval()
    state_weights = copy.deepcopy(net.state_dict())
    frames = np.random.default_rng(1).integers(0, 256, (STEPS + 1, 32, 32, 3), dtype=np.uint8)
    expert = ExpertVideo(frames, np.zeros((STEPS + 1, 6)), envs.__path__[0])
    reward_net, train, evaluation = make_envs(net, expert)
    rewards = rewards_of(train, evaluation)
    refresh = make_refresh(reward_net, rewards, expert, demos)
    buffer = make_replay_buffer(capacity=100, batch_size=4)
    try:
        data = train.rollout(2 * STEPS, break_when_any_done=False)  # two episodes, random actions
        data.set(FRAME_INDEX_KEY, refresh.add_batch(data))
        assert [v.shape for v in refresh.pool.episodes[1]] == [(STEPS, 32, 32, 3)] * 2
        assert torch.equal(refresh.pool.episodes[1][1], data["next", view_keys(CAMERA)[0]][STEPS:])
        data = MultiStep(0.9, 2)(data.unsqueeze(0))
        buffer.extend(strip_for_buffer(data, (*NOT_FOR_BUFFER, "pixels", view_keys(CAMERA)[0])))
        before = buffer.storage[:len(buffer)]["next", "reward"].clone()

        metrics = refresh.refresh(buffer)
        assert metrics["refreshes"] == 1 and metrics["refresh_relabelled"] == 2 * STEPS
        # the state's network is untouched, the reward's trained
        assert all(torch.equal(v, state_weights[k]) for k, v in net.state_dict().items())
        assert any(not torch.equal(v, state_weights[k]) for k, v in reward_net.state_dict().items())
        # every reward transform compares with the expert embedded by the trained network
        embedding = ATNetEmbedding(reward_net)
        trajectory = embed_trajectory(expert.frames, embedding)
        for reward in rewards:
            assert torch.allclose(reward.expert, trajectory)
        step = (trajectory[1:] - trajectory[:-1]).norm(dim=-1).mean()

        def paid(pixels, t):  # the reward's definition with the trained network
            return -0.1 * (embedding.embed(pixels) - trajectory[t]).norm(dim=-1) / step

        # the env pays with it from now on; the state still embeds with the first network
        after = train.rollout(STEPS)
        t = after["next", "step_count"].reshape(-1)
        assert torch.allclose(after["next", "reward"].reshape(-1),
                              paid(after["next", "pixels"], t), atol=1e-5)
        assert torch.allclose(after["next", "atnet_embedding"],
                              ATNetEmbedding(net).embed(after["next", "pixels"]), atol=1e-6)
        # the buffer's rewards: each step's under the new network, summed over 2 steps
        stored = buffer.storage[:len(buffer)]
        one = paid(refresh.frames[:2 * STEPS], refresh.steps[:2 * STEPS])
        index = stored[FRAME_INDEX_KEY]
        assert torch.allclose(stored["next", "original_reward"].reshape(-1), one[index], atol=1e-5)
        expected = torch.where(stored["steps_to_next_obs"].reshape(-1) == 2,
                               one[index] + 0.9 * one[(index + 1).clamp(max=2 * STEPS - 1)],
                               one[index])
        assert torch.allclose(stored["next", "reward"].reshape(-1), expected, atol=1e-5)
        assert not torch.allclose(stored["next", "reward"], before)
    finally:
        train.close()
        evaluation.close()

    # a resumed run's refresh: the same network, target, store and pool
    other_net, other_train, other_eval = make_envs(ATNet(backbone="small", image_size=32), expert)
    try:
        others = rewards_of(other_train, other_eval)
        restored = make_refresh(other_net, others, expert, demos)
        restored.load_state_dict(refresh.state_dict())
        assert all(torch.equal(v, reward_net.state_dict()[k])
                   for k, v in other_net.state_dict().items())
        assert torch.allclose(others[1].expert, trajectory) and restored.count == 1
        assert restored.stored == 2 * STEPS and torch.equal(restored.frames, refresh.frames)
        assert restored.pool.names == refresh.pool.names
    finally:
        other_train.close()
        other_eval.close()


def test_only_whole_episodes_long_enough_for_a_batch_enter_the_pool(demos):
    expert = ExpertVideo(np.zeros((STEPS + 1, 32, 32, 3), np.uint8), np.zeros((STEPS + 1, 6)),
                         envs.__path__[0])
    net = ATNet(backbone="small", image_size=32).eval()
    refresh = make_refresh(net, [ExpertAlignmentReward(torch.randn(STEPS + 1, 32))], expert, demos)
    # a batch that starts inside an episode, then one of 4 steps, then one of a single step
    steps = torch.tensor([2, 3, 0, 1, 2, 3, 0])
    done = torch.zeros(7, 1, dtype=torch.bool)
    done[[1, 5, 6]] = True
    pixels = torch.arange(7, dtype=torch.uint8).reshape(7, 1, 1, 1).expand(7, 32, 32, 3)
    data = TensorDict({"step_count": steps.unsqueeze(-1), "next": {
        "step_count": (steps + 1).unsqueeze(-1), "done": done, "pixels": pixels,
        view_keys(CAMERA)[0]: pixels + 100}}, [7])
    assert refresh.add_batch(data).tolist() == list(range(7))
    assert refresh.stored == 7 and torch.equal(refresh.frames[:7], pixels)
    assert len(refresh.pool.episodes) == 1
    kept = refresh.pool.episodes[0]
    assert torch.equal(kept[0], pixels[2:6]) and torch.equal(kept[1], pixels[2:6] + 100)
    with pytest.raises(ValueError, match="the frame store holds 16 frames"):
        refresh.add_batch(torch.cat([data, data]))


def test_an_aligned_refresh_counts_the_agents_pours_as_successes(outcome_demos):
    expert = ExpertVideo(np.zeros((STEPS + 1, 32, 32, 3), np.uint8), np.zeros((STEPS + 1, 6)),
                         envs.__path__[0])
    net = ATNet(backbone="small", image_size=32).eval()
    refresh = EmbeddingRefresh(
        net, [ExpertAlignmentReward(torch.randn(STEPS + 1, 32))], expert.frames, outcome_demos,
        pixels_key="pixels", view_key=view_keys(CAMERA)[0], capacity=8 * STEPS, iterations=1,
        episodes=2, sequences_per_batch=5, steps_per_sequence=2, lr=1e-3, reg_lambda=0.002,
        gamma=0.9, seed=0, align_successes=True, success_fraction=0.9)
    # three whole episodes ending with 0.9, 0.5 and 1.0 of the beads in; the pool keeps two
    steps = torch.arange(STEPS).repeat(3)
    done = (steps == STEPS - 1).unsqueeze(-1)
    beads = torch.tensor([0.9, 0.5, 1.0]).repeat_interleave(STEPS)
    pixels = torch.arange(3 * STEPS, dtype=torch.uint8).reshape(-1, 1, 1, 1).expand(-1, 32, 32, 3)
    data = TensorDict({"step_count": steps.unsqueeze(-1), "next": {
        "step_count": (steps + 1).unsqueeze(-1), "done": done, "beads_in_target": beads,
        "pixels": pixels, view_keys(CAMERA)[0]: pixels + 100}}, [3 * STEPS])
    refresh.add_batch(data)
    pool = refresh.pool
    assert pool.successes == [False, True] and pool.names[-2:] == ["agent_1", "agent_2"]
    assert [pool.meta(i)["success"] for i in range(len(pool))] == [True, True, False, False, True]
    # all five sequences in each batch: the two successful demos and the last episode share
    # one label per step, the failed demo and the 0.5 episode keep their own
    for step in range(3):
        batch = refresh.sampler.batch(step)
        sequence, time, labels = batch["sequence"], batch["time"], batch["labels"]
        successful = torch.tensor([int(i) in (0, 1, 4) for i in sequence])
        same = labels[:, None] == labels[None, :]
        expected = (time[:, None] == time[None, :]) & successful[:, None] & successful[None, :]
        assert torch.equal(same, expected | torch.eye(len(labels), dtype=torch.bool))
    restored = EpisodePool(outcome_demos, 2)
    restored.load_state_dict(pool.state_dict())
    assert restored.successes == pool.successes
    # without alignment no outcome is read (the pool's episodes count as not successful)
    plain = make_refresh(net, [ExpertAlignmentReward(torch.randn(STEPS + 1, 32))], expert,
                         outcome_demos)
    plain.add_batch(data.exclude(("next", "beads_in_target")))
    assert plain.pool.successes == [False] * 3
