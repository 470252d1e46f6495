"""Several DDPG agents learning side by side from one stream of experience (beyond the paper).

Whether a DDPG run finds the pour depends on its seed more than on any schedule measured
(docs/results.md, "A population of agents"): which seeds pour moves with the noise schedule
and the updates per frame, the total does not. A :class:`Population` trains ``size``
actor-critic pairs in one run, within the run's frame budget:

- the members take turns collecting: member ``b % size`` acts in collector batch ``b`` (with
  the run's one exploration noise), so each member's rollouts are ``1 / size`` of the frames;
- every member learns from the whole shared replay buffer, with its own critic, target
  networks and optimisers; each member's updates force the batch's new transitions
  (combined replay for every member), and all of them write the buffer's priorities;
- each evaluation scores every member, and the kept actor is the best of any member by its
  evaluation score (the agent's own reward; the beads are not looked at).

A member that finds the pour fills the buffer with it, which the others learn from off-policy;
a member that settles on a spill does not hold the run there. ``size=1`` is the plain DDPG run:
the collecting policy is member 0's own actor, and nothing is copied.

Examples:
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> from atnet_rl.agents import Learner, make_actor, make_critic, make_exploration_policy
    >>> spec = Bounded(-1.0, 1.0, shape=(2,))
    >>> actors = [make_actor(3, spec, (8,)) for _ in range(2)]
    >>> learners = [Learner(a, make_critic(3, 2, (8,)), spec) for a in actors]
    >>> population = Population.around(actors, learners, make_exploration_policy(actors[0], spec))
    >>> population.collect_with(1)
    >>> all(torch.equal(p, q) for p, q in zip(population.policy[0].parameters(),
    ...                                       actors[1].parameters()))
    True
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

from tensordict.nn import TensorDictSequential
from torchrl.data import TensorDictReplayBuffer

from atnet_rl.agents.ddpg import Learner


@dataclass
class Population:
    """The members' actors and learners, and the policy the collector runs.

    Args:
        actors: each member's actor (the one its learner trains).
        learners: each member's learner, in the same order.
        policy: the collecting policy, ``TensorDictSequential(actor, noise)``: member 0's own
            actor when there is one member, a copy that :meth:`collect_with` loads otherwise.

        frames_per_batch: the frames of one collector batch, by which :meth:`ready` anneals the
            exploration noise after each batch.

    ``collecting`` is the member whose weights the collecting policy holds (0 at first), and
    ``batch`` the collector batch the policy is ready for.
    """

    actors: list[TensorDictSequential]
    learners: list[Learner]
    policy: TensorDictSequential
    frames_per_batch: int = 1
    collecting: int = field(default=0, init=False)
    batch: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if not self.actors or len(self.actors) != len(self.learners):
            raise ValueError(f"a population needs one learner per actor and at least one, got "
                             f"{len(self.actors)} actors and {len(self.learners)} learners")
        if self.size == 1 and self.policy[0] is not self.actors[0]:
            raise ValueError("a population of one collects with its own actor: policy[0] must "
                             "be actors[0]")
        if self.size > 1 and any(self.policy[0] is actor for actor in self.actors):
            raise ValueError("a population of several collects with a copy of an actor: loading "
                             "another member's weights into policy[0] would overwrite a member")

    @classmethod
    def around(cls, actors: list[TensorDictSequential], learners: list[Learner],
               exploration_policy: TensorDictSequential, frames_per_batch: int = 1) -> Population:
        """The population that collects with ``exploration_policy`` (member 0's actor and the
        noise) when it has one member, else with the noise after a copy of member 0's actor."""
        if len(actors) == 1:
            return cls(list(actors), list(learners), exploration_policy, frames_per_batch)
        return cls(list(actors), list(learners),
                   TensorDictSequential(copy.deepcopy(actors[0]), exploration_policy[-1]),
                   frames_per_batch)

    @property
    def size(self) -> int:
        return len(self.learners)

    def member_of_batch(self, batch: int) -> int:
        """The member that acts in collector batch ``batch`` (counted from 0)."""
        return batch % self.size

    def label_of_batch(self, batch: int) -> int | None:
        """The member that acts in collector batch ``batch`` as the run's records name it: None
        for a population of one (a plain run's rows name no member)."""
        return self.member_of_batch(batch) if self.size > 1 else None

    def collect_with(self, member: int) -> None:
        """Puts ``member``'s actor weights into the collecting policy."""
        if not 0 <= member < self.size:
            raise IndexError(f"member {member} of a population of {self.size}")
        collecting = self.policy[0]
        if collecting is not self.actors[member]:
            collecting.load_state_dict(self.actors[member].state_dict())
        self.collecting = member

    def start_at(self, batch: int) -> None:
        """Readies the policy for collector batch ``batch`` without annealing: the batch a run
        starts (or resumes) with."""
        self.collect_with(self.member_of_batch(batch))
        self.batch = batch

    def ready(self, batch: int) -> None:
        """Readies the policy for collector batch ``batch``, a later one than it is ready for:
        the noise annealed by each batch since, then the actor of the member whose turn it is,
        with its weights as they are now. Called again for the same batch it does nothing, so
        that a collector that asks for a batch early (``PipelinedCollector``) and the loop that
        readies it after learning agree."""
        if batch == self.batch:
            return
        for _ in range(batch - self.batch):
            self.policy[-1].step(self.frames_per_batch)
        self.start_at(batch)

    def update(self, buffer: TensorDictReplayBuffer, count: int) -> dict[str, float]:
        """``count`` updates of every member on ``buffer``, each forcing the new transitions of
        the buffer's last write; member 0's metrics as :meth:`Learner.update` names them, the
        others' prefixed ``member<k>_``."""
        queue = buffer.sampler.queued_index
        metrics: dict[str, float] = {}
        for k, learner in enumerate(self.learners):
            if k:
                buffer.sampler.requeue(queue)
            numbers = learner.update(buffer, count)
            metrics.update(numbers if k == 0 else
                           {f"member{k}_{key}": value for key, value in numbers.items()})
        return metrics

    def learner_parts(self) -> dict[str, Learner]:
        """The learners under their checkpoint names: ``learner`` (member 0, the name a plain
        run's checkpoint uses), ``learner_1``, ..."""
        return {"learner": self.learners[0],
                **{f"learner_{k}": learner for k, learner in enumerate(self.learners[1:], 1)}}
