"""The pieces of an imitation agent on the pour world that the DDPG recipe composes.

- :mod:`~atnet_rl.agents.pour_env`: the pour world wrapped for TorchRL with the embedding state,
  the expert-alignment reward and render/physics timing (:func:`make_pour_env`).
- :mod:`~atnet_rl.agents.actor_critic`: DDPG's actor, critic and exploration noise.
- :mod:`~atnet_rl.agents.expert_video`: reading, checking and recording the expert video.
- :mod:`~atnet_rl.agents.policy_evaluation`: deterministic evaluation, joint-trajectory
  distance, the side-by-side video.
- :mod:`~atnet_rl.agents.training_state`: the agent's atomic checkpoint.
- :mod:`~atnet_rl.agents.throughput`: stage timers, embedding forward timer, peak memory.
"""

from atnet_rl.agents.actor_critic import make_actor, make_critic, make_exploration_policy
from atnet_rl.agents.expert_video import (
    ExpertVideo,
    ExpertVideoError,
    ShortExpertVideoWarning,
    load_expert_video,
    read_video_frames,
    record_expert_demo,
)
from atnet_rl.agents.policy_evaluation import (
    EvaluationResult,
    evaluate_policy,
    joint_trajectory_distance,
    write_side_by_side_video,
)
from atnet_rl.agents.pour_env import (
    EMBEDDING_KEY,
    NOT_FOR_BUFFER,
    TimedPourEnv,
    make_base_env,
    make_pour_env,
)
from atnet_rl.agents.throughput import ForwardTimer, StageTimer, format_seconds, peak_memory_bytes
from atnet_rl.agents.training_state import load_training_state, save_training_state

__all__ = [
    "EMBEDDING_KEY",
    "NOT_FOR_BUFFER",
    "EvaluationResult",
    "ExpertVideo",
    "ExpertVideoError",
    "ForwardTimer",
    "ShortExpertVideoWarning",
    "StageTimer",
    "TimedPourEnv",
    "evaluate_policy",
    "format_seconds",
    "joint_trajectory_distance",
    "load_expert_video",
    "load_training_state",
    "make_actor",
    "make_base_env",
    "make_critic",
    "make_exploration_policy",
    "make_pour_env",
    "peak_memory_bytes",
    "read_video_frames",
    "record_expert_demo",
    "save_training_state",
    "write_side_by_side_video",
]
