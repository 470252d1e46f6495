"""ATNetEmbedding, ExpertAlignmentReward and WorstCaseReward on real envs, batched envs, collectors,
buffers."""

import cv2
import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer, Unbounded
from torchrl.envs import Compose, GymWrapper, ParallelEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

import envs
from atnet_rl.nets import TCN, ATNet
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward, WorstCaseReward

SIZE = 32


class DotEnv(gym.Env):
    """A bright square moved by a 2-D action: a pixel env cheap enough for every test."""

    def __init__(self, size: int = SIZE, channels: int = 3, dtype=np.uint8):
        self.size, self.channels, self.dtype = size, channels, dtype
        self.observation_space = gym.spaces.Dict(
            {"pixels": gym.spaces.Box(0, 255, (size, size, channels), dtype)}
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _obs(self):
        image = np.zeros((self.size, self.size, self.channels), self.dtype)
        y, x = np.clip(self.position, 0, self.size - 4).astype(int)
        image[y : y + 4, x : x + 4] = (255, 128, 30)[: self.channels]
        return {"pixels": image}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(0, self.size, 2)
        return self._obs(), {}

    def step(self, action):
        self.position = self.position + 3.0 * np.asarray(action)
        return self._obs(), 0.0, False, False, {}


def make_env():
    return GymWrapper(DotEnv(), device="cpu")


def to_images(frames: torch.Tensor, size: int = SIZE) -> torch.Tensor:
    """The preprocessing the transform promises, written out: [N, H, W, 3] uint8 -> [N, 3, S, S]."""
    images = frames.permute(0, 3, 1, 2).float() / 255
    if images.shape[-1] != size:
        images = F.interpolate(images, size=(size, size), mode="bilinear", antialias=True)
    return images.clamp(0, 1)


def assert_same(actual: torch.Tensor, expected: torch.Tensor) -> None:
    """Embeddings of the same frames: tight, since a random net's embeddings of different frames
    lie only ~1e-4 apart (``test_the_test_net_tells_frames_apart`` keeps that margin honest)."""
    torch.testing.assert_close(actual, expected, rtol=0, atol=1e-6)


@pytest.fixture
def net():
    return ATNet(backbone="small", image_size=SIZE).eval()


@pytest.fixture
def expert(net):
    return torch.randn(6, net.embedding_dim)


def pipeline(net, expert, **embedding_kwargs):
    return Compose(
        StepCounter(), ATNetEmbedding(net, **embedding_kwargs), ExpertAlignmentReward(expert)
    )


def expected_reward(expert, embedding, step_count):
    t = step_count.squeeze(-1).clamp(max=expert.shape[0] - 1)
    return -(embedding - expert[t]).norm(dim=-1, keepdim=True)


# --- env integration -------------------------------------------------------------------------


def test_specs_and_rollout_on_a_pixel_env(net, expert):
    env = TransformedEnv(make_env(), pipeline(net, expert))
    check_env_specs(env, seed=0)
    spec = env.observation_spec["atnet_embedding"]
    assert isinstance(spec, Unbounded)
    assert spec.shape == (net.embedding_dim,) and spec.dtype == torch.float32
    assert "pixels" not in env.observation_spec.keys()
    assert env.reward_spec.shape == (1,) and env.reward_spec.dtype == torch.float32
    env.set_seed(0)
    rollout = env.rollout(8)
    assert "pixels" not in rollout.keys(True)
    assert rollout["next", "step_count"].squeeze(-1).tolist() == list(range(1, 9))
    torch.testing.assert_close(
        rollout["next", "reward"],
        expected_reward(expert, rollout["next", "atnet_embedding"], rollout["next", "step_count"]),
    )


def test_specs_and_rollout_on_the_pour_env(net, expert):
    world = envs.PourEnv(image_size=SIZE, num_beads=3, max_episode_steps=10)
    env = TransformedEnv(GymWrapper(world, device="cpu"), pipeline(net, expert, keep_pixels=True))
    check_env_specs(env, seed=0)
    assert {"joint_pos", "joint_vel", "pixels", "atnet_embedding", "step_count"} <= set(
        env.observation_spec.keys()
    )
    rollout = env.rollout(4)
    with torch.no_grad():
        by_hand = net(to_images(rollout["next", "pixels"]))
    assert_same(rollout["next", "atnet_embedding"], by_hand)
    torch.testing.assert_close(
        rollout["next", "reward"],
        expected_reward(expert, by_hand, rollout["next", "step_count"]),
    )
    env.close()


def test_embedding_at_reset_and_step_equals_the_model(net, expert):
    env = TransformedEnv(make_env(), pipeline(net, expert, keep_pixels=True))
    check_env_specs(env, seed=0)
    assert env.observation_spec["pixels"].dtype == torch.uint8
    env.set_seed(0)
    reset = env.reset()
    with torch.no_grad():
        by_hand = net(to_images(reset["pixels"][None]))[0]
    assert_same(reset["atnet_embedding"], by_hand)
    step = env.rand_step(reset)
    with torch.no_grad():
        by_hand = net(to_images(step["next", "pixels"][None]))[0]
    assert_same(step["next", "atnet_embedding"], by_hand)


@pytest.mark.parametrize("batched", [SerialEnv, ParallelEnv])
def test_batched_env_with_one_model_outside_the_workers(net, expert, batched):
    # fork: spawned workers would re-import this module (torch, torchrl, hypothesis) for ~20 s.
    kwargs = {"mp_start_method": "fork"} if batched is ParallelEnv else {}
    env = TransformedEnv(batched(2, make_env, **kwargs), pipeline(net, expert, keep_pixels=True))
    try:
        check_env_specs(env, seed=0)
        assert env.observation_spec["atnet_embedding"].shape == (2, net.embedding_dim)
        assert env.reward_spec.shape == (2, 1)
        rollout = env.rollout(4)
        assert rollout["next", "reward"].shape == (2, 4, 1)
        frames = rollout["next", "pixels"].flatten(0, 1)
        with torch.no_grad():
            by_hand = net(to_images(frames)).view(2, 4, -1)
        assert_same(rollout["next", "atnet_embedding"], by_hand)
        torch.testing.assert_close(
            rollout["next", "reward"],
            expected_reward(expert, by_hand, rollout["next", "step_count"]),
        )
    finally:
        env.close(raise_if_closed=False)


def test_collector_collects_expert_rewards(net, expert):
    env = TransformedEnv(make_env(), pipeline(net, expert))
    collector = Collector(env, None, frames_per_batch=5, total_frames=10)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        assert batch["next", "reward"].shape == (5, 1)
        torch.testing.assert_close(
            batch["next", "reward"],
            expected_reward(expert, batch["next", "atnet_embedding"], batch["next", "step_count"]),
        )
    assert batches[1]["next", "step_count"].squeeze(-1).tolist() == [6, 7, 8, 9, 10]


def test_attention_maps_are_output_and_declared(net, expert):
    levels = {1: "attention_1", 2: "attention_2", 3: "attention_3"}
    env = TransformedEnv(make_env(), pipeline(net, expert, keep_pixels=True, attention_keys=levels))
    check_env_specs(env, seed=0)
    reset = env.reset()
    with torch.no_grad():
        _, maps = net(to_images(reset["pixels"][None]), return_attention=True)
    for level, key in levels.items():
        assert env.observation_spec[key].shape == maps[level].shape[1:]
        assert_same(reset[key], maps[level][0])


def test_tcn_embeds_and_has_no_attention():
    tcn = TCN(backbone="small", image_size=SIZE)
    env = TransformedEnv(make_env(), Compose(StepCounter(), ATNetEmbedding(tcn)))
    check_env_specs(env, seed=0)
    with pytest.raises(ValueError, match=r"levels \[1\].*TCN"):
        ATNetEmbedding(tcn, attention_keys={1: "attention_1"})


# --- embedding transform on tensors -----------------------------------------------------------


def test_the_test_net_tells_frames_apart(net):
    env = DotEnv()
    env.reset(seed=0)
    frames = np.stack([env.step(np.ones(2, np.float32))[0]["pixels"] for _ in range(2)])
    with torch.no_grad():
        embeddings = net(to_images(torch.from_numpy(frames)))
    assert (embeddings[0] - embeddings[1]).abs().max() > 1e-5


def test_leading_batch_dims_and_resize(net):
    frames = torch.randint(0, 256, (4, 2, 48, 40, 3), dtype=torch.uint8)
    embedding = ATNetEmbedding(net)
    out = embedding(TensorDict(pixels=frames, batch_size=[4, 2]))
    assert out["atnet_embedding"].shape == (4, 2, net.embedding_dim)
    assert "pixels" not in out.keys()
    with torch.no_grad():
        by_hand = net(to_images(frames.flatten(0, 1))).view(4, 2, -1)
    assert_same(out["atnet_embedding"], by_hand)
    assert_same(embedding.embed(frames[1, 0]), by_hand[1, 0])


def test_forward_embeds_root_and_next_of_a_replay_sample(net):
    frames = torch.randint(0, 256, (3, SIZE, SIZE, 3), dtype=torch.uint8)
    sample = TensorDict(
        pixels=frames, next=TensorDict(pixels=frames.flip(0), batch_size=[3]), batch_size=[3]
    )
    out = ATNetEmbedding(net)(sample)
    with torch.no_grad():
        by_hand = net(to_images(frames))
    assert_same(out["atnet_embedding"], by_hand)
    assert_same(out["next", "atnet_embedding"], by_hand.flip(0))


def test_checkpoint_path_loads_the_same_net(net, tmp_path):
    net.save(tmp_path / "net.pt")
    frames = torch.randint(0, 256, (2, SIZE, SIZE, 3), dtype=torch.uint8)
    from_path = ATNetEmbedding(tmp_path / "net.pt").embed(frames)
    assert_same(from_path, ATNetEmbedding(net).embed(frames))


def test_frozen_by_default_and_fine_tune_keeps_gradients(net):
    frames = torch.randint(0, 256, (2, SIZE, SIZE, 3), dtype=torch.uint8)
    frozen = ATNetEmbedding(net).train()
    assert not frozen.model.training and not frozen.embed(frames).requires_grad
    tuned = ATNetEmbedding(ATNet(backbone="small", image_size=SIZE), fine_tune=True).train()
    assert tuned.model.training
    tuned.embed(frames).sum().backward()
    grads = [p.grad for p in tuned.model.parameters() if p.requires_grad]
    assert grads and any(g is not None and g.abs().sum() > 0 for g in grads)
    assert not tuned.eval().model.training


def test_pinned_device_ignores_moves(net):
    embedding = ATNetEmbedding(net, device="cpu")
    embedding.to("meta")
    assert next(embedding.model.parameters()).device.type == "cpu"
    frames = torch.randint(0, 256, (2, SIZE, SIZE, 3), dtype=torch.uint8)
    assert embedding.embed(frames).shape == (2, net.embedding_dim)


@pytest.mark.parametrize(
    "frames, match",
    [
        (torch.zeros(2, SIZE, SIZE, 4, dtype=torch.uint8), r"'pixels'.*\(2, 32, 32, 4\)"),
        (torch.zeros(2, 3, SIZE, SIZE, dtype=torch.uint8), r"'pixels'.*\(2, 3, 32, 32\)"),
        (torch.zeros(2, SIZE, SIZE, 3), r"'pixels'.*torch.float32"),
    ],
)
def test_bad_frames_raise_value_error(net, frames, match):
    with pytest.raises(ValueError, match=match):
        ATNetEmbedding(net)(TensorDict(pixels=frames, batch_size=[2]))


def test_missing_pixels_raise_key_error_naming_the_keys(net):
    td = TensorDict(observation=torch.zeros(2, 3), batch_size=[2])
    with pytest.raises(KeyError, match=r"'pixels'.*observation"):
        ATNetEmbedding(net)(td)
    with pytest.raises(KeyError, match=r"'pixels'.*observation"):
        ATNetEmbedding(net)._call(td)


def test_bad_pixel_spec_raises_at_spec_time(net):
    env = TransformedEnv(GymWrapper(DotEnv(channels=4), device="cpu"), ATNetEmbedding(net))
    with pytest.raises(ValueError, match=r"'pixels'.*\(32, 32, 4\)"):
        env.observation_spec  # noqa: B018


def test_bad_model_raises_type_error():
    with pytest.raises(TypeError, match="Linear"):
        ATNetEmbedding(torch.nn.Linear(2, 2))


# --- reward transform on constructed trajectories ---------------------------------------------

EXPERT = torch.tensor([[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]])


def step_td(embeddings, step_counts):
    embeddings = torch.as_tensor(embeddings, dtype=torch.float32)
    counts = torch.as_tensor(step_counts).view(-1, 1)
    return TensorDict(atnet_embedding=embeddings, step_count=counts, batch_size=[len(counts)])


def test_reward_is_minus_the_distance_to_the_expert_at_step_count():
    td = step_td([[0.0, 0.0], [0.0, 0.0], [6.0, 8.0], [6.0, 8.0], [3.0, 4.0]], [0, 1, 2, 3, 100])
    reward = ExpertAlignmentReward(EXPERT, scale=2.0)._call(td)["reward"]
    # t=0 -> E[0]; t=1 -> E[1] (5 away); t=2 -> E[2]; t>=T -> E[T-1].
    assert reward.shape == (5, 1) and reward.dtype == torch.float32
    assert reward.squeeze(-1).tolist() == [0.0, -10.0, 0.0, 0.0, -10.0]


def test_reward_handles_leading_batch_dims():
    td = TensorDict(
        atnet_embedding=torch.zeros(2, 3, 2),
        step_count=torch.tensor([[[0], [1], [2]], [[2], [1], [0]]]),
        batch_size=[2, 3],
    )
    reward = ExpertAlignmentReward(EXPERT)._call(td)["reward"]
    assert reward.squeeze(-1).tolist() == [[0.0, -5.0, -10.0], [-10.0, -5.0, 0.0]]


def test_window_forgives_a_time_shifted_trajectory():
    expert = torch.randn(10, 4)
    steps = torch.arange(2, 10)
    delayed = step_td(expert[steps - 2], steps)  # the agent is two steps behind the expert
    plain = ExpertAlignmentReward(expert)._call(delayed.clone())["reward"]
    windowed = ExpertAlignmentReward(expert, window=2)._call(delayed.clone())["reward"]
    assert (plain < -1e-3).all()
    assert windowed.abs().max() == 0
    narrow = ExpertAlignmentReward(expert, window=1)._call(delayed.clone())["reward"]
    assert (narrow < -1e-3).all()


def test_window_is_clipped_to_the_expert():
    # t = 0 with window 1 sees E[0], E[1]; t = 7 (past T) sees E[1], E[2].
    td = step_td([[3.0, 4.0], [0.0, 0.0]], [0, 7])
    reward = ExpertAlignmentReward(EXPERT, window=1)._call(td)["reward"]
    assert reward.squeeze(-1).tolist() == [0.0, -5.0]


def test_normalize_divides_by_the_expert_mean_step_distance():
    expert = torch.tensor([[0.0, 0.0], [3.0, 4.0], [3.0, 6.0]])  # steps of 5 and 2: mean 3.5
    td = step_td([[0.0, 7.0]], [0])
    reward = ExpertAlignmentReward(expert, normalize=True, scale=3.0)._call(td)["reward"]
    torch.testing.assert_close(reward, torch.tensor([[-3.0 * 7.0 / 3.5]]))


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 12),
    st.integers(0, 20),
    st.integers(0, 4),
    st.integers(0, 2**31 - 1),
)
def test_window_never_lowers_the_reward(steps, t, window, seed):
    generator = torch.Generator().manual_seed(seed)
    expert = torch.randn(steps, 3, generator=generator)
    td = step_td(torch.randn(1, 3, generator=generator), [t])
    narrow = ExpertAlignmentReward(expert, window=window)._call(td.clone())["reward"]
    wide = ExpertAlignmentReward(expert, window=window + 1)._call(td.clone())["reward"]
    assert narrow.item() <= 0 and wide.item() >= narrow.item()


