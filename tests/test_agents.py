"""atnet_rl.agents and the time feature: specs on real envs, reward sources on constructed cases,
seeded episodes, the learner's pieces and the evaluation summary."""

import json
import math

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Compose, EnvBase, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

import envs
from atnet_rl.agents import (
    BestActor,
    EvaluationResult,
    ExpertVideo,
    ExpertVideoError,
    alignment_target,
    check_reward_source,
    forced_per_update,
    make_actor,
    make_exploration_policy,
    make_pour_env,
    state_keys,
)
from atnet_rl.agents.imitation_env import SeededEpisodes
from atnet_rl.agents.reward_sources import AlignmentTarget
from atnet_rl.data import write_demo
from atnet_rl.nets import ATNet
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward, TimeFeature


class CounterEnv(EnvBase):
    """A one-number env of our own: the observation is the sum of the actions so far."""

    def __init__(self):
        super().__init__(batch_size=())
        self.observation_spec = Composite(observation=Unbounded(shape=(1,)))
        self.action_spec = Bounded(-1.0, 1.0, shape=(1,))
        self.reward_spec = Unbounded(shape=(1,))

    def _reset(self, tensordict):
        return TensorDict(observation=torch.zeros(1))

    def _step(self, tensordict):
        observation = tensordict["observation"] + tensordict["action"]
        return TensorDict(observation=observation, reward=-observation.abs(),
                          done=torch.zeros(1, dtype=torch.bool),
                          terminated=torch.zeros(1, dtype=torch.bool))

    def _set_seed(self, seed):
        return seed


@pytest.mark.parametrize("frequencies", [0, 2])
def test_time_feature_specs_and_values_on_an_env_of_our_own(frequencies):
    transforms = Compose(StepCounter(5), TimeFeature(5, frequencies=frequencies))
    env = TransformedEnv(CounterEnv(), transforms)
    check_env_specs(env)
    rollout = env.rollout(7, break_when_any_done=False)
    tau = torch.tensor([0, 1, 2, 3, 4, 0, 1]) / 5
    assert torch.allclose(rollout["time_feature"][:, 0], tau)
    assert torch.allclose(rollout["next", "time_feature"][:, 0], torch.tensor(
        [1, 2, 3, 4, 5, 1, 2]) / 5)
    assert rollout["time_feature"].shape == (7, 1 + 2 * frequencies)
    if frequencies:
        angle = torch.pi * 2 * tau  # k = 2
        assert torch.allclose(rollout["time_feature"][:, 2], angle.sin(), atol=1e-6)
        assert torch.allclose(rollout["time_feature"][:, 4], angle.cos(), atol=1e-6)


def test_time_feature_saturates_past_max_steps():
    feature = TimeFeature(max_steps=4)
    out = feature._call(TensorDict(step_count=torch.tensor([[2], [4], [9]])))
    assert out["time_feature"].squeeze(-1).tolist() == [0.5, 1.0, 1.0]


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_time_feature_rejects_a_bad_max_steps(bad):
    with pytest.raises(ValueError, match="max_steps must be an int >= 1"):
        TimeFeature(bad)


def test_time_feature_needs_a_step_counter():
    with pytest.raises(KeyError, match="add torchrl.envs.StepCounter"):
        _ = TransformedEnv(CounterEnv(), TimeFeature(5)).observation_spec


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return ATNet(backbone="small", image_size=32).eval()


def checked_rollout(net, **env_kwargs):
    """A 4-step rollout of a small pour env with the joints reward of an all-zero expert, after
    TorchRL's spec check."""
    video = ExpertVideo(np.zeros((5, 32, 32, 3), np.uint8), np.zeros((5, 6)), envs.__path__[0])
    target = alignment_target("joints", video)
    env = make_pour_env(ATNetEmbedding(net), target, image_size=32, policy_camera="third_person_0",
                        num_beads=4, max_episode_steps=4, seed=3, **env_kwargs)
    try:
        check_env_specs(env)
        return env.rollout(4)
    finally:
        env.close()


