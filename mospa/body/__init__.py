"""The body wing (tier 0): the 25 SMPL-X joints (``joints``), rotation conversions
(``rotations``), the skeleton and its FK (``skeleton``, with the restricted SMPL-X reader) and the
one home of the source seen from a body (``source_frame``: world <-> body frame, azimuth, mirror).

Imports nothing of mospa but :mod:`mospa.utils`; every other wing may import it.
"""

from mospa.body.joints import (
    FOOT_JOINTS,
    JOINT_NAMES,
    MIRROR,
    NUM_JOINTS,
    NUM_SMPLX_JOINTS,
    PARENTS,
    SMPLX_PARENTS,
)
from mospa.body.rotations import (
    axis_angle_to_6d,
    axis_angle_to_matrix,
    matrix_to_6d,
    matrix_to_axis_angle,
    rotation_about_y,
    sixd_to_axis_angle,
    sixd_to_matrix,
)
from mospa.body.skeleton import Skeleton

__all__ = [
    "FOOT_JOINTS",
    "JOINT_NAMES",
    "MIRROR",
    "NUM_JOINTS",
    "NUM_SMPLX_JOINTS",
    "PARENTS",
    "SMPLX_PARENTS",
    "Skeleton",
    "axis_angle_to_6d",
    "axis_angle_to_matrix",
    "matrix_to_6d",
    "matrix_to_axis_angle",
    "rotation_about_y",
    "sixd_to_axis_angle",
    "sixd_to_matrix",
]