def test_expert_is_a_buffer_that_moves_with_to():
    reward = ExpertAlignmentReward(EXPERT, normalize=True)
    assert "expert" in reward.state_dict()
    moved = reward.to("meta")
    assert moved.expert.device.type == "meta"
    assert moved.expert_step_distance.device.type == "meta"


def test_forward_relabels_replay_samples(net, expert):
    env = TransformedEnv(make_env(), pipeline(net, expert))
    env.set_seed(0)
    rollout = env.rollout(6)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10), batch_size=4)
    buffer.extend(rollout)
    new_expert = torch.randn_like(expert)
    buffer.append_transform(ExpertAlignmentReward(new_expert, scale=0.5))
    sample = buffer.sample()
    torch.testing.assert_close(
        sample["next", "reward"],
        0.5
        * expected_reward(
            new_expert, sample["next", "atnet_embedding"], sample["next", "step_count"]
        ),
    )


def test_pixels_in_the_buffer_are_embedded_on_sample(net, expert):
    env = TransformedEnv(make_env(), StepCounter())
    env.set_seed(0)
    rollout = env.rollout(5)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10), batch_size=3)
    buffer.extend(rollout)
    buffer.append_transform(ATNetEmbedding(net))
    buffer.append_transform(ExpertAlignmentReward(expert))
    sample = buffer.sample()
    assert "pixels" not in sample.keys(True)
    torch.testing.assert_close(
        sample["next", "reward"],
        expected_reward(expert, sample["next", "atnet_embedding"], sample["next", "step_count"]),
    )