@pytest.mark.parametrize(("time_feature", "width"), [(True, 45), (False, 44)])
def test_pour_env_specs_with_and_without_the_time_feature(net, time_feature, width):
    rollout = checked_rollout(net, layout_seed=5, time_feature=time_feature)
    assert rollout["observation"].shape == (4, width)
    assert state_keys(time_feature)[-1] == ("time_feature" if time_feature else "joint_vel")
    assert state_keys(time_feature, "task_state")[:3] == ("joint_pos", "joint_vel", "task_state")
    assert state_keys(time_feature, "joint_pos")[0] == "atnet_embedding"
    if time_feature:
        assert rollout["observation"][:, -1].tolist() == [0.0, 0.25, 0.5, 0.75]
    # the joints reward: minus the distance of the joint angles to the (all-zero) expert's
    assert torch.allclose(rollout["next", "reward"].squeeze(-1),
                          -rollout["next", "joint_pos"].norm(dim=-1))


def test_target_cup_puts_the_task_states_offset_after_the_embedding(net):
    rollout = checked_rollout(net, layout_seed=None, target_cup=True)
    assert rollout["observation"].shape == (4, 47)
    dim = net.embedding_dim
    offset = rollout["observation"][:, dim + 12:dim + 14]  # after embedding, joint_pos, joint_vel
    assert torch.equal(offset, rollout["target_offset"])
    assert torch.equal(offset, rollout["task_state"][:, :2])
    assert torch.equal(rollout["observation"][:, dim:dim + 6], rollout["joint_pos"])
    assert state_keys(True, target_cup=True) == ("atnet_embedding", "joint_pos", "joint_vel",
                                                 "target_offset", "time_feature")


def test_pour_env_with_a_reward_ensemble_pays_the_worst_member(net):
    """The reward of a pour env with one ensemble member is, at every step, the lower of the
    state embedding's reward and the member's, each computed by hand from the frames."""
    torch.manual_seed(1)
    other = ATNet(backbone="small", image_size=32).eval()
    frames = np.random.default_rng(0).integers(0, 256, (5, 32, 32, 3), dtype=np.uint8)
    video = ExpertVideo(frames, np.zeros((5, 6)), envs.__path__[0])
    target = alignment_target("embedding", video, ATNetEmbedding(net))
    member = alignment_target("embedding", video, ATNetEmbedding(other))
    shifted = member.trajectory.clone()
    shifted[3:] += 10.0  # far from every frame from step 3 on: each member is the worst somewhere
    member = AlignmentTarget(member.source, "ensemble_embedding_0", shifted)
    env = make_pour_env(ATNetEmbedding(net, keep_pixels=True), target, image_size=32,
                        policy_camera="third_person_0", num_beads=4, max_episode_steps=4,
                        layout_seed=5, seed=3, reward_normalize=True, reward_scale=0.5,
                        reward_ensemble=((other, member),))
    try:
        check_env_specs(env)
        rollout = env.rollout(4)
    finally:
        env.close()
    assert "ensemble_embedding_0" not in rollout["next"].keys()
    pixels = rollout["next", "pixels"]
    steps = rollout["next", "step_count"]
    own = ExpertAlignmentReward(target.trajectory, normalize=True, scale=0.5).score(
        ATNetEmbedding(net).embed(pixels), steps)
    theirs = ExpertAlignmentReward(member.trajectory, normalize=True, scale=0.5).score(
        ATNetEmbedding(other).embed(pixels), steps)
    torch.testing.assert_close(rollout["next", "reward"], torch.minimum(own, theirs))
    assert (theirs < own).any() and (own < theirs).any()
    with pytest.raises(ValueError, match="must be distinct"):
        make_pour_env(ATNetEmbedding(net), target, image_size=32, policy_camera="third_person_0",
                      num_beads=4, max_episode_steps=4, layout_seed=5,
                      reward_ensemble=((other, target),))


def test_parallel_workers_run_their_own_episode_seeds(net):
    video = ExpertVideo(np.zeros((5, 32, 32, 3), np.uint8), np.zeros((5, 6)), envs.__path__[0])
    env = make_pour_env(ATNetEmbedding(net), alignment_target("joints", video), image_size=32,
                        policy_camera="third_person_0", num_beads=4, max_episode_steps=3,
                        layout_seed=5, seed=3, num_workers=2)
    try:
        first = env.reset()["joint_pos"]
    finally:
        env.close()
    # worker i's first episode is episode 0 of seed + i * WORKER_SEED_STRIDE
    from atnet_rl.agents.imitation_env import WORKER_SEED_STRIDE

    for worker in range(2):
        single = start_poses(seed=3 + worker * WORKER_SEED_STRIDE, first_episode=0, episodes=1)
        assert np.allclose(first[worker].numpy(), single[0], atol=1e-5)
    assert not torch.equal(first[0], first[1])


