"""The 25 body joints mospa uses: the first 25 joints of SMPL-X, defined once.

Conventions (shared by the whole project): Y is up, +x points toward the body's left and the
body faces +z in the rest pose. Hands and face beyond joint 24 are never used; SMPL-X has 55
joints in all, and `SMPLX_PARENTS` lists the full tree only so that SMPL-X-shaped data (and
test model files) can be handled.
"""

from __future__ import annotations

NUM_JOINTS = 25
NUM_SMPLX_JOINTS = 55

JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "jaw",
    "left_eye",
    "right_eye",
)

# Parent of each joint (-1 for the root); every parent index is smaller than its child's,
# so iterating 0..24 is a topological order.
PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
)


def _hand_parents(wrist: int, first: int) -> tuple[int, ...]:
    # SMPL-X hands: five fingers of three joints each, every finger chained off the wrist.
    out: list[int] = []
    for finger in range(5):
        base = first + 3 * finger
        out.extend((wrist, base, base + 1))
    return tuple(out)


# Full SMPL-X tree: body (0-21), jaw and eyes (22-24, on the head), left hand 25-39 (off the
# left wrist 20), right hand 40-54 (off the right wrist 21).
SMPLX_PARENTS: tuple[int, ...] = PARENTS + _hand_parents(20, 25) + _hand_parents(21, 40)

# Ankles and feet, the joints used for foot contact.
FOOT_JOINTS: tuple[int, ...] = (7, 8, 10, 11)


def _mirror_permutation(names: tuple[str, ...]) -> tuple[int, ...]:
    index = {name: i for i, name in enumerate(names)}
    perm = []
    for name in names:
        if name.startswith("left_"):
            partner = "right_" + name[len("left_"):]
        elif name.startswith("right_"):
            partner = "left_" + name[len("right_"):]
        else:
            partner = name
        perm.append(index[partner])
    return tuple(perm)


# MIRROR[i] is the joint that takes joint i's place when a motion is mirrored left/right
# (x -> -x): each left_/right_ pair is swapped, midline joints map to themselves.
MIRROR: tuple[int, ...] = _mirror_permutation(JOINT_NAMES)

# Midline joints (no left_/right_ partner).
MIDLINE_JOINTS: tuple[int, ...] = tuple(i for i, m in enumerate(MIRROR) if m == i)

# A published rest-pose set of the first 25 SMPL-X joints in metres (REFERENCE section 4),
# as printed: it is about 4.6 cm left/right asymmetric (probably a fitted shape) and its
# midline joints are not exactly at x = 0. `Skeleton.default()` mirror-averages it.
REST_JOINTS_RAW: tuple[tuple[float, float, float], ...] = (
    (0.0012, -0.3668, 0.0127),    # pelvis
    (0.0573, -0.4614, -0.0108),   # left_hip
    (-0.0567, -0.4720, -0.0039),  # right_hip
    (-0.0002, -0.2564, -0.0253),  # spine1
    (0.1245, -0.8583, -0.0175),   # left_knee
    (-0.1074, -0.8518, -0.0183),  # right_knee
    (0.0100, -0.1055, -0.0208),   # spine2
    (0.0789, -1.2795, -0.0586),   # left_ankle
    (-0.0903, -1.2867, -0.0583),  # right_ankle
    (0.0010, -0.0476, 0.0019),    # spine3
    (0.1233, -1.3403, 0.0766),    # left_foot
    (-0.1257, -1.3464, 0.0835),   # right_foot
    (-0.0085, 0.1184, -0.0254),   # neck
    (0.0435, 0.0287, -0.0034),    # left_collar
    (-0.0450, 0.0292, -0.0067),   # right_collar
    (0.0144, 0.2791, -0.0024),    # head
    (0.1844, 0.0891, -0.0183),    # left_shoulder
    (-0.1754, 0.0881, -0.0193),   # right_shoulder
    (0.4392, 0.0129, -0.0638),    # left_elbow
    (-0.4479, 0.0421, -0.0517),   # right_elbow
    (0.7108, 0.0385, -0.0644),    # left_wrist
    (-0.7113, 0.0422, -0.0635),   # right_wrist
    (-0.0063, 0.2783, -0.0086),   # jaw
    (0.0325, 0.3246, 0.0634),     # left_eye
    (-0.0325, 0.3246, 0.0634),    # right_eye
)

assert len(JOINT_NAMES) == NUM_JOINTS
assert len(PARENTS) == NUM_JOINTS
assert len(SMPLX_PARENTS) == NUM_SMPLX_JOINTS
assert len(REST_JOINTS_RAW) == NUM_JOINTS
assert all(p < i for i, p in enumerate(SMPLX_PARENTS))

__all__ = [
    "NUM_JOINTS",
    "NUM_SMPLX_JOINTS",
    "JOINT_NAMES",
    "PARENTS",
    "SMPLX_PARENTS",
    "FOOT_JOINTS",
    "MIRROR",
    "MIDLINE_JOINTS",
    "REST_JOINTS_RAW",
]