def test_from_frames_and_from_video(net, tmp_path):
    embedding = ATNetEmbedding(net)
    env = DotEnv()
    env.reset(seed=0)
    frames = np.stack([env.step(np.ones(2, np.float32))[0]["pixels"] for _ in range(7)])
    reward = ExpertAlignmentReward.from_frames(frames, embedding, window=1)
    assert reward.window == 1
    assert_same(reward.expert, embedding.embed(torch.from_numpy(frames)))

    path = tmp_path / "expert.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 20.0, (SIZE, SIZE))
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    decoded = []
    capture = cv2.VideoCapture(str(path))
    while (read := capture.read())[0]:
        decoded.append(cv2.cvtColor(read[1], cv2.COLOR_BGR2RGB))
    from_video = ExpertAlignmentReward.from_video(path, embedding)
    assert from_video.expert.shape == (7, net.embedding_dim)
    by_hand = embedding.embed(torch.from_numpy(np.stack(decoded)))
    assert_same(from_video.expert, by_hand)


# --- reward transform: bad input --------------------------------------------------------------


@pytest.mark.parametrize("bad", [torch.zeros(5), torch.zeros(2, 3, 4), torch.zeros(0, 3)])
def test_expert_must_be_two_dimensional(bad):
    with pytest.raises(ValueError, match=r"\[T, D\]"):
        ExpertAlignmentReward(bad)