# -- reward sources: the expert's own trajectory scores 0, one step late exactly the definition --


def expert_demo(tmp_path, frames: int = 6, seed: int = 0) -> ExpertVideo:
    rng = np.random.default_rng(seed)
    meta = {"joint_pos": rng.normal(size=(frames, 6)).tolist(),
            "task_state": rng.normal(size=(frames, 7)).tolist(),
            "task_state_version": envs.TASK_STATE_VERSION}
    images = rng.integers(0, 256, size=(frames, 32, 32, 3), dtype=np.uint8)
    directory = write_demo(tmp_path / f"expert{seed}", [images], [{"c": 0}] * frames, meta)
    from atnet_rl.agents import load_expert_video

    return load_expert_video(directory, frames - 1)


def rewards_along(reward: ExpertAlignmentReward, key: str, values: torch.Tensor) -> torch.Tensor:
    steps = torch.arange(len(values)).unsqueeze(-1)
    out = reward(TensorDict(next=TensorDict({key: values, "step_count": steps}, [len(values)])))
    return out["next", "reward"].squeeze(-1)


@pytest.mark.parametrize("source", ["joints", "state"])
@pytest.mark.parametrize("normalize", [False, True])
def test_ceiling_rewards_on_constructed_trajectories(tmp_path, source, normalize):
    expert = expert_demo(tmp_path)
    target = alignment_target(source, expert)
    reward = ExpertAlignmentReward(target.trajectory, in_key=target.key, scale=0.5,
                                   normalize=normalize, weights=target.weights)
    trajectory = target.trajectory
    assert rewards_along(reward, target.key, trajectory).abs().max() == 0
    weights = torch.ones(trajectory.shape[-1]) if target.weights is None else target.weights
    if source == "state":
        assert torch.allclose(weights, torch.as_tensor(1 / envs.TASK_STATE_SCALE).float())
    late = torch.cat([trajectory[:1], trajectory[:-1]])  # step t shows the expert's t - 1
    expected = -0.5 * ((late - trajectory) * weights).norm(dim=-1)
    if normalize:
        expected /= ((trajectory[1:] - trajectory[:-1]) * weights).norm(dim=-1).mean()
    assert torch.allclose(rewards_along(reward, target.key, late), expected)
    assert expected[0] == 0 and (expected[1:] < 0).all()


def test_embedding_reward_of_the_expert_frames_is_zero(tmp_path, net):
    expert = expert_demo(tmp_path)
    embedding = ATNetEmbedding(net)
    target = alignment_target("embedding", expert, embedding)
    assert target.key == "atnet_embedding" and target.trajectory.shape == (6, net.embedding_dim)
    reward = ExpertAlignmentReward(target.trajectory, in_key=target.key)
    own = torch.stack([embedding.embed(torch.as_tensor(f)[None])[0] for f in expert.frames])
    assert rewards_along(reward, target.key, own).abs().max() < 1e-4


def test_reward_source_errors(tmp_path):
    with pytest.raises(ValueError, match=r"one of \['embedding', 'joints', 'state'\]"):
        check_reward_source("beads", user_video=False)
    with pytest.raises(ValueError, match="expert.video does not have"):
        check_reward_source("state", user_video=True)
    check_reward_source("embedding", user_video=True)
    bare = ExpertVideo(np.zeros((3, 32, 32, 3), np.uint8), None, tmp_path)
    with pytest.raises(ExpertVideoError, match="no joint_pos"):
        alignment_target("joints", bare)
    with pytest.raises(ExpertVideoError, match="no task_state"):
        alignment_target("state", bare)
    with pytest.raises(ValueError, match="needs the embedding transform"):
        alignment_target("embedding", bare)
    old = expert_demo(tmp_path, seed=1)
    meta_path = old.source / "meta.json"
    meta = json.loads(meta_path.read_text())
    del meta["task_state_version"]  # recorded before the task state's target frame
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ExpertVideoError, match="version 1, the env measures version 2"):
        alignment_target("state", old)


