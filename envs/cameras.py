"""Cameras of the pour world, after the paper's Fig. 3.

- ``first_person``: fixed, behind and above the robot base, looking past its left shoulder at the
  table.
- ``third_person_<i>`` (the *seen* set, used for train/val/test and the policy camera): on a circle
  around the workspace centre ``WORKSPACE_CENTRE``, facing the robot, at the yaw angles
  ``SEEN_YAWS`` x distances ``SEEN_DISTANCES``; index ``i = yaw_index * len(SEEN_DISTANCES) +
  distance_index``. Yaw 0 is the camera on the robot's +x axis (in front of the robot, looking back
  at it); positive yaw turns counter-clockwise seen from above.
- ``unseen_<i>`` (held out, for the ``test_unseen`` split): yaws ``UNSEEN_YAWS`` x distances
  ``UNSEEN_DISTANCES``, between the seen ones, same index rule.

All third-person cameras look down at ``PITCH_DEG`` and share one field of view. Cameras are fixed
in the world (the robot base offset moves the robot, not the cameras).

Framing: every camera is aimed at the cups (``WORKSPACE_CENTRE`` lies between the source cup's pour
point and the target cup ranges, ``pour_env.TARGET_X_RANGE`` / ``TARGET_Y_RANGE``) with a narrow
field of view (``FOV_DEG``), so that the cups fill the frame and the beads and the tilt are several
pixels even at 64 px; the upper arm is partly out of frame (its pose is in the agent's joint
angles). An earlier wider framing (50 degrees, aimed at ``(0.36, 0.05, 0.14)``) showed the whole
arm and left each bead one or two pixels at 64 px.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

WORKSPACE_CENTRE = (0.42, 0.03, 0.21)
PITCH_DEG = 35.0
FOV_DEG = 32.0
SEEN_YAWS = (20.0, -20.0, 60.0, -60.0)
SEEN_DISTANCES = (0.85, 0.7, 1.0)
UNSEEN_YAWS = (0.0, 40.0, -40.0)
UNSEEN_DISTANCES = (0.775, 0.925)


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera: eye and target in world coordinates, vertical field of view (degrees)."""

    name: str
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_deg: float = FOV_DEG
    yaw_deg: float | None = None
    distance: float | None = None


def _orbit(name: str, yaw_deg: float, distance: float) -> CameraSpec:
    yaw, pitch = math.radians(yaw_deg), math.radians(PITCH_DEG)
    cx, cy, cz = WORKSPACE_CENTRE
    eye = (
        cx + distance * math.cos(pitch) * math.cos(yaw),
        cy + distance * math.cos(pitch) * math.sin(yaw),
        cz + distance * math.sin(pitch),
    )
    return CameraSpec(name, eye, WORKSPACE_CENTRE, FOV_DEG, yaw_deg, distance)


def _grid(prefix: str, yaws: tuple[float, ...], distances: tuple[float, ...]) -> list[CameraSpec]:
    return [
        _orbit(f"{prefix}_{i * len(distances) + j}", yaw, dist)
        for i, yaw in enumerate(yaws)
        for j, dist in enumerate(distances)
    ]


# Behind the robot base and over its left shoulder (+y): the expert pours towards +y, so from here
# the target cup is in front of the arm during the pour instead of hidden behind it.
_FIRST_PERSON_SPEC = CameraSpec("first_person", (-0.1, 0.45, 0.8), (0.44, 0.03, 0.18), 32.0)
_SEEN = _grid("third_person", SEEN_YAWS, SEEN_DISTANCES)
_UNSEEN = _grid("unseen", UNSEEN_YAWS, UNSEEN_DISTANCES)

CAMERAS: dict[str, CameraSpec] = {c.name: c for c in [_FIRST_PERSON_SPEC, *_SEEN, *_UNSEEN]}
FIRST_PERSON: list[str] = [_FIRST_PERSON_SPEC.name]
SEEN_CAMERAS: list[str] = [c.name for c in _SEEN]
UNSEEN_CAMERAS: list[str] = [c.name for c in _UNSEEN]


def camera_spec(name: str) -> CameraSpec:
    """The spec of a named camera; KeyError listing the valid names otherwise."""
    try:
        return CAMERAS[name]
    except KeyError:
        raise KeyError(f"unknown camera {name!r}; expected one of {sorted(CAMERAS)}") from None


class CameraRenderer:
    """Renders named cameras of one pybullet client with TinyRenderer (no shadows, no masks).

    Args:
        bc: the pybullet client.
        width: image width in pixels.
        height: image height in pixels.
    """

    def __init__(self, bc: BulletClient, width: int, height: int) -> None:
        self._bc = bc
        self.width = width
        self.height = height
        self._matrices: dict[str, tuple[list[float], list[float]]] = {}

    def _view_projection(self, name: str) -> tuple[list[float], list[float]]:
        if name not in self._matrices:
            spec = camera_spec(name)
            view = self._bc.computeViewMatrix(spec.eye, spec.target, (0.0, 0.0, 1.0))
            proj = self._bc.computeProjectionMatrixFOV(
                spec.fov_deg, self.width / self.height, 0.05, 6.0
            )
            self._matrices[name] = (view, proj)
        return self._matrices[name]

    def render(self, name: str) -> np.ndarray:
        """uint8 [height, width, 3] RGB image from camera ``name``."""
        view, proj = self._view_projection(name)
        _, _, rgba, _, _ = self._bc.getCameraImage(
            self.width,
            self.height,
            view,
            proj,
            renderer=pybullet.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=(0.4, -0.3, 1.0),
            flags=pybullet.ER_NO_SEGMENTATION_MASK,
        )
        image = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)
        return np.ascontiguousarray(image[:, :, :3])


def demo_cameras(cameras: Sequence[str], index: int, count: int) -> tuple[str, ...]:
    """The first-person camera and ``count`` of ``cameras`` for demo ``index``: the first one
    round-robin (``cameras[index % len(cameras)]``), the others drawn without repeats from the
    rest by a generator seeded with ``index``, so that over a dataset cameras of all yaws and
    distances meet as anchor and positive (with a fixed stride, cameras of different residues
    would never meet).

    Examples:
        >>> demo_cameras(["a", "b", "c", "d"], 1, 1)
        ('first_person', 'b')
        >>> len(set(demo_cameras(["a", "b", "c", "d"], 3, 3)))
        4
    """
    count = min(count, len(cameras))
    first = index % len(cameras)
    rest = [c for k, c in enumerate(cameras) if k != first]
    drawn = np.random.default_rng(index).choice(len(rest), count - 1, replace=False)
    return (FIRST_PERSON[0], cameras[first], *(rest[k] for k in drawn))