def test_width_mismatch_raises_naming_both_widths(net):
    env = TransformedEnv(make_env(), pipeline(net, torch.zeros(4, net.embedding_dim + 1)))
    widths = rf"width {net.embedding_dim}.*width {net.embedding_dim + 1}"
    with pytest.raises(ValueError, match=widths):
        env.observation_spec  # noqa: B018
    with pytest.raises(ValueError, match=r"width 2.*width 3"):
        ExpertAlignmentReward(torch.zeros(4, 3))._call(step_td([[0.0, 0.0]], [1]))


def test_missing_step_count_says_to_add_step_counter(net, expert):
    td = TensorDict(atnet_embedding=torch.zeros(1, 2), batch_size=[1])
    with pytest.raises(KeyError, match="StepCounter"):
        ExpertAlignmentReward(EXPERT)._call(td)
    with pytest.raises(KeyError, match="StepCounter"):
        ExpertAlignmentReward(EXPERT)(TensorDict(next=td, batch_size=[1]))
    env = TransformedEnv(make_env(), Compose(ATNetEmbedding(net), ExpertAlignmentReward(expert)))
    with pytest.raises(KeyError, match="StepCounter"):
        env.observation_spec  # noqa: B018


def test_missing_embedding_raises_key_error():
    td = TensorDict(step_count=torch.zeros(1, 1, dtype=torch.int64), batch_size=[1])
    with pytest.raises(KeyError, match=r"'atnet_embedding'.*step_count"):
        ExpertAlignmentReward(EXPERT)._call(td)


