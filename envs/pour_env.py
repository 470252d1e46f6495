"""PourEnv: an xArm6 pours beads from a cup on its flange into a cup on a table (pybullet).

Control: ``control_hz`` (default 20 Hz) actions; each is held for ``physics_hz / control_hz``
physics steps of ``1 / physics_hz`` s (default 120 Hz, 10 solver iterations). Chosen by a sweep
during development: at 120 Hz / 10 iterations a scripted pour lands every bead in the target (beads
carry continuous collision detection) and the 6 substeps of a control step cost ~4-6 ms of CPU;
240 Hz costs twice as much, 60 Hz lost beads.

Action: float32 [6] in [-1, 1], one per arm joint (joint1..joint6); joint ``j`` is driven at
``action[j] * MAX_JOINT_VELOCITY[j]`` rad/s by pybullet's velocity motor with the joint's effort
limit from the URDF. Values outside [-1, 1] are clipped; NaN or infinite values raise ValueError.

Observation (dict):
    ``joint_pos`` float32 [6] (rad; the space is the URDF limits widened by 0.2 rad, as pybullet's
    limits are soft), ``joint_vel`` float32 [6] (rad/s; pybullet clamps it to +-100),
    ``pixels`` uint8 [image_size, image_size, 3] from ``policy_camera``.

Reward: the increase of ``beads_in_target`` over the step (so an episode's return is the final
fraction). The paper's imitation reward is not the env's business: ``ExpertAlignmentReward``
computes it from the pixels.

info (every step and at reset): ``beads_in_target`` (fraction in [0, 1]), ``labels`` (dict of ints,
see ``envs.labels``), ``target_toppled`` and ``source_cup_lost`` (bools), ``step`` (int), and
``task_state``: float32 [7], the task in a few numbers (``TASK_STATE_NAMES``): the source cup's
middle (x and y from the target cup's centre, z; world axes, m), its signed tilt towards the
target (rad), and the fractions of beads in the source cup, in the target cup and spilled
(neither). x and y are taken from the target so that one pour has one task state in every scene
(``TASK_STATE_VERSION`` 2; version 1 had world x, y). ``TASK_STATE_SCALE`` is a typical size of
each part (5 cm, 20 degrees, a quarter of the beads), so that ``(a - b) / TASK_STATE_SCALE``
weighs them alike; the ``state`` reward of the agents uses it.

Episodes end with ``terminated`` when the target cup tilts past 45 degrees (knocked over) or the
source cup leaves ``WORKSPACE_BOUNDS`` (the cup is rigidly part of the arm, so "lost" means driven
out of the work area; pass ``terminate_on_failure=False`` to keep going, as the demo recorder does),
and with ``truncated`` after ``max_episode_steps`` steps.

reset(seed) draws, from the env's generator: the robot base offset (x, y each uniform in
+-``BASE_OFFSET_RANGE``), the target cup's centre (x in ``TARGET_X_RANGE``, y in ``TARGET_Y_RANGE``,
world frame) and the start pose (``HOME_JOINTS`` plus uniform +-``START_JOINT_JITTER`` rad per
joint). The world is rebuilt from scratch (``resetSimulation``) so that a seed alone fixes the
first frame and, with the same actions, the whole trajectory. ``reset(seed, options={"layout_seed":
s})`` draws the base offset and the target cup from a generator seeded with ``s`` instead, exactly
as ``reset(seed=s)`` would, and the start pose from the env's generator: the scene of the episode
recorded with seed ``s``, from a different start pose.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pybullet
from gymnasium import spaces
from gymnasium.utils.seeding import np_random
from pybullet_utils.bullet_client import BulletClient

from envs.bullet import connect
from envs.cameras import CAMERAS, CameraRenderer, camera_spec
from envs.labels import PourMeasures, PourState, measure
from envs.scene import ARM_JOINTS, CUP_LINK, SceneIds, build_scene

MAX_JOINT_VELOCITY = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 3.0])
# The start pose: cup upright, its middle at (0.3, 0, 0.3) relative to the base, flange facing +x.
HOME_JOINTS = np.array([0.0, -0.1111, -0.0011, 0.0, -1.4586, 0.0])
BASE_OFFSET_RANGE = 0.03
TARGET_X_RANGE = (0.42, 0.54)
TARGET_Y_RANGE = (-0.04, 0.14)
START_JOINT_JITTER = 0.05
WORKSPACE_BOUNDS = ((-0.1, 0.85), (-0.6, 0.6), (0.0, 0.9))
TOPPLE_COS = float(np.cos(np.radians(45.0)))
SETTLE_SECONDS = 0.25
TASK_STATE_NAMES = (
    "source_dx", "source_dy", "source_z", "source_tilt", "beads_in_source", "beads_in_target",
    "beads_spilled",
)
# 2: x, y of the source cup from the target's centre (1: world x, y); in a recorded demo's meta.json
TASK_STATE_VERSION = 2
TASK_STATE_SCALE = np.array([0.05, 0.05, 0.05, np.radians(20.0), 0.25, 0.25, 0.25])
MAX_SIM_JOINT_VELOCITY = 100.0  # pybullet clamps joint speeds here (its default maxJointVelocity)


def task_state(m: PourMeasures, target_xy: np.ndarray) -> np.ndarray:
    """The ``task_state`` info entry (see the module docstring) of one measurement, the target
    cup's centre at ``target_xy`` (world, m)."""
    spilled = max(1.0 - m.beads_in_source - m.beads_in_target, 0.0)
    return np.array(
        [*(m.source_middle[:2] - target_xy), m.source_middle[2], np.radians(m.signed_tilt_deg),
         m.beads_in_source, m.beads_in_target, spilled],
        dtype=np.float32,
    )


