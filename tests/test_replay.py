"""Prioritised combined replay: CER forcing, priorities, weights, state, DDPGLoss end to end."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import PrioritizedSampler
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from atnet_rl.replay import PrioritizedCombinedSampler, make_replay_buffer

OBS, ACT = 4, 2


def collector_batch(num_envs: int, steps: int, first_step: int = 0) -> TensorDict:
    """A fake collector batch [num_envs, steps] whose entries say which env and step they are."""
    env = torch.arange(num_envs).view(-1, 1).expand(num_envs, steps)
    step = torch.arange(first_step, first_step + steps).expand(num_envs, steps)
    n = (num_envs, steps)
    return TensorDict(
        {
            "env": env.clone(),
            "step": step.clone(),
            "observation": torch.randn(*n, OBS),
            "action": torch.rand(*n, ACT) * 2 - 1,
            "next": {
                "observation": torch.randn(*n, OBS),
                "reward": torch.randn(*n, 1),
                "done": torch.zeros(*n, 1, dtype=torch.bool),
                "terminated": torch.zeros(*n, 1, dtype=torch.bool),
            },
        },
        list(n),
    )


def tree_values(sampler: PrioritizedSampler, index: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(sampler._sum_tree[index])


@pytest.mark.parametrize("num_envs", [1, 3])
@pytest.mark.parametrize("layout", ["env_major", "time_major"])
def test_newest_transition_of_each_env_is_in_every_batch(num_envs, layout):
    rb = make_replay_buffer(capacity=50, batch_size=8, num_envs=num_envs, layout=layout)
    steps = 7
    for round_ in range(6):  # 6 * 7 * 3 > 50: the writes wrap around the storage
        data = collector_batch(num_envs, steps, first_step=round_ * steps)
        flat = data.reshape(-1) if layout == "env_major" else data.transpose(0, 1).reshape(-1)
        rb.extend(flat)
        newest_step = (round_ + 1) * steps - 1
        for _ in range(5):
            batch = rb.sample()
            assert batch.shape == (8,)
            assert batch["env"][-num_envs:].tolist() == list(range(num_envs))
            assert batch["step"][-num_envs:].tolist() == [newest_step] * num_envs
    assert rb.sampler.newest_index.tolist() == batch["index"][-num_envs:].tolist()


def test_single_adds_count_as_steps_of_the_envs_in_turn():
    rb = make_replay_buffer(capacity=20, batch_size=4, num_envs=2)
    for i in range(5):
        rb.add(TensorDict({"observation": torch.full((OBS,), float(i))}, []))
    assert rb.sampler.newest_index.tolist() == [3, 4]
    assert rb.sample()["index"][-2:].tolist() == [3, 4]


def test_no_index_is_forced_before_the_first_write_the_sampler_sees():
    storage = LazyTensorStorage(10)
    storage.set(torch.arange(4), TensorDict({"observation": torch.zeros(4, OBS)}, [4]))
    sampler = PrioritizedCombinedSampler(10, alpha=1.0, beta=1.0, num_envs=2)
    sampler.update_priority(torch.arange(4), torch.ones(4))
    index, info = sampler.sample(storage, 6)
    assert index.shape == (6,) and info["priority_weight"].shape == (6,)
    assert sampler.newest_index.tolist() == [-1, -1]


def test_a_batch_of_num_envs_holds_only_the_newest():
    rb = make_replay_buffer(capacity=10, batch_size=2, num_envs=2)
    rb.extend(collector_batch(2, 3).reshape(-1))
    assert rb.sample()["index"].tolist() == [2, 5]


def test_write_that_is_not_a_multiple_of_num_envs_raises():
    rb = make_replay_buffer(capacity=20, batch_size=4, num_envs=3)
    with pytest.raises(ValueError, match="7 transitions is not a multiple of num_envs=3"):
        rb.extend(collector_batch(1, 7).reshape(-1))


def test_sampling_frequencies_follow_priorities():
    alpha = 0.7
    priority = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0])
    rb = make_replay_buffer(capacity=64, batch_size=64, alpha=alpha, beta=0.4)
    rb.extend(collector_batch(1, 5).reshape(-1))
    rb.update_priority(torch.arange(5), priority)
    counts = torch.zeros(5)
    for _ in range(300):
        index = rb.sample()["index"]
        assert index[-1] == 4  # the newest, forced
        counts += torch.bincount(index[:-1], minlength=5)
    p = (priority + rb.sampler._eps) ** alpha
    expected = counts.sum() * p / p.sum()
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 18.47, (counts, expected)  # chi-square, 4 dof, p = 0.001
    # the same counts are far from uniform draws, so the test can tell the two apart
    uniform = counts.sum() / 5
    assert float(((counts - uniform) ** 2 / uniform).sum()) > 100


def test_weights_match_the_documented_formula_for_drawn_and_forced_samples():
    alpha, beta, eps = 1.0, 0.5, 1e-6
    rb = make_replay_buffer(capacity=32, batch_size=32, alpha=alpha, beta=beta, eps=eps)
    rb.extend(collector_batch(1, 5).reshape(-1))
    rb.update_priority(torch.arange(5), torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0]))
    batch = rb.sample()
    index = batch["index"]
    # (N P(i))^-beta / max_j (N P(j))^-beta = ((p_i + eps)^alpha / (p_min + eps)^alpha)^-beta
    expected = (((index + 1 + eps) ** alpha) / (1 + eps) ** alpha) ** -beta
    torch.testing.assert_close(batch["priority_weight"], expected.float())
    # the forced newest (index 4, priority 5) gets the weight a proportional draw of it gets
    assert index[-1] == 4
    assert batch["priority_weight"][-1].item() == pytest.approx(5 ** -0.5, rel=1e-5)
    drawn_4 = (index[:-1] == 4).nonzero()
    assert drawn_4.numel() > 0
    assert torch.all(batch["priority_weight"][drawn_4] == batch["priority_weight"][-1])


@settings(max_examples=25, deadline=None)
@given(
    priorities=st.lists(st.floats(0.0, 100.0), min_size=3, max_size=12),
    alpha=st.floats(0.0, 1.5),
    beta=st.floats(0.0, 1.0),
)
def test_weights_lie_in_unit_interval_and_follow_priority(priorities, alpha, beta):
    n = len(priorities)
    rb = make_replay_buffer(capacity=n, batch_size=n, alpha=alpha, beta=beta, num_envs=3)
    rb.extend(collector_batch(3, 1).reshape(-1))
    rb.extend(collector_batch(1, n).reshape(-1)[: n - n % 3])
    rb.update_priority(torch.arange(len(rb)), torch.tensor(priorities[: len(rb)]))
    batch = rb.sample()
    weight, index = batch["priority_weight"], batch["index"]
    assert torch.all((weight > 0) & (weight <= 1 + 1e-6))
    assert torch.all(index < len(rb))
    p = (torch.tensor(priorities[: len(rb)], dtype=torch.float64) + 1e-6) ** alpha
    expected = (p[index] / p.min()) ** -beta
    torch.testing.assert_close(weight.double(), expected, rtol=1e-4, atol=1e-6)


def test_priorities_update_from_td_error_written_into_a_sampled_batch():
    alpha, eps = 0.6, 1e-6
    rb = make_replay_buffer(capacity=30, batch_size=10, alpha=alpha, eps=eps, num_envs=2)
    rb.extend(collector_batch(2, 10).reshape(-1))
    batch = rb.sample()
    # a function of the index, so repeated indices in the batch agree; negative: |.| is taken
    batch["td_error"] = -(batch["index"].float() * 0.25 + 0.5)
    rb.update_tensordict_priority(batch)
    index = batch["index"].unique()
    expected = (index.float() * 0.25 + 0.5 + eps) ** alpha
    torch.testing.assert_close(tree_values(rb.sampler, index), expected)
    untouched = torch.tensor(sorted(set(range(20)) - set(index.tolist())))
    torch.testing.assert_close(tree_values(rb.sampler, untouched), torch.ones(len(untouched)))


def test_new_items_enter_with_the_max_priority_seen():
    alpha, eps = 0.6, 1e-6
    rb = make_replay_buffer(capacity=30, batch_size=4, alpha=alpha, eps=eps)
    rb.extend(collector_batch(1, 5).reshape(-1))
    torch.testing.assert_close(tree_values(rb.sampler, torch.arange(5)), torch.ones(5))
    rb.update_priority(torch.arange(5), torch.tensor([0.1, 7.0, 0.3, 2.0, 0.5]))
    rb.extend(collector_batch(1, 3).reshape(-1))
    # 7.0 stays the max even though later updates are smaller
    rb.update_priority(torch.tensor([1]), torch.tensor([0.2]))
    rb.extend(collector_batch(1, 2).reshape(-1))
    expected = torch.full((5,), (7.0 + eps) ** alpha)
    torch.testing.assert_close(tree_values(rb.sampler, torch.arange(5, 10)), expected)


def test_nan_or_inf_priorities_raise_and_change_nothing():
    rb = make_replay_buffer(capacity=30, batch_size=16)
    rb.extend(collector_batch(1, 20).reshape(-1))
    before = tree_values(rb.sampler, torch.arange(20))
    batch = rb.sample()
    td_error = torch.rand(16)
    td_error[[0, 3]] = float("nan")
    td_error[5] = float("inf")
    batch["td_error"] = td_error
    with pytest.raises(ValueError, match="3 of 16 priorities under 'td_error' are NaN or inf"):
        rb.update_tensordict_priority(batch)
    torch.testing.assert_close(tree_values(rb.sampler, torch.arange(20)), before)


def test_huge_finite_priorities_whose_sum_overflows_are_accepted():
    rb = make_replay_buffer(capacity=30, batch_size=4, alpha=0.5)
    rb.extend(collector_batch(1, 4).reshape(-1))
    rb.update_priority(torch.arange(2), torch.tensor([3e38, 3e38]))  # float32 sum is inf
    expected = torch.full((2,), 3e38**0.5)
    torch.testing.assert_close(tree_values(rb.sampler, torch.arange(2)), expected)


def test_nan_td_error_in_extended_data_raises():
    rb = make_replay_buffer(capacity=30, batch_size=4)
    data = collector_batch(1, 4).reshape(-1)
    data["td_error"] = torch.tensor([1.0, float("nan"), 2.0, 3.0])
    # TorchRL's extend re-raises what update_priority raised as a RuntimeError
    with pytest.raises(RuntimeError) as caught:
        rb.extend(data)
    assert isinstance(caught.value.__cause__, ValueError)
    assert "1 of 4 priorities under 'td_error'" in str(caught.value.__cause__)


def test_update_priority_with_a_tensordict_raises_in_torchrl_0_14():
    # why the docs say update_tensordict_priority: TorchRL 0.14's update_priority wants
    # (index, priority); if this starts passing, the docstrings need a second look
    rb = make_replay_buffer(capacity=30, batch_size=4)
    rb.extend(collector_batch(1, 8).reshape(-1))
    batch = rb.sample()
    batch["td_error"] = torch.rand(4)
    with pytest.raises(TypeError):
        rb.update_priority(batch)


def test_a_seeded_generator_makes_sampling_independent_of_the_global_seed():
    batches = []
    for global_seed in (1, 2):
        rb = make_replay_buffer(
            capacity=50, batch_size=8, num_envs=2, generator=torch.Generator().manual_seed(7)
        )
        torch.manual_seed(0)
        rb.extend(collector_batch(2, 10).reshape(-1))
        torch.manual_seed(global_seed)
        batches.append(rb.sample()["index"])
    assert torch.equal(batches[0], batches[1])


def fill_and_train(rb: TensorDictReplayBuffer, num_envs: int) -> None:
    for round_ in range(3):
        rb.extend(collector_batch(num_envs, 6, first_step=6 * round_).reshape(-1))
        batch = rb.sample()
        batch["td_error"] = torch.rand(batch.shape[0]) * 3
        rb.update_tensordict_priority(batch)


def assert_same_next_samples(rb: TensorDictReplayBuffer, other: TensorDictReplayBuffer) -> None:
    assert other.sampler.newest_index.tolist() == rb.sampler.newest_index.tolist()
    for seed in (3, 4):
        torch.manual_seed(seed)
        expected = rb.sample()
        torch.manual_seed(seed)
        got = other.sample()
        assert torch.equal(got["index"], expected["index"])
        assert torch.equal(got["priority_weight"], expected["priority_weight"])
        assert torch.equal(got["observation"], expected["observation"])
        assert got["index"][-2:].tolist() == rb.sampler.newest_index.tolist()


def test_state_dict_round_trip_gives_the_same_next_samples():
    rb = make_replay_buffer(capacity=40, batch_size=8, num_envs=2)
    fill_and_train(rb, 2)
    fresh = make_replay_buffer(capacity=40, batch_size=8, num_envs=2)
    fresh.load_state_dict(rb.state_dict())
    assert_same_next_samples(rb, fresh)


def test_dumps_loads_round_trip_gives_the_same_next_samples(tmp_path):
    rb = make_replay_buffer(capacity=40, batch_size=8, num_envs=2)
    fill_and_train(rb, 2)
    rb.dumps(tmp_path / "rb")
    fresh = make_replay_buffer(capacity=40, batch_size=8, num_envs=2)
    fresh.loads(tmp_path / "rb")
    assert_same_next_samples(rb, fresh)


def test_loading_state_of_another_cer_setup_raises(tmp_path):
    rb = make_replay_buffer(capacity=40, batch_size=8, num_envs=2)
    fill_and_train(rb, 2)
    other = make_replay_buffer(capacity=40, batch_size=8, num_envs=4)
    with pytest.raises(ValueError, match="num_envs=2.*this sampler has num_envs=4"):
        other.load_state_dict(rb.state_dict())
    plain = TensorDictReplayBuffer(
        storage=LazyTensorStorage(40), sampler=PrioritizedSampler(40, 0.6, 0.4), batch_size=8
    )
    plain.extend(collector_batch(1, 10).reshape(-1))
    plain.dumps(tmp_path / "plain")
    with pytest.raises(ValueError, match="cer_metadata.json is missing"):
        make_replay_buffer(capacity=40, batch_size=8).loads(tmp_path / "plain")


def test_empty_forgets_the_newest_indices():
    rb = make_replay_buffer(capacity=40, batch_size=8, num_envs=2)
    rb.extend(collector_batch(2, 4).reshape(-1))
    rb.empty()
    assert rb.sampler.newest_index.tolist() == [-1, -1]


def test_buffer_is_set_up_for_cer():
    rb = make_replay_buffer(capacity=40, batch_size=8, num_envs=2, alpha=0.5, beta=0.3)
    assert isinstance(rb.sampler, PrioritizedCombinedSampler)
    assert rb.priority_key == "td_error"
    assert not rb._prefetch  # a prefetched batch would predate the newest write
    assert (rb.sampler.alpha, rb.sampler.beta, rb.sampler.num_envs) == (0.5, 0.3, 2)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"capacity": 0, "batch_size": 1}, "capacity must be an int >= 1"),
        ({"capacity": 10, "batch_size": 11}, r"batch_size \(11\) must not exceed capacity"),
        ({"capacity": 10, "batch_size": 0}, "batch_size must be an int >= 1"),
        ({"capacity": 10, "batch_size": 4, "alpha": -0.1}, "alpha must be a finite float >= 0"),
        ({"capacity": 10, "batch_size": 4, "beta": -1.0}, "beta must be a finite float >= 0"),
        ({"capacity": 10, "batch_size": 4, "alpha": math.nan}, "alpha must be"),
        ({"capacity": 10, "batch_size": 4, "eps": 0.0}, "eps must be > 0"),
        ({"capacity": 10, "batch_size": 4, "num_envs": 0}, "num_envs must be an int >= 1"),
        ({"capacity": 10, "batch_size": 4, "num_envs": 5}, r"num_envs \(5\) must not exceed"),
        ({"capacity": 10, "batch_size": 4, "storage": "list"}, "storage must be one of"),
        ({"capacity": 10, "batch_size": 4, "layout": "random"}, "layout must be one of"),
        ({"capacity": 10, "batch_size": 4, "scratch_dir": "x"}, "scratch_dir is only used"),
    ],
)
def test_bad_arguments_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_replay_buffer(**kwargs)


def test_batch_smaller_than_the_forced_transitions_raises():
    storage = LazyTensorStorage(10)
    sampler = PrioritizedCombinedSampler(10, alpha=0.6, beta=0.4, num_envs=3)
    rb = TensorDictReplayBuffer(storage=storage, sampler=sampler, batch_size=2)
    rb.extend(collector_batch(3, 2).reshape(-1))
    with pytest.raises(ValueError, match=r"batch_size \(2\) is smaller than the 3 newest"):
        rb.sample()


def test_memmap_storage_works(tmp_path):
    rb = make_replay_buffer(
        capacity=20, batch_size=4, num_envs=2, storage="lazy_memmap", scratch_dir=tmp_path / "mm"
    )
    rb.extend(collector_batch(2, 3).reshape(-1))
    assert rb.sample()["step"][-2:].tolist() == [2, 2]


def test_ddpg_loss_step_on_a_sampled_batch_updates_priorities():
    alpha, eps = 0.6, 1e-6
    rb = make_replay_buffer(capacity=100, batch_size=16, alpha=alpha, eps=eps, num_envs=2)
    rb.extend(collector_batch(2, 12).reshape(-1))
    actor = TensorDictModule(
        MLP(in_features=OBS, out_features=ACT, num_cells=[16]),
        in_keys=["observation"],
        out_keys=["action"],
    )
    critic = ValueOperator(
        MLP(in_features=OBS + ACT, out_features=1, num_cells=[16]),
        in_keys=["observation", "action"],
    )
    loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
    updater = SoftUpdate(loss, eps=0.99)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)

    batch = rb.sample()
    assert batch["step"][-2:].tolist() == [11, 11]
    out = loss(batch)
    (out["loss_actor"] + out["loss_value"]).backward()
    assert all(p.grad is not None for p in critic.parameters())
    optimizer.step()
    updater.step()
    assert batch["td_error"].shape == (16,) and torch.all(batch["td_error"] >= 0)
    rb.update_tensordict_priority(batch)
    # DDPGLoss's td_error of a repeated index is identical, so the tree holds it exactly
    first = {}
    for i, td in zip(batch["index"].tolist(), batch["td_error"].tolist(), strict=True):
        first.setdefault(i, td)
    index = torch.tensor(list(first))
    expected = (torch.tensor(list(first.values())) + eps) ** alpha
    torch.testing.assert_close(tree_values(rb.sampler, index), expected)