def test_unreadable_or_missing_video(net, tmp_path):
    embedding = ATNetEmbedding(net)
    with pytest.raises(FileNotFoundError, match="nope.mp4"):
        ExpertAlignmentReward.from_video(tmp_path / "nope.mp4", embedding)
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(ValueError, match="empty.mp4"):
        ExpertAlignmentReward.from_video(tmp_path / "empty.mp4", embedding)
    (tmp_path / "junk.mp4").write_bytes(b"not a video at all" * 100)
    with pytest.raises(ValueError, match="junk.mp4"):
        ExpertAlignmentReward.from_video(tmp_path / "junk.mp4", embedding)
    with pytest.raises(ValueError, match=r"T = 0"):
        ExpertAlignmentReward.from_frames(np.zeros((0, SIZE, SIZE, 3), np.uint8), embedding)


# --- WorstCaseReward -------------------------------------------------------------------------


def two_members(**rule):
    first = ExpertAlignmentReward(EXPERT, in_key="a", **rule)
    second = ExpertAlignmentReward(torch.tensor([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]]),
                                   in_key="b", **rule)
    return first, second


def test_worst_case_is_the_lowest_member_reward_at_each_step():
    a = torch.tensor([[0.0, 0.0], [3.0, 4.0], [0.0, 0.0]])
    b = torch.tensor([[0.0, 3.0], [0.0, 1.0], [6.0, 8.0]])
    td = TensorDict(a=a, b=b, step_count=torch.tensor([[0], [1], [2]]), batch_size=[3])
    reward = WorstCaseReward(list(two_members(scale=2.0)))._call(td)["reward"]
    # a is 0, 0, 10 from EXPERT; b is 3, 0, 10 from its expert (0, 0), (0, 1), (0, 2).
    assert reward.squeeze(-1).tolist() == [-6.0, 0.0, -20.0]