class PourEnv(gymnasium.Env):
    """The pour world as a gymnasium env (see the module docstring for spaces and rules).

    Args:
        image_size: side of the square ``pixels`` observation.
        policy_camera: the camera rendered into ``pixels`` every step (``envs.cameras`` names).
        num_beads: beads in the source cup at reset.
        max_episode_steps: truncation limit.
        render_mode: ``"rgb_array"`` (``render()`` returns the policy camera's current frame at
            ``render_size``) or None.
        gui: open pybullet's GUI window instead of a headless DIRECT server.
        control_hz: actions per simulated second.
        physics_hz: physics steps per simulated second (a multiple of ``control_hz``).
        solver_iterations: pybullet constraint solver iterations per physics step.
        terminate_on_failure: end the episode when the target topples or the cup is lost.
        render_size: image side of ``render()``; defaults to ``image_size``.

    Examples:
        >>> import envs, gymnasium
        >>> env = gymnasium.make("atnet/Pour-v0", image_size=32)
        >>> obs, info = env.reset(seed=0)
        >>> obs["pixels"].shape, sorted(info["labels"])[:2]
        ((32, 32, 3), ['beads_flowing', 'fullness'])
        >>> env.close()
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        image_size: int = 64,
        policy_camera: str = "third_person_0",
        num_beads: int = 30,
        max_episode_steps: int = 100,
        render_mode: str | None = "rgb_array",
        gui: bool = False,
        control_hz: int = 20,
        physics_hz: int = 120,
        solver_iterations: int = 10,
        terminate_on_failure: bool = True,
        render_size: int | None = None,
    ) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if physics_hz % control_hz:
            raise ValueError(
                f"physics_hz ({physics_hz}) must be a multiple of control_hz ({control_hz})"
            )
        if image_size < 8 or num_beads < 1 or max_episode_steps < 1:
            raise ValueError(
                "expected image_size >= 8, num_beads >= 1, max_episode_steps >= 1; got "
                f"{image_size}, {num_beads}, {max_episode_steps}"
            )
        camera_spec(policy_camera)
        self.image_size = image_size
        self.policy_camera = policy_camera
        self.num_beads = num_beads
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.control_hz = control_hz
        self.physics_hz = physics_hz
        self.substeps = physics_hz // control_hz
        self.solver_iterations = solver_iterations
        self.terminate_on_failure = terminate_on_failure
        self.render_size = render_size or image_size
        self.metadata = {**self.metadata, "render_fps": control_hz}

        self._bc = connect(gui)
        self._renderers: dict[int, CameraRenderer] = {}
        self._ids: SceneIds | None = None
        self._forces: list[float] = []
        self._joint_limits = np.zeros((6, 2))
        self.step_count = 0
        self.episode_index = -1
        self.target_xy = np.zeros(2)
        self.robot_base = np.zeros(3)
        self._measures: PourMeasures | None = None
        self._pixels: np.ndarray | None = None

        self.action_space = spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)
        self._build(np.zeros(3), HOME_JOINTS, (0.45, 0.05))
        lows, highs = self._joint_limits[:, 0] - 0.2, self._joint_limits[:, 1] + 0.2
        self.observation_space = spaces.Dict(
            {
                "joint_pos": spaces.Box(lows.astype(np.float32), highs.astype(np.float32)),
                "joint_vel": spaces.Box(
                    -MAX_SIM_JOINT_VELOCITY, MAX_SIM_JOINT_VELOCITY, shape=(6,), dtype=np.float32
                ),
                "pixels": spaces.Box(0, 255, shape=(image_size, image_size, 3), dtype=np.uint8),
            }
        )

    # -- world ---------------------------------------------------------------------------------

    @property
    def client(self) -> BulletClient:
        """The pybullet client (read-only use: the expert's inverse kinematics, tests)."""
        return self._bc

    @property
    def scene(self) -> SceneIds:
        """Body ids of the current world."""
        if self._ids is None:
            raise RuntimeError("the scene is not built; call reset() first")
        return self._ids

    @property
    def camera_names(self) -> list[str]:
        """Every camera that ``render_camera`` accepts."""
        return list(CAMERAS)

    def _build(self, base: np.ndarray, joints: np.ndarray, target_xy) -> None:
        bc = self._bc
        bc.resetSimulation()
        bc.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / self.physics_hz,
            numSolverIterations=self.solver_iterations,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
        )
        bc.setGravity(0.0, 0.0, -9.81)
        self._ids = build_scene(bc, tuple(base), joints, tuple(target_xy), self.num_beads)
        info = [bc.getJointInfo(self._ids.robot, j) for j in ARM_JOINTS]
        self._forces = [float(i[10]) for i in info]
        self._joint_limits = np.array([[i[8], i[9]] for i in info])
        self.robot_base = np.asarray(base, dtype=float)
        self.target_xy = np.asarray(target_xy, dtype=float)

    def _drive(self, velocities: np.ndarray, steps: int) -> None:
        self._bc.setJointMotorControlArray(
            self.scene.robot,
            list(ARM_JOINTS),
            pybullet.VELOCITY_CONTROL,
            targetVelocities=[float(v) for v in velocities],
            forces=self._forces,
        )
        for _ in range(steps):
            self._bc.stepSimulation()

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions, velocities) of the six arm joints, float64."""
        states = self._bc.getJointStates(self.scene.robot, list(ARM_JOINTS))
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def pour_state(self) -> PourState:
        """Cup frames and bead positions/velocities of the current world."""
        bc, ids = self._bc, self.scene
        link = bc.getLinkState(ids.robot, CUP_LINK, computeForwardKinematics=True)
        target_pos, target_orn = bc.getBasePositionAndOrientation(ids.target_cup)
        positions = np.array([bc.getBasePositionAndOrientation(b)[0] for b in ids.beads])
        velocities = np.array([bc.getBaseVelocity(b)[0] for b in ids.beads])
        return PourState(
            source_position=np.array(link[4]),
            source_quaternion=tuple(link[5]),
            target_position=np.array(target_pos),
            target_quaternion=tuple(target_orn),
            bead_positions=positions,
            bead_velocities=velocities,
        )

    # -- rendering -----------------------------------------------------------------------------

    def render_camera(self, name: str, size: int | None = None) -> np.ndarray:
        """uint8 [size, size, 3] image of the current world from camera ``name``.

        Args:
            name: one of ``camera_names``.
            size: image side; defaults to ``image_size``.
        """
        camera_spec(name)
        size = size or self.image_size
        if size not in self._renderers:
            self._renderers[size] = CameraRenderer(self._bc, size, size)
        return self._renderers[size].render(name)

    def render(self) -> np.ndarray | None:
        """The policy camera's current frame at ``render_size`` (gymnasium's rgb_array mode)."""
        if self.render_mode is None:
            return None
        if self.render_size == self.image_size and self._pixels is not None:
            return self._pixels.copy()
        return self.render_camera(self.policy_camera, self.render_size)

    # -- gymnasium API -------------------------------------------------------------------------

    def _observe(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        q, qd = self.joint_state()
        self._pixels = self.render_camera(self.policy_camera)
        state = self.pour_state()
        m = measure(state)
        self._measures = m
        lost = not all(
            lo <= v <= hi for v, (lo, hi) in zip(m.source_middle, WORKSPACE_BOUNDS, strict=True)
        )
        obs = {
            "joint_pos": q.astype(np.float32),
            "joint_vel": qd.astype(np.float32),
            "pixels": self._pixels.copy(),
        }
        info = {
            "beads_in_target": m.beads_in_target,
            "labels": dict(m.labels),
            "target_toppled": m.target_upright_cos < TOPPLE_COS,
            "source_cup_lost": lost,
            "step": self.step_count,
            "task_state": task_state(m, state.target_position[:2]),
        }
        return obs, info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        layout_seed = (options or {}).get("layout_seed")
        # With a layout seed, base and target are the draws that reset(seed=layout_seed) makes.
        layout = self.np_random if layout_seed is None else np_random(int(layout_seed))[0]
        base = np.array([*layout.uniform(-BASE_OFFSET_RANGE, BASE_OFFSET_RANGE, size=2), 0.0])
        target = np.array([layout.uniform(*TARGET_X_RANGE), layout.uniform(*TARGET_Y_RANGE)])
        joints = HOME_JOINTS + self.np_random.uniform(-START_JOINT_JITTER, START_JOINT_JITTER, 6)
        self._build(base, joints, target)
        self._drive(np.zeros(6), int(round(SETTLE_SECONDS * self.physics_hz)))
        self.step_count = 0
        self.episode_index += 1
        return self._observe()

    def step(self, action) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._measures is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (6,):
            raise ValueError(f"action must have shape (6,) (joint velocities), got {a.shape}")
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"action[{i}] is {a[i]}; actions must be finite, got {a.tolist()}")
        before = self._measures.beads_in_target
        self._drive(np.clip(a, -1.0, 1.0) * MAX_JOINT_VELOCITY, self.substeps)
        self.step_count += 1
        obs, info = self._observe()
        reward = info["beads_in_target"] - before
        failed = info["target_toppled"] or info["source_cup_lost"]
        terminated = bool(self.terminate_on_failure and failed)
        truncated = self.step_count >= self.max_episode_steps
        return obs, float(reward), terminated, truncated, info

    def close(self) -> None:
        # BulletClient disconnects in __del__ unless its id is cleared.
        if self._bc._client >= 0:
            self._bc.disconnect()
            self._bc._client = -1
