"""Per-frame task labels of the pour world, computed from the simulator state.

They follow the attributes of the real Multi-view Pouring dataset (docs/design.md), as ints:

============================  =====================================================================
``within_distance`` {0, 1}    the source cup's middle is within ``POUR_DISTANCE`` (horizontally) of
                              the target cup's centre (real dataset: ``distance``).
``tilt`` {0, 1, 2, 3}         the source cup's signed tilt, bucketed like ``container_angle``
                              {-45, 0, 45, 90} deg: 0 = tilted >= 22.5 deg *away* from the target,
                              1 = within 22.5 deg of upright, 2 = 22.5-67.5 deg towards the target,
                              3 = >= 67.5 deg towards it. The sign is that of the horizontal lean of
                              the cup's opening projected on the direction to the target.
``beads_flowing`` {0, 1}      some bead is outside both cups, above the table's resting height and
                              moving faster than ``FLOW_SPEED`` (real dataset: ``liquid_flowing``).
``target_has_beads`` {0, 1}   at least one bead is inside the target cup (real: ``has_liquid``).
``fullness`` {0, ..., 4}      the fraction of beads in the target rounded to the nearest of
                              0/25/50/75/100 % (index = that percentage / 25); not scored.
============================  =====================================================================

The real dataset's ``contact`` attribute has no counterpart here (the cup never touches a hand).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.scene import BEAD_RADIUS, SOURCE_CUP, TARGET_CUP

LABEL_NAMES: tuple[str, ...] = (
    "within_distance",
    "tilt",
    "beads_flowing",
    "target_has_beads",
    "fullness",
)
POUR_DISTANCE = 0.1
FLOW_SPEED = 0.05
TILT_DEGREES = (-45, 0, 45, 90)  # the real dataset's container angles, one per tilt index


def _rotation(quaternion) -> np.ndarray:
    x, y, z, w = quaternion
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def to_frame(points: np.ndarray, position, quaternion) -> np.ndarray:
    """World points [N, 3] expressed in the frame at ``position`` / ``quaternion``."""
    return (np.asarray(points) - np.asarray(position)) @ _rotation(quaternion)


def tilt_bucket(signed_tilt_deg: float) -> int:
    """Index into ``TILT_DEGREES`` of a signed tilt angle (degrees); see the module docstring."""
    if signed_tilt_deg < -22.5:
        return 0
    if signed_tilt_deg < 22.5:
        return 1
    if signed_tilt_deg < 67.5:
        return 2
    return 3


def fullness_bucket(fraction: float) -> int:
    """Nearest of 0/25/50/75/100 % as an index 0..4 (halves round up)."""
    return min(4, int(math.floor(fraction * 4 + 0.5)))


@dataclass(frozen=True)
class PourState:
    """What the labels are computed from: cup frames and bead positions/velocities (world)."""

    source_position: np.ndarray  # the source cup frame: centre of its inner floor
    source_quaternion: tuple[float, float, float, float]
    target_position: np.ndarray  # the target cup frame: centre of its inner floor
    target_quaternion: tuple[float, float, float, float]
    bead_positions: np.ndarray  # [N, 3]
    bead_velocities: np.ndarray  # [N, 3]


@dataclass(frozen=True)
class PourMeasures:
    """Quantities derived from a ``PourState``, labels included."""

    beads_in_target: float
    beads_in_source: float
    signed_tilt_deg: float
    target_upright_cos: float
    source_middle: np.ndarray
    labels: dict[str, int]


def measure(state: PourState) -> PourMeasures:
    """Fractions of beads per cup, the source cup's signed tilt, and the per-frame labels."""
    src_rot = _rotation(state.source_quaternion)
    tgt_rot = _rotation(state.target_quaternion)
    up = src_rot[:, 2]
    source_middle = state.source_position + up * (SOURCE_CUP.height / 2)
    in_source = SOURCE_CUP.contains(
        to_frame(state.bead_positions, state.source_position, state.source_quaternion),
        margin=BEAD_RADIUS,
    )
    in_target = TARGET_CUP.contains(
        to_frame(state.bead_positions, state.target_position, state.target_quaternion)
    )
    n = max(len(state.bead_positions), 1)
    frac_target = float(in_target.sum()) / n

    to_target = state.target_position[:2] - source_middle[:2]
    horizontal = float(np.linalg.norm(to_target))
    tilt = math.degrees(math.acos(float(np.clip(up[2], -1.0, 1.0))))
    lean = float(up[:2] @ to_target)
    signed_tilt = tilt if lean >= 0 else -tilt

    speed = np.linalg.norm(state.bead_velocities, axis=1)
    airborne = state.bead_positions[:, 2] > 2.5 * BEAD_RADIUS
    flowing = ~in_source & ~in_target & airborne & (speed > FLOW_SPEED)

    labels = {
        "within_distance": int(horizontal <= POUR_DISTANCE),
        "tilt": tilt_bucket(signed_tilt),
        "beads_flowing": int(flowing.any()),
        "target_has_beads": int(in_target.any()),
        "fullness": fullness_bucket(frac_target),
    }
    return PourMeasures(
        beads_in_target=frac_target,
        beads_in_source=float(in_source.sum()) / n,
        signed_tilt_deg=signed_tilt,
        target_upright_cos=float(tgt_rot[2, 2]),
        source_middle=source_middle,
        labels=labels,
    )
