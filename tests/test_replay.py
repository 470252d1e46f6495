"""Prioritised combined replay: CER forcing, priorities, weights, state, DDPGLoss end to end."""

import json
import math
import pickle
from collections import Counter
from pathlib import Path

import pytest
import torch
from conftest import Payload
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import PrioritizedSampler
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from atnet_rl.replay import PrioritizedCombinedSampler, make_replay_buffer
from atnet_rl.replay_files import UnsafeDataError, check_data_dir, load_buffer, save_buffer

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


def flatten(data: TensorDict, layout: str) -> TensorDict:
    """A collector batch [num_envs, T] flattened the way ``layout`` says."""
    return data.reshape(-1) if layout == "env_major" else data.transpose(0, 1).reshape(-1)


def forced_tails(rb: TensorDictReplayBuffer, samples: int) -> list[TensorDict]:
    """The forced entries (the last ``forced_per_batch``) of the next ``samples`` batches."""
    n = rb.sampler.forced_per_batch
    return [rb.sample()[-n:] for _ in range(samples)]


@pytest.mark.parametrize("num_envs", [1, 3])
@pytest.mark.parametrize("layout", ["env_major", "time_major"])
def test_each_step_of_a_write_is_forced_in_turn_then_the_newest_of_each_env(num_envs, layout):
    capacity, steps = 50, 7
    rb = make_replay_buffer(capacity=capacity, batch_size=8, num_envs=num_envs, layout=layout)
    for round_ in range(6):  # 6 * 7 * 3 > 50: the writes wrap around the storage
        rb.extend(flatten(collector_batch(num_envs, steps, first_step=round_ * steps), layout))
        cursor = round_ * steps * num_envs  # where the round-robin writer started this write
        position = [  # [t][env] -> position of step t of env in the flattened write
            [e * steps + t if layout == "env_major" else t * num_envs + e for e in range(num_envs)]
            for t in range(steps)
        ]
        # forced_per_batch defaults to num_envs: batch t forces step t of every env, in env
        # order; after the 7 steps the queue is empty and the newest (step 6) is forced
        for t in [*range(steps), steps - 1, steps - 1]:
            batch = rb.sample()
            assert batch.shape == (8,)
            expected = [(cursor + p) % capacity for p in position[t]]
            assert batch["index"][-num_envs:].tolist() == expected
            assert batch["env"][-num_envs:].tolist() == list(range(num_envs))
            assert batch["step"][-num_envs:].tolist() == [round_ * steps + t] * num_envs
        assert rb.sampler.queued_index.numel() == 0
    assert rb.sampler.newest_index.tolist() == batch["index"][-num_envs:].tolist()


@pytest.mark.parametrize("num_envs", [1, 2])
@pytest.mark.parametrize("layout", ["env_major", "time_major"])
def test_over_the_updates_of_a_collector_batch_each_new_transition_is_forced_once(
    num_envs, layout
):
    # the recipe: 80 frames per collector batch, 40 updates, ceil(80 / 40) = 2 forced per batch
    frames, updates = 80, 40
    steps = frames // num_envs
    rb = make_replay_buffer(
        capacity=200, batch_size=16, num_envs=num_envs, layout=layout,
        forced_per_batch=math.ceil(frames / updates),
    )
    for write in range(3):  # 240 > 200: the third write wraps around the storage
        first = write * steps
        index = rb.extend(flatten(collector_batch(num_envs, steps, first_step=first), layout))
        tails = forced_tails(rb, updates)
        forced = torch.cat([tail["index"] for tail in tails])
        # the union of the forced places is exactly the 80 new indices, each once
        assert len(set(index.tolist())) == frames
        assert sorted(forced.tolist()) == sorted(index.tolist())
        # in time order: update k forces step k of both envs, or steps 2k, 2k + 1 of the one env
        for k, tail in enumerate(tails):
            if num_envs == 2:
                assert tail["env"].tolist() == [0, 1]
                assert tail["step"].tolist() == [first + k, first + k]
            else:
                assert tail["step"].tolist() == [first + 2 * k, first + 2 * k + 1]
        assert rb.sampler.queued_index.numel() == 0


