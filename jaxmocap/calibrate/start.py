"""Where the calibration's pose alignment starts: the pose the subject takes in the
first frame (``CalibrationConfig.start_pose``).

``"hanging"`` (the default, as the gestures start): the arms slightly abducted by
``start_abduct_deg`` and the elbows flexed by ``start_elbow_deg``.  ``"cactus"``
(:data:`START_POSES`): upper arms sideways, elbows bent 90 degrees, forearms up, all in
the image plane, so that the elbow's place along the arm shows in the silhouette.  Or
the left arm's Table 2-1 angles as a dict ``{name without "l_": degrees}``; the right
arm is mirrored and every other angle is 0.
"""

from __future__ import annotations

import numpy as np

from ..body import ANGLE_INDEX, N_ANGLES, validate_angles

#: named first-frame poses (the left arm's Table 2-1 angles, degrees; the right arm is
#: mirrored).  "cactus": upper arms horizontal to the sides (flexion -90 turns the arm to
#: the front, abduct 90 then swings it sideways), elbows bent 90 degrees, forearms up.
START_POSES: dict[str, dict[str, float]] = {
    "cactus": {"shoulder_flexion": -90.0, "shoulder_abduct": 90.0, "shoulder_twisting": 0.0, "elbow_flexion": -90.0},
}
#: arm angles whose sign flips between the left and the right arm (Table 2-1's mirrored ranges)
MIRRORED_ARM_ANGLES = ("shoulder_abduct", "shoulder_twisting")


def arm_pose_angles(left_arm_deg: dict[str, float], base=None) -> np.ndarray:
    """(20,) radians: ``base`` (default zeros) with the left arm's angles from
    ``left_arm_deg`` ({name without "l_": degrees}) and the right arm's mirrored.
    Raises ValueError for an unknown name or an angle outside Table 2-1."""
    a = np.zeros(N_ANGLES) if base is None else np.array(base, np.float64)
    for name, deg in dict(left_arm_deg).items():
        if f"l_{name}" not in ANGLE_INDEX:
            raise ValueError(f"unknown arm angle {name!r}: use a Table 2-1 name without the side, e.g. "
                             f"'shoulder_abduct' or 'elbow_flexion'")
        a[ANGLE_INDEX[f"l_{name}"]] = np.radians(deg)
        a[ANGLE_INDEX[f"r_{name}"]] = np.radians(-deg if name in MIRRORED_ARM_ANGLES else deg)
    validate_angles(a[None], "calibration start pose")
    return a


def normalise_start_pose(start_pose) -> str | tuple[tuple[str, float], ...]:
    """A start pose as the config keeps it: a name, or the left arm's angles as sorted
    (name, degrees) pairs (a dict or pairs from JSON; hashable).  Raises ValueError for
    anything else."""
    if isinstance(start_pose, str):
        if start_pose != "hanging" and start_pose not in START_POSES:
            raise ValueError(f"CalibrationConfig.start_pose must be 'hanging', one of {sorted(START_POSES)} or a "
                             f"dict of the left arm's angles in degrees, got {start_pose!r}")
        return start_pose
    try:
        pairs = dict(start_pose).items()
    except (TypeError, ValueError):
        raise ValueError(f"CalibrationConfig.start_pose must be a name or a dict of the left arm's angles in "
                         f"degrees, got {start_pose!r}") from None
    return tuple(sorted((str(k), float(v)) for k, v in pairs))


def start_angles(start_pose, start_abduct_deg: float, start_elbow_deg: float) -> np.ndarray:
    """(20,) radians of a (normalised) start pose; the abduction and elbow angles are
    read only by ``"hanging"``."""
    if start_pose == "hanging":
        return arm_pose_angles({"shoulder_abduct": start_abduct_deg, "elbow_flexion": start_elbow_deg})
    return arm_pose_angles(START_POSES[start_pose] if isinstance(start_pose, str) else dict(start_pose))