def test_weights_must_fit_the_trajectory():
    with pytest.raises(ValueError, match="weights must be 2 positive numbers"):
        ExpertAlignmentReward(torch.zeros(3, 2), weights=torch.tensor([1.0, 0.0]))


# -- seeded episodes: episode k depends on k alone ---------------------------------------------


def start_poses(seed: int, first_episode: int, episodes: int) -> list[np.ndarray]:
    env = SeededEpisodes(envs.PourEnv(image_size=16, num_beads=2), seed=seed, layout_seed=7,
                         first_episode=first_episode)
    try:
        return [env.reset()[0]["joint_pos"] for _ in range(episodes)]
    finally:
        env.close()


def test_episode_k_starts_the_same_whatever_came_before():
    poses = start_poses(seed=11, first_episode=0, episodes=3)
    assert all(not np.array_equal(poses[0], p) for p in poses[1:])
    resumed = start_poses(seed=11, first_episode=2, episodes=1)
    np.testing.assert_array_equal(resumed[0], poses[2])
    np.testing.assert_array_equal(start_poses(seed=11, first_episode=0, episodes=1)[0], poses[0])


# -- the learner's pieces and the evaluation summary -------------------------------------------


@given(frames=st.integers(1, 400), updates=st.integers(1, 400))
@settings(max_examples=60, deadline=None)
def test_forced_per_update_covers_every_new_transition(frames, updates):
    forced = forced_per_update(frames, updates)
    assert forced * updates >= frames
    assume(frames >= updates)
    assert (forced - 1) * updates < frames  # and no more than needed


def test_best_actor_keeps_the_highest_score_and_a_copy_of_its_weights():
    actor = make_actor(3, Bounded(-1.0, 1.0, shape=(2,)), hidden_sizes=(4,))
    best = BestActor()
    assert best.offer(actor.state_dict(), -5.0, 100)
    saved = {k: v.clone() for k, v in actor.state_dict().items()}
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(1.0)
    weights = actor.state_dict()
    assert not best.offer(weights, -6.0, 200) and not best.offer(weights, -5.0, 300)
    assert best.frames == 100
    assert all(torch.equal(best.weights[k], v) for k, v in saved.items())
    assert best.offer(weights, -4.0, 400) and best.frames == 400


def test_evaluation_summary_on_constructed_episodes():
    result = EvaluationResult(returns=[-3.0, -1.0], beads_in_target=[0.7, 0.69],
                              joint_distances=[0.5, 1.5], success_threshold=0.7)
    summary = result.summary()
    assert summary["success_rate"] == 0.5 and summary["mean_return"] == -2.0
    assert summary["mean_beads_in_target"] == pytest.approx(0.695)
    assert summary["mean_joint_distance"] == 1.0


def test_exploration_anneals_from_sigma_to_sigma_end():
    spec = Bounded(-1.0, 1.0, shape=(2,))
    policy = make_exploration_policy(make_actor(3, spec, hidden_sizes=(4,)), spec, kind="gaussian",
                                     sigma=0.4, sigma_end=0.1, annealing_frames=100)
    noise = policy[-1]
    assert noise.sigma.item() == pytest.approx(1.0)
    noise.step(50)
    assert noise.sigma.item() == pytest.approx(0.625)
    noise.step(100)
    assert noise.sigma.item() == pytest.approx(0.25)  # sigma_end / sigma, times the std 0.4


@pytest.mark.parametrize("dt", [0.01, 1.0])
def test_ou_noise_follows_its_time_step(dt):
    """The OU increments of a zero-mean-reverting process: the first step after a reset is
    ``sigma sqrt(dt) z``, the second ``(1 - theta dt) x_1 + sigma sqrt(dt) z'``."""
    spec = Bounded(-10.0, 10.0, shape=(2,))
    actor = make_actor(3, spec, hidden_sizes=(4,))
    policy = make_exploration_policy(actor, spec, kind="ou", sigma=0.3, sigma_end=0.3,
                                     theta=0.15, dt=dt)
    td = TensorDict(observation=torch.zeros(1, 3), is_init=torch.ones(1, 1, dtype=torch.bool),
                    batch_size=[1])
    with torch.no_grad():
        clean = actor(td.clone())["action"]
        torch.manual_seed(3)
        first = policy(td.clone())
        td2 = first.clone().set("is_init", torch.zeros(1, 1, dtype=torch.bool))
        second = policy(td2)
    torch.manual_seed(3)
    z1 = torch.randn(1, 2)
    z2 = torch.randn(1, 2)
    x1 = 0.3 * dt**0.5 * z1
    x2 = (1 - 0.15 * dt) * x1 + 0.3 * dt**0.5 * z2
    assert torch.allclose(first["action"] - clean, x1, atol=1e-6)
    assert torch.allclose(second["action"] - clean, x2, atol=1e-6)