@pytest.mark.parametrize(
    ("num_envs", "layout", "newest_in_write"),
    [
        (1, "env_major", [79, 79]),
        (1, "time_major", [79, 79]),
        (2, "env_major", [39, 79]),  # env 0 is 0-39, env 1 is 40-79
        (2, "time_major", [78, 79]),  # step 39 of env 0, of env 1
    ],
)
def test_samples_beyond_the_schedule_force_the_newest_of_each_env(
    num_envs, layout, newest_in_write
):
    frames, updates, extra = 80, 40, 10
    steps = frames // num_envs
    rb = make_replay_buffer(
        capacity=300, batch_size=16, num_envs=num_envs, layout=layout, forced_per_batch=2
    )
    for write in range(2):
        index = rb.extend(flatten(collector_batch(num_envs, steps, write * steps), layout))
        assert index.tolist() == list(range(write * frames, (write + 1) * frames))
        forced = [tail["index"].tolist() for tail in forced_tails(rb, updates + extra)]
        assert sorted(sum(forced[:updates], [])) == index.tolist()
        # the queue is dry: the newest transition of each env fills the forced places
        newest = [write * frames + i for i in newest_in_write]
        assert forced[updates:] == [newest] * extra
        assert rb.sampler.newest_index.tolist() == sorted(set(newest))
        # still only transitions of this write: none of the previous write is forced
        assert set(sum(forced, [])) == set(index.tolist())


@settings(max_examples=30, deadline=None)
@given(
    num_envs=st.integers(1, 4),
    steps=st.integers(1, 25),
    updates=st.integers(1, 40),
    writes=st.integers(1, 3),
    extra_capacity=st.integers(0, 50),
    batch_size=st.integers(1, 40),
    layout=st.sampled_from(["env_major", "time_major"]),
)
def test_the_schedule_forces_every_new_transition_and_only_new_ones(
    num_envs, steps, updates, writes, extra_capacity, batch_size, layout
):
    frames = num_envs * steps
    forced_per_batch = math.ceil(frames / updates)
    capacity = frames + extra_capacity
    assume(forced_per_batch <= batch_size <= capacity)
    rb = make_replay_buffer(
        capacity=capacity, batch_size=batch_size, num_envs=num_envs, layout=layout,
        forced_per_batch=forced_per_batch,
    )
    for write in range(writes):
        first = write * steps
        index = rb.extend(flatten(collector_batch(num_envs, steps, first_step=first), layout))
        tails = forced_tails(rb, updates)
        forced = torch.cat([tail["index"] for tail in tails]).tolist()
        new = set(index.tolist())
        assert new <= set(forced)  # every new transition is forced at least once
        assert set(forced) <= new  # and nothing else is
        # the forced slots hold this write's data (the storage wraps around when it is small)
        step = torch.cat([tail["step"] for tail in tails])
        assert torch.all((step >= first) & (step < first + steps))
        # only the newest of each env, which fills the places once the queue is dry, repeats
        repeated = {i for i, count in Counter(forced).items() if count > 1}
        assert repeated <= set(rb.sampler.newest_index.tolist())
        assert rb.sampler.queued_index.numel() == 0


def test_a_write_replaces_what_is_left_of_the_queue():
    # before learning starts nothing samples; a backlog of those writes would make every later
    # forced transition lag behind the newest data
    rb = make_replay_buffer(capacity=20, batch_size=3, forced_per_batch=1)
    rb.extend(collector_batch(1, 4).reshape(-1))  # 0-3
    forced = [int(tail["index"]) for tail in forced_tails(rb, 2)]
    rb.extend(collector_batch(1, 4, first_step=4).reshape(-1))  # 4-7
    assert rb.sampler.queued_index.tolist() == [4, 5, 6, 7]
    forced += [int(tail["index"]) for tail in forced_tails(rb, 5)]
    assert forced == [0, 1, 4, 5, 6, 7, 7]


@pytest.mark.parametrize(
    ("layout", "queue"),
    [
        # write 2: env 0 -> 8, 9, 0, 1, env 1 -> 2-5, queued time first
        ("env_major", [8, 2, 9, 3, 0, 4, 1, 5]),
        # write 2: step t of env e -> 8 + 2t + e, wrapping at 10
        ("time_major", [8, 9, 0, 1, 2, 3, 4, 5]),
    ],
)
def test_a_write_that_wraps_the_storage_queues_its_own_slots(layout, queue):
    rb = make_replay_buffer(
        capacity=10, batch_size=4, num_envs=2, layout=layout, forced_per_batch=2
    )
    rb.extend(flatten(collector_batch(2, 4), layout))
    rb.extend(flatten(collector_batch(2, 4, first_step=4), layout))  # wraps: 0-5 overwritten
    assert rb.sampler.queued_index.tolist() == queue
    tails = forced_tails(rb, 4)
    assert torch.cat([tail["index"] for tail in tails]).tolist() == queue
    # each slot is forced once, with the data of write 2, in time order
    assert torch.cat([tail["step"] for tail in tails]).tolist() == [4, 4, 5, 5, 6, 6, 7, 7]