def test_worst_case_normalizes_each_member_by_its_own_expert_step():
    # EXPERT's steps are 5 long, the second member's 1: at 1 unit off, the second is 5x worse.
    td = TensorDict(a=torch.tensor([[3.0, 5.0]]), b=torch.tensor([[1.0, 1.0]]),
                    step_count=torch.tensor([[1]]), batch_size=[1])
    reward = WorstCaseReward(list(two_members(normalize=True)))._call(td)["reward"]
    torch.testing.assert_close(reward, torch.tensor([[-1.0]]))


def worst_case_reference(x: np.ndarray, experts: np.ndarray, t: int, window: int,
                         scale: float) -> np.ndarray:
    """The worst case written out in numpy, apart from the transform's code: for each member k,
    -scale * min over |o| <= window of ||x_k - expert_k[t + o]|| divided by expert_k's mean step
    length (a step past the trajectory's end is its last one, and so is t + o past it); then the
    least over the members."""
    rewards = []
    for member, expert in zip(x, experts, strict=True):
        end = len(expert) - 1
        frames = [expert[min(max(min(t, end) + o, 0), end)] for o in range(-window, window + 1)]
        distance = np.min([np.linalg.norm(member - f, axis=-1) for f in frames], axis=0)
        step = np.linalg.norm(np.diff(expert, axis=0), axis=-1).mean()
        rewards.append(-scale * distance / step)
    return np.min(rewards, axis=0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 6), st.integers(0, 2), st.floats(0.05, 3.0), st.integers(0, 2**31 - 1))