def test_ou_time_step_must_be_positive():
    spec = Bounded(-1.0, 1.0, shape=(2,))
    with pytest.raises(ValueError, match="the OU time step dt must be > 0, got 0.0"):
        make_exploration_policy(make_actor(3, spec, hidden_sizes=(4,)), spec, dt=0.0)


def random_transitions(n: int, obs: int = 3, act: int = 2) -> TensorDict:
    return TensorDict({
        "observation": torch.randn(n, obs), "action": torch.rand(n, act) * 2 - 1,
        "next": {"observation": torch.randn(n, obs), "reward": torch.randn(n, 1),
                 "done": torch.zeros(n, 1, dtype=torch.bool),
                 "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])


def flat(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in module.parameters()])


@pytest.mark.parametrize("kind", ["ddpg", "td3"])
def test_learner_updates_the_critic_every_step_and_the_actor_as_its_kind_says(kind):
    from atnet_rl.agents import Learner, make_critic
    from atnet_rl.replay import make_replay_buffer

    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(2,))
    actor, critic = make_actor(3, spec, hidden_sizes=(8,)), make_critic(3, 2, hidden_sizes=(8,))
    learner = Learner(actor, critic, spec, kind=kind, policy_delay=2)
    buffer = make_replay_buffer(100, 8, forced_per_batch=1)
    buffer.extend(random_transitions(40))
    priorities_before = torch.as_tensor(buffer.sampler._sum_tree[torch.arange(40)]).clone()
    actor_changes = []
    for _ in range(4):
        before_actor, before_critic = flat(learner.loss.actor_network_params), flat(
            learner.loss.value_network_params if kind == "ddpg" else
            learner.loss.qvalue_network_params)
        metrics = learner.update(buffer, 1)
        after_critic = flat(learner.loss.value_network_params if kind == "ddpg" else
                            learner.loss.qvalue_network_params)
        assert not torch.equal(before_critic, after_critic)
        actor_changes.append(not torch.equal(before_actor, flat(learner.loss.actor_network_params)))
    assert metrics["updates"] == 4 and learner.updates == 4
    # DDPG moves the actor every update, TD3 every policy_delay-th (updates 0 and 2)
    assert actor_changes == ([True] * 4 if kind == "ddpg" else [True, False, True, False])
    # the sampled items got the batch's new priorities
    assert (torch.as_tensor(buffer.sampler._sum_tree[torch.arange(40)]) != priorities_before).any()


def test_a_horizon_ends_the_value_at_the_time_limit_and_nowhere_else():
    from atnet_rl.agents import Learner, make_critic

    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(2,))
    learner = Learner(make_actor(3, spec, hidden_sizes=(8,)), make_critic(3, 2, hidden_sizes=(8,)),
                      spec, gamma=0.9, horizon=5)
    batch = random_transitions(6)
    # bootstrap observations at steps 3, 4, 5, 5, 6, 2: rows 2, 3 and 4 lie at or past the horizon
    batch["next", "step_count"] = torch.tensor([[3], [4], [5], [5], [6], [2]])
    batch["next", "terminated"][0] = True  # a terminal before the horizon stays one
    ended = learner.end_at_horizon(batch.clone())
    assert ended["next", "terminated"].squeeze(-1).tolist() == [True, False, True, True, True,
                                                               False]
    target = learner.loss.loss_value(ended)[1]["target_value"].squeeze(-1)
    reward = batch["next", "reward"].squeeze(-1)
    assert torch.equal(target[[0, 2, 3, 4]], reward[[0, 2, 3, 4]])
    # below the horizon the target is TorchRL's own: reward + gamma * Q'(s', pi'(s'))
    learner.horizon = None
    untouched = learner.end_at_horizon(batch.clone())
    assert torch.equal(untouched["next", "terminated"], batch["next", "terminated"])
    bootstrapped = learner.loss.loss_value(untouched)[1]["target_value"].squeeze(-1)
    assert torch.equal(target[[1, 5]], bootstrapped[[1, 5]])
    assert not torch.isclose(bootstrapped[[2, 3, 4]], reward[[2, 3, 4]]).any()