def test_single_adds_count_as_steps_of_the_envs_in_turn():
    rb = make_replay_buffer(capacity=20, batch_size=4, num_envs=2)
    for i in range(5):
        rb.add(TensorDict({"observation": torch.full((OBS,), float(i))}, []))
    assert rb.sampler.newest_index.tolist() == [3, 4]
    assert rb.sampler.queued_index.tolist() == [4]  # each add is a write: it replaces the queue
    forced = [tail["index"].tolist() for tail in forced_tails(rb, 4)]
    # the queued one fills the first place, the newest of the first env the second
    assert forced == [[4, 3], [3, 4], [3, 4], [3, 4]]


def test_no_index_is_forced_before_the_first_write_the_sampler_sees():
    storage = LazyTensorStorage(10)
    storage.set(torch.arange(4), TensorDict({"observation": torch.zeros(4, OBS)}, [4]))
    sampler = PrioritizedCombinedSampler(10, alpha=1.0, beta=1.0, num_envs=2)
    sampler.update_priority(torch.arange(4), torch.ones(4))
    index, info = sampler.sample(storage, 6)
    assert index.shape == (6,) and info["priority_weight"].shape == (6,)
    assert sampler.newest_index.tolist() == [-1, -1]
    assert sampler.queued_index.numel() == 0


def test_a_batch_of_forced_per_batch_holds_only_forced_transitions():
    rb = make_replay_buffer(capacity=10, batch_size=2, num_envs=2)
    rb.extend(collector_batch(2, 3).reshape(-1))  # env 0 is 0-2, env 1 is 3-5
    assert [rb.sample()["index"].tolist() for _ in range(4)] == [[0, 3], [1, 4], [2, 5], [2, 5]]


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
    # forced_per_batch=1: the write's 5 transitions in turn, then the newest in every batch
    assert [int(tail["index"]) for tail in forced_tails(rb, 5)] == [0, 1, 2, 3, 4]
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
    rb = make_replay_buffer(
        capacity=32, batch_size=32, alpha=alpha, beta=beta, eps=eps, forced_per_batch=5
    )
    rb.extend(collector_batch(1, 5).reshape(-1))
    rb.update_priority(torch.arange(5), torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0]))

    def expected(index):
        # (N P(i))^-beta / max_j (N P(j))^-beta = ((p_i + eps)^alpha / (p_min + eps)^alpha)^-beta
        return ((((index + 1 + eps) ** alpha) / (1 + eps) ** alpha) ** -beta).float()

    batch = rb.sample()
    index, weight = batch["index"], batch["priority_weight"]
    assert index[-5:].tolist() == [0, 1, 2, 3, 4]  # the whole write, forced
    torch.testing.assert_close(weight, expected(index))
    # each forced item gets the weight a proportional draw of it gets: p_i^-0.5 here
    torch.testing.assert_close(weight[-5:], torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0]) ** -0.5)
    for i in range(5):
        assert torch.all(weight[:-5][index[:-5] == i] == weight[-5 + i])
    assert weight[:-5][index[:-5] == 4].numel() > 0  # the highest priority was drawn too

    # the queue is dry: the newest (index 4, priority 5) fills every forced place
    batch = rb.sample()
    assert batch["index"][-5:].tolist() == [4] * 5
    torch.testing.assert_close(batch["priority_weight"], expected(batch["index"]))
    assert batch["priority_weight"][-5:].tolist() == pytest.approx([5**-0.5] * 5, rel=1e-5)

    # a new write enters with the max priority seen (5), hence the smallest weight, not 1.0
    rb.extend(collector_batch(1, 2).reshape(-1))  # 5, 6
    batch = rb.sample()
    assert batch["index"][-5:].tolist() == [5, 6, 6, 6, 6]
    assert batch["priority_weight"][-5:].tolist() == pytest.approx([5**-0.5] * 5, rel=1e-5)


