"""The pour world's bodies: table, xArm6 with a cup on its flange, a target cup and beads.

Geometry (metres, world frame; the table top is the plane z = 0, the robot faces +x):

- Table: a box whose top is z = 0, large enough to fill the cameras' backgrounds.
- Robot: the stock ``xarm/xarm6_robot.urdf`` of ``pybullet_data`` with its collision shapes
  unchanged. Its visual meshes (1.3 MB of STL, ~15 ms per TinyRenderer frame) are replaced by the
  stock *collision* hulls (a few hundred vertices per link, ~1 ms per frame), so the arm still looks
  like the xArm at the resolutions we render. The source cup is an extra link ``cup`` fixed to
  ``link6`` (one multibody, no constraint to drift): its up axis is the flange's +x axis and the
  flange axis (joint 6) runs through the cup's middle, so turning joint 6 tilts the cup sideways.
- Cups are open boxes built from primitive boxes (a base and four walls) as one compound body.
- Beads are spheres of ``BEAD_RADIUS`` in three colours, drawn as icosahedra of
  ``BEAD_DRAWN_RADIUS``: larger than they collide, so that a 64 px camera sees them; the physics,
  and so every trajectory, does not depend on how they are drawn (:func:`rendering`).

The generated robot URDF is written once per process into the system temp directory (pybullet
loads robots only from files); mesh paths in it are absolute paths into ``pybullet_data``.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import tempfile
from dataclasses import dataclass

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

from atnet_rl.files import write_text

TABLE_COLOR = (0.55, 0.45, 0.35, 1.0)
SOURCE_CUP_COLOR = (0.92, 0.92, 0.92, 1.0)
TARGET_CUP_COLOR = (0.45, 0.2, 0.75, 1.0)
BEAD_COLORS = ((1.0, 0.25, 0.6, 1.0), (0.15, 0.9, 0.95, 1.0), (1.0, 0.95, 0.2, 1.0))

BEAD_RADIUS = 0.009
BEAD_MASS = 0.004
# A 9 mm bead is about one pixel at 64 px, and an embedding trained on such images barely tells a
# pour from a shallow tilt that pours nothing (docs/results.md, "Seeing the beads"); drawn 1.8x
# as large, poured and spilled beads are a few pixels each. Collisions keep BEAD_RADIUS.
BEAD_DRAWN_RADIUS = 1.8 * BEAD_RADIUS


def rendering() -> dict[str, float]:
    """What a demo's meta.json and an embedding checkpoint keep of how the scene is drawn
    (besides the cameras): two recordings with equal cameras saw the same images only if these
    are equal too. Recordings that keep none were drawn as :data:`EARLIER_RENDERING`."""
    return {"bead_drawn_radius": BEAD_DRAWN_RADIUS}


# How demos, expert videos and checkpoints that keep no ``rendering`` were drawn.
EARLIER_RENDERING = {"bead_drawn_radius": BEAD_RADIUS}


@dataclass(frozen=True)
class CupGeometry:
    """An open box cup: inner half width, inner height, wall thickness (metres) and mass (kg).

    The cup frame has its origin at the centre of the inner floor and +z pointing out of the
    opening.
    """

    half_width: float
    height: float
    wall: float
    mass: float

    def boxes(self) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
        """(half extents, centre) of the base and the four walls in the cup frame."""
        w, h, t = self.half_width, self.height, self.wall
        outer = w + t
        return [
            ((outer, outer, t / 2), (0.0, 0.0, -t / 2)),
            ((t / 2, outer, h / 2), (w + t / 2, 0.0, h / 2)),
            ((t / 2, outer, h / 2), (-w - t / 2, 0.0, h / 2)),
            ((w, t / 2, h / 2), (0.0, w + t / 2, h / 2)),
            ((w, t / 2, h / 2), (0.0, -w - t / 2, h / 2)),
        ]

    def contains(self, points_in_cup_frame: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask [N] of points [N, 3] (cup frame) inside the cup's inner volume."""
        x, y, z = points_in_cup_frame.T
        lim = self.half_width + margin
        return (
            (np.abs(x) <= lim) & (np.abs(y) <= lim) & (z >= -margin) & (z <= self.height + margin)
        )


SOURCE_CUP = CupGeometry(half_width=0.04, height=0.07, wall=0.006, mass=0.15)
TARGET_CUP = CupGeometry(half_width=0.06, height=0.1, wall=0.012, mass=0.3)

# Cup placement on link6: the cup's middle sits on the flange axis, 2 cm in front of the flange.
CUP_AXIS_OFFSET = SOURCE_CUP.half_width + SOURCE_CUP.wall + 0.02

ARM_JOINTS = (1, 2, 3, 4, 5, 6)  # pybullet joint indices of joint1..joint6 (0 is world_joint)
FLANGE_LINK = 6
CUP_LINK = 7


