"""The pybullet pour world: ``PourEnv``, its cameras, a scripted expert and the demo recorder.

``import envs`` registers ``atnet/Pour-v0`` with gymnasium (keyword arguments of
``gymnasium.make`` go to ``PourEnv``).
"""

import gymnasium

import envs.bullet  # noqa: F401  (first: imports pybullet without its banner)
from envs.cameras import (
    CAMERAS,
    FIRST_PERSON,
    SEEN_CAMERAS,
    UNSEEN_CAMERAS,
    CameraSpec,
    camera_spec,
)
from envs.dataset import DATASET_PRESETS, make_dataset, record_dataset_if_missing
from envs.expert import FAILURE_KINDS, ScriptedExpert
from envs.labels import LABEL_NAMES
from envs.pour_env import (
    MAX_JOINT_VELOCITY,
    TASK_STATE_NAMES,
    TASK_STATE_SCALE,
    TASK_STATE_VERSION,
    PourEnv,
)
from envs.recording import record_demo

__all__ = [
    "FIRST_PERSON",
    "LABEL_NAMES",
    "MAX_JOINT_VELOCITY",
    "TASK_STATE_NAMES",
    "TASK_STATE_SCALE",
    "TASK_STATE_VERSION",
    "CAMERAS",
    "SEEN_CAMERAS",
    "UNSEEN_CAMERAS",
    "CameraSpec",
    "DATASET_PRESETS",
    "FAILURE_KINDS",
    "ScriptedExpert",
    "PourEnv",
    "camera_spec",
    "make_dataset",
    "record_dataset_if_missing",
    "record_demo",
]

if "atnet/Pour-v0" not in gymnasium.registry:
    # Truncation is PourEnv's own (max_episode_steps), so no TimeLimit wrapper is added here.
    gymnasium.register(id="atnet/Pour-v0", entry_point="envs.pour_env:PourEnv")