def test_with_alpha_zero_every_weight_is_one():
    rb = make_replay_buffer(capacity=32, batch_size=8, alpha=0.0, beta=0.7, forced_per_batch=3)
    rb.extend(collector_batch(1, 6).reshape(-1))
    rb.update_priority(torch.arange(6), torch.tensor([0.1, 1.0, 10.0, 100.0, 0.5, 3.0]))
    batch = rb.sample()
    assert batch["index"][-3:].tolist() == [0, 1, 2]
    assert torch.all(batch["priority_weight"] == 1)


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
    newest = rb.sampler.newest_index.tolist()
    queue = rb.sampler.queued_index.tolist()
    assert len(queue) == 10  # the last write of 12, 2 forced by the sample after it
    assert other.sampler.queued_index.tolist() == queue
    for k in range(7):  # 5 batches force the rest of the queue, then 2 the newest
        torch.manual_seed(k)
        expected = rb.sample()
        torch.manual_seed(k)
        got = other.sample()
        assert torch.equal(got["index"], expected["index"])
        assert torch.equal(got["priority_weight"], expected["priority_weight"])
        assert torch.equal(got["observation"], expected["observation"])
        assert got["index"][-2:].tolist() == (queue[2 * k : 2 * k + 2] if k < 5 else newest)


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


def saved_buffer(run: Path) -> Path:
    rb = make_replay_buffer(capacity=40, batch_size=8, num_envs=2)
    fill_and_train(rb, 2)
    save_buffer(rb, run / "replay_buffer_20")
    return run / "replay_buffer_20"


def test_a_saved_buffer_is_data_only_and_loads_back_the_same(tmp_path):
    rb = make_replay_buffer(capacity=40, batch_size=8, num_envs=2)
    fill_and_train(rb, 2)
    save_buffer(rb, tmp_path / "run" / "rb")
    files = {p.suffix for p in (tmp_path / "run" / "rb").rglob("*") if p.is_file()}
    assert files == {".json", ".memmap"}  # TorchRL's prefetch.pkl is not kept
    fresh = make_replay_buffer(capacity=40, batch_size=8, num_envs=2)
    load_buffer(fresh, tmp_path / "run" / "rb", inside=tmp_path / "run")
    assert_same_next_samples(rb, fresh)


def plant_pickle(directory: Path, name: str, marker: Path) -> Path:
    path = directory / name
    path.write_bytes(pickle.dumps(Payload(marker)))
    return path


@pytest.mark.parametrize("where", ["prefetch.pkl", "storage/other.pickle", "transform.t",
                                   "sampler/extra.pt"])
def test_a_planted_pickle_is_refused_by_name_and_never_run(tmp_path, where):
    directory = saved_buffer(tmp_path)
    planted = plant_pickle(directory, where, tmp_path / "ran")
    with pytest.raises(UnsafeDataError, match=f"{planted}: not a data file"):
        load_buffer(make_replay_buffer(capacity=40, batch_size=8, num_envs=2), directory,
                    inside=tmp_path)
    assert not (tmp_path / "ran").exists()


def test_a_memmap_naming_a_class_to_import_is_refused(tmp_path):
    directory = saved_buffer(tmp_path)
    meta = directory / "storage" / "meta.json"
    content = json.loads(meta.read_text())
    meta.write_text(json.dumps({**content, "_tensorclass_type": "os.system"}))
    with pytest.raises(UnsafeDataError, match=f"{meta} names the class"):
        check_data_dir(directory, tmp_path)


def test_a_buffer_directory_outside_the_run_or_a_link_is_refused(tmp_path):
    elsewhere = saved_buffer(tmp_path / "elsewhere")
    run = tmp_path / "run"
    run.mkdir()
    for outside in (elsewhere, run / ".." / "elsewhere" / "replay_buffer_20", run):
        with pytest.raises(UnsafeDataError, match="is not a directory inside"):
            check_data_dir(outside, run)
    (run / "linked").symlink_to(elsewhere)
    with pytest.raises(UnsafeDataError, match="linked is not a directory inside"):
        check_data_dir(run / "linked", run)
    inner = saved_buffer(run)
    (inner / "writer" / "metadata.json").unlink()
    (inner / "writer" / "metadata.json").symlink_to(elsewhere / "writer" / "metadata.json")
    with pytest.raises(UnsafeDataError, match="metadata.json is a link"):
        check_data_dir(inner, run)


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


