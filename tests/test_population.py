"""atnet_rl.agents.population: members that take turns collecting and all learn from one buffer,
every member forcing each new transition; the sampler's requeue; the evaluation rows and the
kept actor of a population."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from atnet_rl.agents import (
    BestActor,
    Learner,
    Progress,
    make_actor,
    make_critic,
    make_exploration_policy,
)
from atnet_rl.agents.population import Population
from atnet_rl.replay import make_replay_buffer

SPEC = Bounded(-1.0, 1.0, shape=(2,))


def transitions(n: int) -> TensorDict:
    return TensorDict({
        "observation": torch.randn(n, 3), "action": torch.rand(n, 2) * 2 - 1,
        "next": {"observation": torch.randn(n, 3), "reward": torch.randn(n, 1),
                 "done": torch.zeros(n, 1, dtype=torch.bool),
                 "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])


def population(size: int) -> Population:
    actors = [make_actor(3, SPEC, hidden_sizes=(8,)) for _ in range(size)]
    learners = [Learner(a, make_critic(3, 2, hidden_sizes=(8,)), SPEC) for a in actors]
    return Population.around(actors, learners, make_exploration_policy(actors[0], SPEC))


def same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    return all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))


def test_a_population_of_one_collects_with_its_own_actor_and_copies_nothing():
    torch.manual_seed(0)
    one = population(1)
    assert one.policy[0] is one.actors[0]
    assert [one.member_of_batch(b) for b in range(3)] == [0, 0, 0]
    assert list(one.learner_parts()) == ["learner"]
    with pytest.raises(ValueError, match="must be actors\\[0\\]"):
        Population(one.actors, one.learners, make_exploration_policy(
            make_actor(3, SPEC, hidden_sizes=(8,)), SPEC))
    with pytest.raises(ValueError, match="one learner per actor"):
        Population(one.actors, one.learners * 2, one.policy)
    two = population(2)
    with pytest.raises(ValueError, match="would overwrite a member"):
        Population(two.actors, two.learners, make_exploration_policy(two.actors[1], SPEC))


def test_members_take_turns_and_the_collecting_policy_gets_the_members_weights():
    torch.manual_seed(0)
    three = population(3)
    assert [three.member_of_batch(b) for b in range(7)] == [0, 1, 2, 0, 1, 2, 0]
    assert list(three.learner_parts()) == ["learner", "learner_1", "learner_2"]
    collecting = three.policy[0]
    assert all(collecting is not actor for actor in three.actors)
    assert not same_weights(three.actors[1], three.actors[2])
    obs = TensorDict(observation=torch.randn(4, 3), batch_size=[4])
    assert three.collecting == 0
    for member in (2, 1, 0, 2):
        three.collect_with(member)
        assert three.collecting == member
        assert same_weights(collecting, three.actors[member])
        with torch.no_grad():
            assert torch.equal(collecting(obs.clone())["action"],
                               three.actors[member](obs.clone())["action"])
    # the members' own weights are untouched by collecting
    assert not same_weights(three.actors[0], three.actors[2])
    with pytest.raises(IndexError, match="member 3 of a population of 3"):
        three.collect_with(3)
    assert three.collecting == 2 and same_weights(collecting, three.actors[2])


def test_ready_anneals_once_per_batch_loads_the_members_weights_and_repeats_nothing():
    torch.manual_seed(0)
    actors = [make_actor(3, SPEC, hidden_sizes=(8,)) for _ in range(2)]
    learners = [Learner(a, make_critic(3, 2, hidden_sizes=(8,)), SPEC) for a in actors]
    noise = make_exploration_policy(actors[0], SPEC, annealing_frames=100)
    two = Population.around(actors, learners, noise, frames_per_batch=10)
    scale = two.policy[-1].eps.clone()  # the OU noise's annealed factor
    two.start_at(3)  # a resumed run: member 1's turn, no annealing
    assert (two.batch, two.collecting) == (3, 1) and torch.equal(two.policy[-1].eps, scale)
    with torch.no_grad():
        for param in actors[0].parameters():
            param.add_(1.0)  # learned since
    two.ready(4)
    annealed = two.policy[-1].eps.clone()
    assert annealed < scale and two.collecting == 0
    assert same_weights(two.policy[0], actors[0])
    two.ready(4)  # asked for early by a pipelined collector, then readied again by the loop
    assert torch.equal(two.policy[-1].eps, annealed)


def test_a_batchs_finished_episodes_are_kept_with_the_member_whose_turn_it_was():
    steps = 4  # two episodes of two steps; the second ends the batch
    done = torch.tensor([[False], [True], [False], [True]])
    batch = TensorDict({"next": {
        "done": done, "episode_reward": torch.tensor([[-1.0], [-3.0], [-0.5], [-2.5]]),
        "beads_in_target": torch.tensor([0.0, 0.25, 0.0, 0.75])}}, [steps])
    progress = Progress()
    assert progress.add_batch(batch) == [
        {"episode": 1, "episode_reward": -3.0, "episode_beads_in_target": 0.25},
        {"episode": 2, "episode_reward": -2.5, "episode_beads_in_target": 0.75}]
    rows = progress.add_batch(batch, member=1)
    assert [row["episode"] for row in rows] == [3, 4]
    assert [row["episode_member"] for row in rows] == [1, 1]
    assert progress.frames == 2 * steps
    assert progress.episodes == [
        {"frames": 4, "reward": -3.0, "beads_in_target": 0.25},
        {"frames": 4, "reward": -2.5, "beads_in_target": 0.75},
        {"frames": 8, "reward": -3.0, "beads_in_target": 0.25, "member": 1},
        {"frames": 8, "reward": -2.5, "beads_in_target": 0.75, "member": 1}]


def test_every_member_forces_each_new_transition_of_the_write():
    """Over one collector batch's updates, each member's batches hold every new transition in
    their forced places, and nothing else there; both members learn."""
    torch.manual_seed(0)
    two = population(2)
    new, updates = 12, 4  # 3 forced per update: ceil(12 / 4)
    buffer = make_replay_buffer(100, 8, forced_per_batch=3)
    buffer.extend(transitions(30))
    buffer.extend(transitions(new))  # storage indices 30..41
    drawn: list[torch.Tensor] = []
    sample = buffer.sample

    def recorded_sample():
        batch = sample()
        drawn.append(batch["index"][-3:].clone())
        return batch

    buffer.sample = recorded_sample
    before = [flat(learner.loss.value_network_params) for learner in two.learners]
    metrics = two.update(buffer, updates)
    assert len(drawn) == 2 * updates
    for member in range(2):
        forced = torch.cat(drawn[member * updates:(member + 1) * updates])
        assert sorted(forced.tolist()) == list(range(30, 30 + new)), member
    assert [learner.updates for learner in two.learners] == [updates, updates]
    assert metrics["updates"] == updates and metrics["member1_updates"] == updates
    assert set(metrics) == {"loss_value", "loss_actor", "updates", "lr_factor",
                            "member1_loss_value", "member1_loss_actor", "member1_updates",
                            "member1_lr_factor"}
    for learner, start in zip(two.learners, before, strict=True):
        assert not torch.equal(flat(learner.loss.value_network_params), start)


def flat(params) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in params.flatten_keys().values()])


def test_requeue_restores_the_forced_order_and_rejects_indices_outside_the_storage():
    buffer = make_replay_buffer(10, 4, num_envs=2, forced_per_batch=2)
    buffer.extend(transitions(6))  # env 0: 0-2, env 1: 3-5
    queue = buffer.sampler.queued_index
    assert queue.tolist() == [0, 3, 1, 4, 2, 5]
    first = [buffer.sample()["index"][-2:].tolist() for _ in range(3)]
    assert buffer.sampler.queued_index.numel() == 0
    buffer.sampler.requeue(queue)
    assert [buffer.sample()["index"][-2:].tolist() for _ in range(3)] == first
    with pytest.raises(ValueError, match="outside the storage's 10 slots"):
        buffer.sampler.requeue(torch.tensor([3, 10]))


def summary(mean_return: float, success: float) -> dict[str, float]:
    return {"mean_return": mean_return, "mean_beads_in_target": success,
            "success_rate": success, "mean_joint_distance": 1.0}


def test_a_population_evaluation_row_names_the_member_and_holds_every_members_numbers():
    progress = Progress(frames=800)
    members = [summary(-50.0, 0.0), summary(-40.0, 0.9)]
    metrics = progress.add_evaluation(members, 1)
    row = progress.evaluations[-1]
    assert row["member"] == 1 and row["mean_return"] == -40.0 and row["frames"] == 800
    assert row["member0_mean_return"] == -50.0 and row["member1_success_rate"] == 0.9
    assert metrics["eval_member"] == 1
    progress.add_evaluation(members[:1])
    assert "member" not in progress.evaluations[-1]  # a plain run's row is unchanged
    assert progress.evaluations[-1]["mean_return"] == -50.0


def test_with_a_tolerance_the_newest_actor_within_it_of_the_best_is_kept():
    best = BestActor(tolerance=0.01)
    offers = [(-50.0, 100, True),   # the first
              (-50.4, 200, True),   # within 0.5 of the best (-50): newer, kept
              (-51.0, 300, False),  # 1.0 below it
              (-49.0, 400, True),   # a new best
              (-49.5, 500, False),  # below -49 - 0.49
              (-49.49, 600, True)]  # at the edge
    for score, frames, kept in offers:
        weights = {"w": torch.full((1,), float(frames))}
        assert best.offer(weights, score, frames) is kept, (score, frames)
    assert (best.score, best.top, best.frames) == (-49.49, -49.0, 600)
    assert best.weights["w"].item() == 600.0
    restored = BestActor(tolerance=0.01)
    restored.load_state_dict(best.state_dict())
    assert (restored.score, restored.top) == (-49.49, -49.0)
    assert not restored.offer({"w": torch.zeros(1)}, -49.5, 700)  # the best is remembered
    older = {k: v for k, v in best.state_dict().items() if k != "top"}
    restored.load_state_dict(older)  # a checkpoint from before the tolerance: its kept = best
    assert restored.top == -49.49


@pytest.mark.parametrize("tolerance", [-0.1, 1.0])
def test_a_tolerance_outside_0_1_is_refused(tolerance):
    with pytest.raises(ValueError, match="tolerance must be in"):
        BestActor(tolerance=tolerance)


def test_the_best_actor_remembers_its_member_and_older_checkpoints_load_as_member_0():
    actor = make_actor(3, SPEC, hidden_sizes=(4,))
    best = BestActor()
    assert best.offer(actor.state_dict(), -5.0, 100, member=1)
    assert not best.offer(actor.state_dict(), -6.0, 200, member=0) and best.member == 1
    state = best.state_dict()
    restored = BestActor()
    restored.load_state_dict(state)
    assert (restored.member, restored.frames, restored.score) == (1, 100, -5.0)
    older = {k: v for k, v in state.items() if k != "member"}
    restored.load_state_dict(older)
    assert restored.member == 0
