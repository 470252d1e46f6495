"""ScriptedExpert: pours through PourEnv's normal step with joint-velocity actions.

The expert reads the world's true state (target cup position, joint angles) from the env, plans a
few segments when an episode starts and then, each step, turns the next waypoint into joint
velocities: ``(q_desired(t + 1) - q(t)) * control_hz``, normalised by ``MAX_JOINT_VELOCITY`` and
clipped to [-1, 1] -- exactly the action an agent could send. Waypoints of "move" segments are cup
positions (min-jerk interpolated, cup upright, flange axis horizontal and radial from the robot
base) turned into joint angles by pybullet's inverse kinematics, which only reads the simulation
(nothing is teleported). "tilt" segments turn joint 6 alone: the flange axis runs through the cup's
middle, so this tilts the cup in place, its opening towards ``up x radial``.

Expert plan: wait, approach the pour point (the cup's middle ``POUR_OFFSET`` short of the target's
centre along the pour direction, ``POUR_HEIGHT`` above the table), tilt to ~125 degrees, hold, tilt
back upright, hold. Each duration is scaled by a factor drawn per episode from the expert's own
generator (``seed``), as is the tilt angle.

Failure kinds (the paper's failed demonstrations):
    ``"miss"``: the whole pour happens ``MISS_DISTANCE`` beside the target (along the pour axis).
    ``"early"``: the pour starts on the way, ``EARLY_DISTANCE`` short of the pour point (towards the
        robot); the arm then carries the empty cup on to above the target.
    ``"topple"``: the cup sweeps low across the target and knocks it over.
    ``"shallow"``: a normal approach, but the cup tilts only ~25-35 degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.pour_env import HOME_JOINTS, MAX_JOINT_VELOCITY, PourEnv
from envs.scene import CUP_AXIS_OFFSET, FLANGE_LINK, TARGET_CUP, quaternion_from_axes

FAILURE_KINDS = ("miss", "early", "topple", "shallow")
POUR_OFFSET = 0.075
POUR_HEIGHT = 0.2
POUR_TILT = 2.2  # rad, ~126 degrees
SHALLOW_TILT = (0.45, 0.6)  # rad
MISS_DISTANCE = 0.22
EARLY_DISTANCE = 0.16
TOPPLE_HEIGHT = 0.13
UP = np.array([0.0, 0.0, 1.0])
WRAPPING = [0, 3, 5]


@dataclass(frozen=True)
class Segment:
    """One piece of a plan: ``kind`` in {"move", "tilt", "hold"} lasting ``steps`` steps.

    ``move`` goes from ``start`` to ``end`` (cup middles, world); ``tilt`` turns joint 6 from
    ``tilt_from`` to ``tilt_to`` (radians of tilt towards the pour direction).
    """

    kind: str
    steps: int
    start: np.ndarray | None = None
    end: np.ndarray | None = None
    tilt_from: float = 0.0
    tilt_to: float = 0.0


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


class ScriptedExpert:
    """A callable ``obs -> action`` that pours (or fails to, as asked) in a ``PourEnv``.

    Args:
        env: a ``PourEnv`` or a gymnasium wrapper around one.
        failure: None for a good pour, or one of ``FAILURE_KINDS``.
        seed: seeds the per-episode timing jitter.

    Examples:
        >>> import envs, gymnasium
        >>> env = gymnasium.make("atnet/Pour-v0", image_size=16)
        >>> expert = envs.ScriptedExpert(env, seed=0)
        >>> obs, info = env.reset(seed=0)
        >>> action = expert(obs)
        >>> action.shape, action.dtype.name
        ((6,), 'float32')
        >>> env.close()
    """

    def __init__(self, env, failure: str | None = None, seed: int = 0) -> None:
        base = getattr(env, "unwrapped", env)
        if not isinstance(base, PourEnv):
            raise TypeError(f"ScriptedExpert needs a PourEnv, got {type(base).__name__}")
        if failure is not None and failure not in FAILURE_KINDS:
            raise ValueError(f"failure must be None or one of {FAILURE_KINDS}, got {failure!r}")
        self.env = base
        self.failure = failure
        self._rng = np.random.default_rng(seed)
        self._episode = -1
        self._segments: list[Segment] = []
        self._ends: list[int] = []
        self._hold_q = HOME_JOINTS.copy()
        self._move_q = HOME_JOINTS.copy()
        self._tilt = 0.0
        self._segment_index = -1
        self._first_step = 0

    # -- geometry ------------------------------------------------------------------------------

    def _radial(self, point: np.ndarray) -> np.ndarray:
        d = point[:2] - self.env.robot_base[:2]
        d = d / np.linalg.norm(d)
        return np.array([d[0], d[1], 0.0])

    def _pour_point(self, aim: np.ndarray, height: float) -> np.ndarray:
        """Cup middle from which a pour lands on ``aim`` (x, y): POUR_OFFSET back along the pour
        direction, which itself depends on where the cup is (fixed-point iteration)."""
        point = np.array([aim[0], aim[1], height])
        for _ in range(4):
            pour_dir = np.cross(UP, self._radial(point))
            point = np.array([*(aim - POUR_OFFSET * pour_dir[:2]), height])
        return point

    def _ik(self, middle: np.ndarray) -> np.ndarray:
        """Joint angles that put the upright cup's middle at ``middle``."""
        radial = self._radial(middle)
        flange = middle - CUP_AXIS_OFFSET * radial
        q = self.env.client.calculateInverseKinematics(
            self.env.scene.robot,
            FLANGE_LINK,
            flange.tolist(),
            quaternion_from_axes(UP, radial),
            maxNumIterations=100,
            residualThreshold=1e-5,
        )
        return np.asarray(q, dtype=float)

    def _cup_middle(self) -> np.ndarray:
        bc, robot = self.env.client, self.env.scene.robot
        flange_pos, flange_orn = bc.getLinkState(robot, FLANGE_LINK, computeForwardKinematics=True)[
            4:6
        ]
        z_axis = np.array(bc.getMatrixFromQuaternion(flange_orn)).reshape(3, 3)[:, 2]
        return np.asarray(flange_pos) + CUP_AXIS_OFFSET * z_axis

    # -- planning ------------------------------------------------------------------------------

    def _jitter(self, steps: float) -> int:
        return max(1, int(round(steps * self._rng.uniform(0.85, 1.15))))

    def _plan(self) -> list[Segment]:
        start = self._cup_middle()
        target = self.env.pour_state().target_position[:2]
        pour_at = self._pour_point(target, POUR_HEIGHT)
        pour_dir = np.cross(UP, self._radial(pour_at))
        tilt = POUR_TILT * self._rng.uniform(0.95, 1.05)
        wait = Segment("hold", int(self._rng.integers(1, 5)))
        if self.failure == "topple":
            height = TOPPLE_HEIGHT
            side = TARGET_CUP.half_width + 0.11
            a = np.array([*(target - side * pour_dir[:2]), height + 0.06])
            b = np.array([*(target - side * pour_dir[:2]), height])
            c = np.array([*(target + 0.16 * pour_dir[:2]), height])
            return [
                wait,
                Segment("move", self._jitter(26), start, a),
                Segment("move", self._jitter(10), a, b),
                Segment("move", self._jitter(14), b, c),
                Segment("hold", 100),
            ]
        if self.failure == "miss":
            side = self._rng.choice([-1.0, 1.0])
            pour_at = self._pour_point(target + side * MISS_DISTANCE * pour_dir[:2], POUR_HEIGHT)
        if self.failure == "shallow":
            tilt = self._rng.uniform(*SHALLOW_TILT)
        pour = [
            Segment("tilt", self._jitter(18), tilt_from=0.0, tilt_to=tilt),
            Segment("hold", self._jitter(10)),
            Segment("tilt", self._jitter(14), tilt_from=tilt, tilt_to=0.0),
        ]
        if self.failure == "early":
            early_at = pour_at - EARLY_DISTANCE * self._radial(pour_at)
            return [
                wait,
                Segment("move", self._jitter(18), start, early_at),
                *pour,
                # Above the pour point: carrying the cup on at pour height can clip the target.
                Segment("move", self._jitter(16), early_at, pour_at + 0.08 * UP),
                Segment("hold", 100),
            ]
        return [
            wait,
            Segment("move", self._jitter(24), start, pour_at),
            *pour,
            Segment("hold", 100),
        ]

    # -- acting --------------------------------------------------------------------------------

    def _start_episode(self) -> None:
        self._episode = self.env.episode_index
        self._first_step = self.env.step_count
        self._segments = self._plan()
        self._ends = list(np.cumsum([s.steps for s in self._segments]))
        self._hold_q = self.env.joint_state()[0]
        self._tilt = 0.0
        self._segment_index = -1

    def _desired(self, t: int) -> np.ndarray:
        """Joint angles wanted after step ``t`` (so at time t + 1)."""
        i = next((k for k, end in enumerate(self._ends) if t < end), len(self._segments) - 1)
        seg = self._segments[i]
        if i != self._segment_index:
            # Entering a segment: hold or tilt from the pose and tilt reached so far.
            if self._segment_index >= 0:
                previous = self._segments[self._segment_index]
                if previous.kind == "move":
                    self._hold_q = self._move_q
                elif previous.kind == "tilt":
                    self._tilt = previous.tilt_to
            self._segment_index = i
        begin = self._ends[i] - seg.steps
        s = _min_jerk((t + 1 - begin) / seg.steps)
        if seg.kind == "move":
            middle = seg.start + s * (seg.end - seg.start)
            self._move_q = self._ik(middle)
            return self._move_q
        q = self._hold_q.copy()
        tilt = (
            seg.tilt_from + s * (seg.tilt_to - seg.tilt_from) if seg.kind == "tilt" else self._tilt
        )
        # Turning joint 6 by -angle tips the opening towards up x radial, the pour direction.
        q[5] -= tilt
        return q

    def __call__(self, obs) -> np.ndarray:
        env = self.env
        if self._episode != env.episode_index:
            # A new episode (or one joined midway): plan from where the arm is now.
            self._start_episode()
        q_now = np.asarray(obs["joint_pos"], dtype=float)
        error = self._desired(env.step_count - self._first_step) - q_now
        # Joints 1, 4 and 6 turn through +-2 pi: take the short way round.
        error[WRAPPING] = (error[WRAPPING] + np.pi) % (2 * np.pi) - np.pi
        velocity = error * env.control_hz
        return np.clip(velocity / MAX_JOINT_VELOCITY, -1.0, 1.0).astype(np.float32)