def test_learner_rejects_an_unknown_kind():
    spec = Bounded(-1.0, 1.0, shape=(2,))
    from atnet_rl.agents import Learner, make_critic

    with pytest.raises(ValueError, match=r"loss kind must be one of \('ddpg', 'td3'\)"):
        Learner(make_actor(3, spec, hidden_sizes=(4,)), make_critic(3, 2, hidden_sizes=(4,)), spec,
                kind="sac")


def test_learning_rates_follow_the_half_cosine_and_a_resumed_learner_continues_it():
    from atnet_rl.agents import Learner, make_critic
    from atnet_rl.replay import make_replay_buffer

    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(2,))
    actor, critic = make_actor(3, spec, hidden_sizes=(8,)), make_critic(3, 2, hidden_sizes=(8,))
    learner = Learner(actor, critic, spec, lr_actor=1e-3, lr_critic=2e-3, lr_decay_to=0.2,
                      total_updates=8)
    buffer = make_replay_buffer(100, 8, forced_per_batch=1)
    buffer.extend(random_transitions(40))
    factors = []
    for _ in range(3):
        factors.append(learner.update(buffer, 4)["lr_factor"])
    # each call sets the rates for its updates from the count before it: 0, 4, 8 of 8 updates
    assert factors == pytest.approx([1.0, 0.6, 0.2])
    assert learner.optim_actor.param_groups[0]["lr"] == pytest.approx(2e-4)
    assert learner.optim_critic.param_groups[0]["lr"] == pytest.approx(4e-4)
    assert learner.lr_factor() == pytest.approx(0.2)  # held past the schedule's end
    resumed = Learner(make_actor(3, spec, hidden_sizes=(8,)), make_critic(3, 2, hidden_sizes=(8,)),
                      spec, lr_decay_to=0.2, total_updates=16)
    resumed.load_state_dict(learner.state_dict())
    assert resumed.lr_factor() == pytest.approx(0.2 + 0.8 * 0.5 * (1 + math.cos(math.pi * 12 / 16)))
    # its rates are its own schedule's at 12 of 16 updates, not the stored ones of 8
    assert resumed.optim_actor.param_groups[0]["lr"] == pytest.approx(3e-4 * resumed.lr_factor())


def test_total_updates_counts_the_batches_that_learn():
    from atnet_rl.ddpg_recipe.factories import total_updates

    cfg = OmegaConf.create({"optim": {"utd_ratio": 0.5}, "collector": {
        "total_frames": 20000, "frames_per_batch": 80, "init_random_frames": 1000}})
    # 250 batches; the 13th (1040 frames) is the first at or past 1000; 40 updates each
    assert total_updates(cfg) == (250 - 12) * 40
    cfg.collector.init_random_frames = 0
    cfg.collector.total_frames = 20001  # the collector rounds up to 251 whole batches
    assert total_updates(cfg) == 251 * 40


@pytest.mark.parametrize(("source", "target_cup", "width", "start"), [
    ("embedding", False, 32 + 12 + 9, 32),
    ("embedding", True, 32 + 12 + 2 + 9, 32),
    ("joints", False, 32 + 12 + 9, 32),
    ("state", False, 7 + 12 + 9, 0),  # the task state sorts after the joints
    ("state", True, 7 + 12 + 2 + 9, 0),
])
def test_joint_angles_are_found_in_a_runs_observation(source, target_cup, width, start):
    from atnet_rl.agents.agent_demos import _joint_pos_start

    cfg = OmegaConf.create({"env": {"max_episode_steps": 80}, "reward": {"source": source},
                            "state": {"time_feature": True, "time_frequencies": 4,
                                      "target_cup": target_cup}})
    assert _joint_pos_start(cfg, width) == start