def test_worst_case_is_the_least_member_reward_of_an_independent_formula(t, window, scale, seed):
    generator = torch.Generator().manual_seed(seed)
    experts = torch.randn(3, 5, 3, generator=generator)
    x = torch.randn(3, 2, 3, generator=generator)
    members = [ExpertAlignmentReward(expert, in_key=key, window=window, normalize=True,
                                     scale=scale)
               for key, expert in zip("abc", experts, strict=True)]
    td = TensorDict({**{key: x[k] for k, key in enumerate("abc")},
                     "step_count": torch.full((2, 1), t)}, batch_size=[2])
    worst = WorstCaseReward(members)._call(td.clone())["reward"]
    expected = worst_case_reference(x.double().numpy(), experts.double().numpy(), t, window,
                                    scale)
    np.testing.assert_allclose(worst.squeeze(-1).numpy(), expected, rtol=1e-5, atol=1e-6)
    assert (expected < 0).all()  # a reward is a cost: the sign is checked, not only the order


def test_worst_case_relabels_replay_samples_and_declares_the_reward():
    members = list(two_members())
    steps = TensorDict(a=torch.zeros(2, 2), b=torch.zeros(2, 2),
                       step_count=torch.tensor([[1], [2]]), batch_size=[2])
    sample = WorstCaseReward(members)(TensorDict(next=steps, batch_size=[2]))
    assert sample["next", "reward"].squeeze(-1).tolist() == [-5.0, -10.0]
    env = TransformedEnv(make_env(), Compose(
        StepCounter(),
        ATNetEmbedding(ATNet(backbone="small", image_size=SIZE).eval(), out_keys=["a"],
                       keep_pixels=True),
        ATNetEmbedding(ATNet(backbone="small", image_size=SIZE).eval(), out_keys=["b"]),
        WorstCaseReward([ExpertAlignmentReward(torch.randn(4, 32), in_key=key) for key in "ab"]),
    ))
    check_env_specs(env, seed=0)
    assert env.reward_spec.shape == (1,) and env.reward_spec.dtype == torch.float32


@pytest.mark.parametrize("members, match", [
    (lambda: [ExpertAlignmentReward(EXPERT)], "at least two"),
    (lambda: [ExpertAlignmentReward(EXPERT), torch.nn.Identity()], "at least two"),
    (lambda: [ExpertAlignmentReward(EXPERT), ExpertAlignmentReward(EXPERT)], "distinct"),
    (lambda: [ExpertAlignmentReward(EXPERT, in_key="a"),
              ExpertAlignmentReward(EXPERT, in_key="b", step_key="t")], "one step counter"),
])
def test_worst_case_refuses_bad_members(members, match):
    with pytest.raises(ValueError, match=match):
        WorstCaseReward(members())


def test_worst_case_names_a_missing_member_entry():
    td = TensorDict(a=torch.zeros(1, 2), step_count=torch.tensor([[1]]), batch_size=[1])
    with pytest.raises(KeyError, match="'b' not found"):
        WorstCaseReward(list(two_members()))._call(td)