def _cup_urdf_link(name: str, cup: CupGeometry, rgba: tuple[float, ...]) -> str:
    color = " ".join(f"{c:g}" for c in rgba)
    parts = []
    for half, centre in cup.boxes():
        size = " ".join(f"{2 * s:g}" for s in half)
        xyz = " ".join(f"{c:g}" for c in centre)
        geometry = f'<origin xyz="{xyz}" rpy="0 0 0"/><geometry><box size="{size}"/></geometry>'
        parts.append(
            f'<visual>{geometry}<material name="{name}_color"><color rgba="{color}"/></material>'
            f"</visual><collision>{geometry}</collision>"
        )
    inertia = cup.mass * (cup.half_width * 2) ** 2 / 6
    return (
        f'<link name="{name}"><inertial><origin xyz="0 0 {cup.height / 3:g}"/>'
        f'<mass value="{cup.mass:g}"/><inertia ixx="{inertia:g}" iyy="{inertia:g}"'
        f' izz="{inertia:g}" ixy="0" ixz="0" iyz="0"/></inertial>{"".join(parts)}</link>'
    )


def robot_urdf_text() -> str:
    """The generated URDF: stock xArm6, collision hulls as visuals, cup link on the flange."""
    data = pybullet_data.getDataPath()
    with open(os.path.join(data, "xarm", "xarm6_robot.urdf")) as f:
        text = f.read()
    meshes = os.path.join(data, "xarm", "xarm_description", "meshes", "xarm6")
    text = re.sub(
        r"package://xarm_description/meshes/xarm6/visual/(\w+)\.stl",
        lambda m: os.path.join(meshes, "collision", f"{m.group(1)}_vhacd.obj"),
        text,
    )
    text = text.replace(
        "package://xarm_description", os.path.join(data, "xarm", "xarm_description")
    )
    # Cup up (+z of the cup frame) = flange +x; cup middle on the flange axis (+z of link6).
    cup_joint = (
        '<joint name="cup_joint" type="fixed"><parent link="link6"/><child link="cup"/>'
        f'<origin xyz="{-SOURCE_CUP.height / 2:g} 0 {CUP_AXIS_OFFSET:g}" rpy="0 1.5707963 0"/>'
        "</joint>"
    )
    cup_link = _cup_urdf_link("cup", SOURCE_CUP, SOURCE_CUP_COLOR)
    return text.replace("</robot>", cup_link + cup_joint + "</robot>")


_URDF_PATH: str | None = None


def robot_urdf_path() -> str:
    """Path of the generated robot URDF, written atomically once per process."""
    global _URDF_PATH
    if _URDF_PATH is None or not os.path.exists(_URDF_PATH):
        text = robot_urdf_text()
        digest = hashlib.sha1(text.encode()).hexdigest()[:12]
        directory = os.path.join(tempfile.gettempdir(), "atnet_envs")
        os.makedirs(directory, exist_ok=True)
        path = os.path.join(directory, f"xarm6_cup_{digest}.urdf")
        if not os.path.exists(path):
            write_text(path, text)
        _URDF_PATH = path
    return _URDF_PATH


@dataclass(frozen=True)
class SceneIds:
    """pybullet body ids of one built scene."""

    table: int
    robot: int
    target_cup: int
    beads: tuple[int, ...]


def _compound_cup_body(bc: BulletClient, cup: CupGeometry, rgba, position, mass: float) -> int:
    boxes = cup.boxes()
    halves = [list(h) for h, _ in boxes]
    centres = [list(c) for _, c in boxes]
    col = bc.createCollisionShapeArray(
        [pybullet.GEOM_BOX] * len(boxes), halfExtents=halves, collisionFramePositions=centres
    )
    vis = bc.createVisualShapeArray(
        [pybullet.GEOM_BOX] * len(boxes),
        halfExtents=halves,
        visualFramePositions=centres,
        rgbaColors=[list(rgba)] * len(boxes),
    )
    # The centre of mass is the frame origin (the inner floor's centre): low, like a cup with a
    # heavy base, and getBasePositionAndOrientation then returns the cup frame itself.
    return bc.createMultiBody(
        baseMass=mass,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=list(position),
    )


