"""The pieces of an imitation agent on the pour world that the DDPG recipe composes.

- :mod:`~atnet_rl.agents.keys`: the tensordict entries of the env, the state and the buffer.
- :mod:`~atnet_rl.agents.imitation_env`: the pour world wrapped for TorchRL with the embedding
  state, the time feature and the expert-alignment reward (:func:`make_pour_env`).
- :mod:`~atnet_rl.agents.reward_sources`: what the reward compares (embedding, joints, task
  state) and the expert's trajectory of it.
- :mod:`~atnet_rl.agents.actor_critic`: DDPG's actor, critic and exploration noise.
- :mod:`~atnet_rl.agents.ddpg`: the learner (DDPGLoss, Adam, SoftUpdate), the run's counters
  and the checkpoint.
- :mod:`~atnet_rl.agents.evaluator`: the evaluations during training (in this process or the
  background) and the final one, and the actor the run keeps.
- :mod:`~atnet_rl.agents.population`: several actor-critic pairs that take turns collecting and
  all learn from one replay buffer (``population.size``, beyond the paper).
- :mod:`~atnet_rl.agents.collectors`: the collector of each ``collector.backend`` (one process,
  a second process one batch ahead, several processes, a Ray cluster) and the checks of the
  backend's inputs.
- :mod:`~atnet_rl.agents.expert_video`: reading, checking and recording the expert video.
- :mod:`~atnet_rl.agents.policy_evaluation`: deterministic evaluation, joint-trajectory
  distance, the side-by-side video.
- :mod:`~atnet_rl.agents.background_eval`: the evaluations during training in a second
  process, while the learner goes on (``eval.background``).
- :mod:`~atnet_rl.agents.worker`: the spawned process those two run in.
- :mod:`~atnet_rl.agents.training_state`: the agent's atomic checkpoint file.
- :mod:`~atnet_rl.agents.throughput`: stage timers.
- :mod:`~atnet_rl.agents.embedding_checks`: whether an embedding checkpoint fits the env.

The recipe's own parts (config, factories, stages, report) are :mod:`atnet_rl.ddpg_recipe`.
"""

from atnet_rl.agents.actor_critic import make_actor, make_critic, make_exploration_policy
from atnet_rl.agents.collectors import (
    BACKENDS,
    PipelinedCollector,
    RayCluster,
    check_address_answers,
    check_backend,
    make_collector,
)
from atnet_rl.agents.ddpg import (
    Learner,
    Progress,
    TrainingCheckpoint,
    buffer_rows,
    forced_per_update,
    strip_for_buffer,
)
from atnet_rl.agents.evaluator import BestActor, Evaluator
from atnet_rl.agents.expert_video import (
    ExpertVideo,
    ExpertVideoError,
    ShortExpertVideoWarning,
    load_expert_video,
    read_video_frames,
    record_expert_demo,
)
from atnet_rl.agents.imitation_env import (
    SeededEpisodes,
    make_base_env,
    make_pour_env,
    make_worker_env,
    state_keys,
)
from atnet_rl.agents.keys import EMBEDDING_KEY, NOT_FOR_BUFFER
from atnet_rl.agents.policy_evaluation import (
    EvaluationResult,
    evaluate_policy,
    joint_trajectory_distance,
    write_side_by_side_video,
)
from atnet_rl.agents.population import Population
from atnet_rl.agents.reward_sources import (
    REWARD_SOURCES,
    AlignmentTarget,
    alignment_target,
    check_reward_source,
)
from atnet_rl.agents.throughput import StageTimer, format_seconds
from atnet_rl.agents.training_state import load_training_state, save_training_state

__all__ = [
    "BACKENDS",
    "EMBEDDING_KEY",
    "NOT_FOR_BUFFER",
    "REWARD_SOURCES",
    "AlignmentTarget",
    "BestActor",
    "EvaluationResult",
    "Evaluator",
    "ExpertVideo",
    "ExpertVideoError",
    "Learner",
    "PipelinedCollector",
    "Population",
    "Progress",
    "RayCluster",
    "SeededEpisodes",
    "ShortExpertVideoWarning",
    "StageTimer",
    "TrainingCheckpoint",
    "alignment_target",
    "buffer_rows",
    "check_address_answers",
    "check_backend",
    "check_reward_source",
    "evaluate_policy",
    "forced_per_update",
    "format_seconds",
    "joint_trajectory_distance",
    "load_expert_video",
    "load_training_state",
    "make_actor",
    "make_base_env",
    "make_collector",
    "make_critic",
    "make_exploration_policy",
    "make_pour_env",
    "make_worker_env",
    "read_video_frames",
    "record_expert_demo",
    "save_training_state",
    "state_keys",
    "strip_for_buffer",
    "write_side_by_side_video",
]