def test_empty_forgets_the_newest_indices_and_the_queue():
    rb = make_replay_buffer(capacity=40, batch_size=8, num_envs=2)
    rb.extend(collector_batch(2, 4).reshape(-1))
    rb.empty()
    assert rb.sampler.newest_index.tolist() == [-1, -1]
    assert rb.sampler.queued_index.numel() == 0
    # what comes after is forced on its own; the emptied write is gone
    rb.extend(collector_batch(2, 2, first_step=10).reshape(-1))  # env 0 is 0-1, env 1 is 2-3
    assert [tail["index"].tolist() for tail in forced_tails(rb, 3)] == [[0, 2], [1, 3], [1, 3]]


def test_buffer_is_set_up_for_cer():
    rb = make_replay_buffer(capacity=40, batch_size=8, num_envs=2, alpha=0.5, beta=0.3)
    assert isinstance(rb.sampler, PrioritizedCombinedSampler)
    assert rb.priority_key == "td_error"
    assert not rb._prefetch  # a prefetched batch would predate the newest write
    assert (rb.sampler.alpha, rb.sampler.beta, rb.sampler.num_envs) == (0.5, 0.3, 2)
    assert rb.sampler.forced_per_batch == 2  # num_envs by default
    rb = make_replay_buffer(capacity=40, batch_size=8, num_envs=2, forced_per_batch=5)
    assert rb.sampler.forced_per_batch == 5
    assert "forced_per_batch=5" in repr(rb.sampler)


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
        (
            {"capacity": 10, "batch_size": 4, "num_envs": 5},
            r"5 forced new transitions \(forced_per_batch, default num_envs\) must not exceed "
            r"batch_size \(4\)",
        ),
        (
            {"capacity": 10, "batch_size": 4, "forced_per_batch": 5},
            r"5 forced new transitions \(forced_per_batch, default num_envs\) must not exceed "
            r"batch_size \(4\)",
        ),
        (
            {"capacity": 10, "batch_size": 4, "forced_per_batch": 0},
            "forced_per_batch must be an int >= 1, got 0",
        ),
        (
            {"capacity": 10, "batch_size": 4, "forced_per_batch": True},
            "forced_per_batch must be an int >= 1, got True",
        ),
        (
            {"capacity": 10, "batch_size": 4, "forced_per_batch": 2.0},
            "forced_per_batch must be an int >= 1, got 2.0",
        ),
        ({"capacity": 10, "batch_size": 4, "storage": "list"}, "storage must be one of"),
        ({"capacity": 10, "batch_size": 4, "layout": "random"}, "layout must be one of"),
        ({"capacity": 10, "batch_size": 4, "scratch_dir": "x"}, "scratch_dir is only used"),
    ],
)
def test_bad_arguments_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_replay_buffer(**kwargs)


@pytest.mark.parametrize("forced_per_batch", [0, -1, True, False, 1.5])
def test_sampler_rejects_a_bad_forced_per_batch(forced_per_batch):
    with pytest.raises(ValueError, match="forced_per_batch must be an int >= 1, got"):
        PrioritizedCombinedSampler(10, 0.6, 0.4, num_envs=2, forced_per_batch=forced_per_batch)


def test_batch_smaller_than_the_forced_transitions_raises_and_keeps_the_queue():
    storage = LazyTensorStorage(10)
    sampler = PrioritizedCombinedSampler(10, alpha=0.6, beta=0.4, num_envs=1, forced_per_batch=3)
    rb = TensorDictReplayBuffer(storage=storage, sampler=sampler, batch_size=2)
    rb.extend(collector_batch(1, 6).reshape(-1))
    message = r"batch_size \(2\) is smaller than the 3 new transitions \(forced_per_batch\)"
    with pytest.raises(ValueError, match=message):
        rb.sample()
    assert sampler.queued_index.tolist() == [0, 1, 2, 3, 4, 5]  # nothing consumed
    index, _ = sampler.sample(storage, 3)
    assert index.tolist() == [0, 1, 2]


def test_memmap_storage_works(tmp_path):
    rb = make_replay_buffer(
        capacity=20, batch_size=4, num_envs=2, storage="lazy_memmap", scratch_dir=tmp_path / "mm"
    )
    rb.extend(collector_batch(2, 3).reshape(-1))
    forced = [tail["step"].tolist() for tail in forced_tails(rb, 4)]
    assert forced == [[0, 0], [1, 1], [2, 2], [2, 2]]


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
    assert batch["env"][-2:].tolist() == [0, 1]
    assert batch["step"][-2:].tolist() == [0, 0]  # the first step of the new collector batch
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