def build_scene(
    bc: BulletClient,
    robot_base: tuple[float, float, float],
    joint_positions: np.ndarray,
    target_position: tuple[float, float],
    num_beads: int,
) -> SceneIds:
    """Load every body into an empty simulation and place the beads in the source cup.

    Args:
        bc: a pybullet client right after ``resetSimulation``.
        robot_base: world position of the robot base.
        joint_positions: the six arm joint angles to start from (radians).
        target_position: (x, y) of the target cup's centre on the table.
        num_beads: how many beads; they are stacked in layers in the source cup (layers past the
            rim start above it and settle in).
    """
    table_col = bc.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[2.0, 2.0, 0.02])
    table_vis = bc.createVisualShape(
        pybullet.GEOM_BOX, halfExtents=[2.0, 2.0, 0.02], rgbaColor=list(TABLE_COLOR)
    )
    table = bc.createMultiBody(0, table_col, table_vis, basePosition=[0.0, 0.0, -0.02])
    # Bullet multiplies the two bodies' frictions: 1.0 here keeps each body's own value.
    bc.changeDynamics(table, -1, lateralFriction=1.0)
    robot = bc.loadURDF(
        robot_urdf_path(),
        basePosition=list(robot_base),
        useFixedBase=True,
    )
    for joint, q in zip(ARM_JOINTS, joint_positions, strict=True):
        bc.resetJointState(robot, joint, float(q))
    target = _compound_cup_body(
        bc,
        TARGET_CUP,
        TARGET_CUP_COLOR,
        (target_position[0], target_position[1], TARGET_CUP.wall),
        TARGET_CUP.mass,
    )
    # High table friction: a push at the rim tips the cup over instead of sliding it away.
    bc.changeDynamics(target, -1, lateralFriction=2.0)
    beads = _spawn_beads(bc, robot, num_beads)
    return SceneIds(table=table, robot=robot, target_cup=target, beads=beads)


def _icosahedron(radius: float) -> tuple[list[list[float]], list[int]]:
    """Vertices and triangle indices (counter-clockwise seen from outside) of an icosahedron."""
    g = (1 + 5**0.5) / 2
    v = np.array(
        [[-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0], [0, -1, g], [0, 1, g],
         [0, -1, -g], [0, 1, -g], [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1]],
        dtype=float,
    )  # fmt: skip
    v *= radius / np.linalg.norm(v, axis=1, keepdims=True)
    faces = [
        0, 11, 5, 0, 5, 1, 0, 1, 7, 0, 7, 10, 0, 10, 11, 1, 5, 9, 5, 11, 4, 11, 10, 2, 10, 7, 6,
        7, 1, 8, 3, 9, 4, 3, 4, 2, 3, 2, 6, 3, 6, 8, 3, 8, 9, 4, 9, 5, 2, 4, 11, 6, 2, 10, 8, 6,
        7, 9, 8, 1,
    ]  # fmt: skip
    return v.tolist(), faces


def _spawn_beads(bc: BulletClient, robot: int, num_beads: int) -> tuple[int, ...]:
    pos, orn = bc.getLinkState(robot, CUP_LINK, computeForwardKinematics=True)[4:6]
    spacing = 2 * BEAD_RADIUS + 0.002
    per_row = int((2 * SOURCE_CUP.half_width) // spacing)
    offsets = (np.arange(per_row) - (per_row - 1) / 2) * spacing
    local = [
        (x, y, BEAD_RADIUS + 0.001 + layer * spacing)
        for layer in range(math.ceil(num_beads / per_row**2))
        for x in offsets
        for y in offsets
    ][:num_beads]
    col = bc.createCollisionShape(pybullet.GEOM_SPHERE, radius=BEAD_RADIUS)
    # Seen as icosahedra (20 faces): a bead is a few pixels wide at our sizes, and pybullet's
    # sphere mesh costs TinyRenderer ~0.5 ms per frame for 30 beads.
    vertices, faces = _icosahedron(BEAD_DRAWN_RADIUS)
    visuals = [
        bc.createVisualShape(
            pybullet.GEOM_MESH, vertices=vertices, indices=faces, rgbaColor=list(c)
        )
        for c in BEAD_COLORS
    ]
    beads = []
    for i, p_local in enumerate(local):
        world, _ = bc.multiplyTransforms(pos, orn, p_local, (0, 0, 0, 1))
        bead = bc.createMultiBody(BEAD_MASS, col, visuals[i % len(visuals)], basePosition=world)
        bc.changeDynamics(
            bead,
            -1,
            lateralFriction=0.3,
            rollingFriction=1e-4,
            spinningFriction=1e-4,
            restitution=0.1,
            ccdSweptSphereRadius=BEAD_RADIUS * 0.8,
        )
        beads.append(bead)
    return tuple(beads)


def quaternion_from_axes(
    x_axis: np.ndarray, z_axis: np.ndarray
) -> tuple[float, float, float, float]:
    """pybullet quaternion (x, y, z, w) of the frame with these x and z axes (orthonormalised)."""
    z = np.asarray(z_axis, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.asarray(x_axis, dtype=float)
    x = x - z * (x @ z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.stack([x, y, z], axis=1)
    # Shepperd's method: pick the largest of w, x, y, z to divide by.
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s)
    return tuple(float(v) for v in q)
