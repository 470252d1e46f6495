"""The tensordict entries of the agent's env, its state and its replay buffer, named once.

The env (:mod:`~atnet_rl.agents.imitation_env`) writes them, the reward sources
(:mod:`~atnet_rl.agents.reward_sources`) compare them, the actor and critic
(:mod:`~atnet_rl.agents.actor_critic`) read :data:`OBSERVATION_KEY`, and the recipe keeps in the
replay buffer everything but :data:`NOT_FOR_BUFFER`. The transforms' own defaults
(``ATNetEmbedding``'s ``"pixels"`` -> ``"atnet_embedding"``) are the same names.

Examples:
    >>> SOURCE_KEYS["embedding"] == EMBEDDING_KEY
    True
"""

PIXELS_KEY = "pixels"  # the policy camera's frame, uint8 [H, W, 3]
EMBEDDING_KEY = "atnet_embedding"  # its embedding (the paper's state and reward)
JOINT_POS_KEY = "joint_pos"  # the arm's joint angles (rad)
JOINT_VEL_KEY = "joint_vel"  # their velocities
TASK_STATE_KEY = "task_state"  # cup middle, tilt, bead fractions (envs.TASK_STATE_NAMES)
BEADS_KEY = "beads_in_target"  # fraction of the beads in the target cup
TARGET_OFFSET_KEY = "target_offset"  # the source cup's middle from the target cup's centre, m
TIME_KEY = "time_feature"  # t / max_episode_steps (and its Fourier features)
OBSERVATION_KEY = "observation"  # the agent's state, the entries of state_keys concatenated
PAPER_STATE_KEYS = (EMBEDDING_KEY, JOINT_POS_KEY, JOINT_VEL_KEY)  # the paper's state (II-C)
# The entry each reward source compares with the expert's trajectory of it.
SOURCE_KEYS = {"embedding": EMBEDDING_KEY, "joints": JOINT_POS_KEY, "state": TASK_STATE_KEY}
# The embedding of reward-ensemble member k is "ensemble_embedding_<k>" (it never leaves the env).
ENSEMBLE_KEY_PREFIX = "ensemble_embedding_"
# Entries the replay buffer does not need: the state is in "observation" (the reward source's
# entry stays out too: rewards are computed once, at collection), and the collector's trajectory
# ids restart with every collector, so a resumed run would store other ones.
NOT_FOR_BUFFER = (BEADS_KEY, TASK_STATE_KEY, TARGET_OFFSET_KEY, TIME_KEY, "collector",
                  *PAPER_STATE_KEYS)
