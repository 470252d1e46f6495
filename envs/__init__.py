"""The pybullet pour world: ``PourEnv``, its cameras, a scripted expert and the demo recorder.

``import envs`` registers ``atnet/Pour-v0`` with gymnasium (keyword arguments of
``gymnasium.make`` go to ``PourEnv``).
"""

import gymnasium

from envs.cameras import FIRST_PERSON, SEEN_CAMERAS, UNSEEN_CAMERAS, CameraSpec, camera_spec
from envs.expert import FAILURE_KINDS, ScriptedExpert
from envs.labels import LABEL_NAMES
from envs.pour_env import MAX_JOINT_VELOCITY, PourEnv

__all__ = [
    "FIRST_PERSON",
    "LABEL_NAMES",
    "MAX_JOINT_VELOCITY",
    "SEEN_CAMERAS",
    "UNSEEN_CAMERAS",
    "CameraSpec",
    "FAILURE_KINDS",
    "ScriptedExpert",
    "PourEnv",
    "camera_spec",
]

if "atnet/Pour-v0" not in gymnasium.registry:
    # Truncation is PourEnv's own (max_episode_steps), so no TimeLimit wrapper is added here.
    gymnasium.register(id="atnet/Pour-v0", entry_point="envs.pour_env:PourEnv")
