"""How the synthetic character reacts to a sound: the motion side of the SAM-like generator.

A character stands at the origin, hears a sound from a known (possibly moving) world position
and reacts: it turns toward it, flees, approaches, covers its ears, ducks, looks around, dances
to the beat or stays idle. Which reaction is picked is :data:`REACTION_TABLE`
(:func:`choose_reaction`); how strongly and how fast is the genre (:data:`GENRE_PARAMS`);
:func:`generate_motion` turns one choice into SMPL-X poses at 120 fps.

Coordinates (the project's): Y up, +x toward the body's LEFT, the body faces +z at rest. A yaw
``a`` (radians) is a rotation about +Y; it takes +z toward +x, so a positive yaw turns the body
to its left and the forward direction of yaw ``a`` is ``(sin a, 0, cos a)``.

How the motion is made (all vectorised over frames):

1. A *plan* per reaction: the body heading and stance centre over time (turns and walks as
   C2 smooth trapezoids), where the head looks, torso lean, crouch depth, a startle flinch,
   arm goals (hands to the ears, forearms shielding the head, dance arms), beat-locked bounce.
2. Footsteps: a planner watches how far each planted foot is from where the moving stance
   wants it and steps (alternating feet, turn-side foot first) when it is too far; dance
   steps are forced onto the beats. A planted foot never moves: the heel rolls up about the
   planted toe (toe-off), the foot rises, travels on a minimum-jerk path, pitches toes-up and
   lands flat.
3. The pelvis rides over the feet (it cannot run ahead of them) with a lateral weight shift
   onto the support foot, gait yaw/roll, crouch and bounce; its yaw stays within hip reach of
   both feet and its height is capped smoothly so both legs always reach their ankles.
4. Two-bone IK (hip, knee hinge, ankle) puts every ankle exactly on its foot target with the
   knee over the toes and the foot flat; the same solver drives the arms to the ears or in
   front of the face. Spine, neck and head share the gaze (the head leads, the torso follows),
   arms swing opposite to the legs, and breathing plus a slow sway never stop.
5. The local rotations go through :meth:`mospa.body.skeleton.Skeleton.fk_matrices`; the
   returned joints are that FK, and the stored axis-angle poses reproduce them.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np
import torch
from scipy import ndimage

from mospa.body.joints import FOOT_JOINTS, NUM_JOINTS, NUM_SMPLX_JOINTS
from mospa.body.skeleton import Skeleton
from mospa.data.motion import world_to_local_ssl

# ------------------------------------------------------------------------------ public tables

REACTIONS: tuple[str, ...] = (
    "turn", "flee", "approach", "cover_ears", "crouch", "look_around", "dance", "idle",
)

#: Sound tags the table reads (the fields of ``mospa.synth.sounds.SoundClass``).
TAGS: tuple[str, ...] = ("rhythmic", "loud_sudden", "alarming", "pleasant", "moving")


@dataclass(frozen=True)
class GenreParams:
    """How one motion genre reacts: ``latency_s`` after the sound onset (jittered x0.8..1.25
    per sequence), ``amplitude`` scale (turn completeness, crouch depth, flinch, flee and
    approach distance, dance bounce, scan width) and ``speed`` scale (turn, walk, arm and
    duck speeds)."""

    name: str
    latency_s: float
    amplitude: float
    speed: float


#: Genre index 0 = dull, 1 = neutral, 2 = sensitive (the project-wide order).
GENRE_PARAMS: tuple[GenreParams, ...] = (
    GenreParams("dull", latency_s=0.70, amplitude=0.55, speed=0.70),
    GenreParams("neutral", latency_s=0.35, amplitude=1.00, speed=1.00),
    GenreParams("sensitive", latency_s=0.15, amplitude=1.40, speed=1.30),
)

# Situation thresholds of the reaction table.
NEAR_M = 3.0  # a source at most this far is "near"
FAR_M = 6.0  # at least this far is "far"
LOUD_DB = -18.0  # received level (dB re full scale at 1 m) at or above which a sound is "loud"
QUIET_DB = -34.0  # below which it is "quiet"
BEHIND_DEG = 110.0  # |azimuth| beyond which the source is "behind"


@dataclass(frozen=True)
class Situation:
    """What the listener knows about a sound when it picks a reaction.

    ``level_db = 20 log10(loudness / max(distance_m, 1))``: the clip's linear peak gain with
    the renderer's 1/r distance law. ``ambiguous``: none of rhythmic, loud_sudden, alarming,
    pleasant. ``behind`` needs an azimuth (listener frame, degrees, positive to the left).
    """

    tags: frozenset
    distance_m: float
    loudness: float
    level_db: float
    azimuth_deg: float | None
    near: bool
    far: bool
    loud: bool
    quiet: bool
    behind: bool
    ambiguous: bool


@dataclass(frozen=True)
class ReactionRule:
    """One row of :data:`REACTION_TABLE`: every condition given must hold (None: any)."""

    situation: str
    weights: tuple[tuple[str, float], ...]
    tags: tuple[str, ...] = ()
    near: bool | None = None
    far: bool | None = None
    loud: bool | None = None
    quiet: bool | None = None
    behind: bool | None = None
    ambiguous: bool | None = None

    def matches(self, s: Situation) -> bool:
        if not set(self.tags) <= s.tags:
            return False
        for name in ("near", "far", "loud", "quiet", "behind", "ambiguous"):
            want = getattr(self, name)
            if want is not None and getattr(s, name) != want:
                return False
        return True


#: The first matching row decides; its weights are the probabilities of each reaction.
REACTION_TABLE: tuple[ReactionRule, ...] = (
    ReactionRule("alarming but quiet (faint or far away)",
                 (("turn", 0.6), ("idle", 0.4)), tags=("alarming",), quiet=True),
    ReactionRule("quiet (faint or far away)", (("idle", 0.8), ("turn", 0.2)), quiet=True),
    ReactionRule("rhythmic (music with a beat)", (("dance", 0.85), ("approach", 0.15)),
                 tags=("rhythmic",)),
    ReactionRule("loud_sudden, near and loud (explosion, gunshot, thunder close by)",
                 (("crouch", 0.5), ("flee", 0.3), ("cover_ears", 0.2)),
                 tags=("loud_sudden",), near=True, loud=True),
    ReactionRule("loud_sudden from behind", (("look_around", 0.5), ("turn", 0.5)),
                 tags=("loud_sudden",), behind=True),
    ReactionRule("loud_sudden, farther or softer", (("turn", 0.8), ("look_around", 0.2)),
                 tags=("loud_sudden",)),
    ReactionRule("alarming, near and loud (siren, alarm next to you)",
                 (("cover_ears", 0.6), ("flee", 0.4)), tags=("alarming",), near=True, loud=True),
    ReactionRule("alarming, farther or softer", (("turn", 0.65), ("flee", 0.35)),
                 tags=("alarming",)),
    ReactionRule("pleasant, not rhythmic (birdsong)", (("approach", 0.55), ("turn", 0.45)),
                 tags=("pleasant",)),
    ReactionRule("moving, near and loud (a vehicle or a walker passing close)",
                 (("turn", 0.65), ("flee", 0.2), ("look_around", 0.15)),
                 tags=("moving",), near=True, loud=True),
    ReactionRule("moving (footsteps, passing vehicle, helicopter)",
                 (("turn", 0.75), ("look_around", 0.25)), tags=("moving",)),
    ReactionRule("far and ambiguous", (("idle", 0.6), ("turn", 0.4)), far=True, ambiguous=True),
    ReactionRule("behind and ambiguous", (("look_around", 0.75), ("turn", 0.25)),
                 behind=True, ambiguous=True),
    ReactionRule("anything else (phone, doorbell, knocking, bark, speech, ...)",
                 (("turn", 0.6), ("look_around", 0.2), ("idle", 0.2))),
)


def _tag_set(tags: Any) -> frozenset:
    """Tags as a set of names from a SoundClass, a sound-info dict, a {tag: bool} dict or names."""
    if hasattr(tags, "tags") and not isinstance(tags, Mapping):
        tags = tags.tags
    if isinstance(tags, Mapping) and "tags" in tags and not isinstance(tags["tags"], bool):
        tags = tags["tags"]
    if tags is None:
        return frozenset()
    if isinstance(tags, str):
        return frozenset([tags])
    if isinstance(tags, Mapping):
        return frozenset(str(k) for k, v in tags.items() if v)
    return frozenset(str(k) for k in tags)


def describe_situation(tags: Any, distance_m: float, loudness: float,
                       azimuth_deg: float | None = None) -> Situation:
    """The :class:`Situation` flags of a sound (see the thresholds NEAR_M ... BEHIND_DEG)."""
    names = _tag_set(tags)
    distance_m = float(distance_m)
    loudness = float(loudness)
    level = 20.0 * math.log10(max(loudness, 1e-9) / max(distance_m, 1.0))
    behind = azimuth_deg is not None and abs(_wrap_deg(float(azimuth_deg))) > BEHIND_DEG
    return Situation(
        tags=names, distance_m=distance_m, loudness=loudness, level_db=level,
        azimuth_deg=None if azimuth_deg is None else float(azimuth_deg),
        near=distance_m <= NEAR_M, far=distance_m >= FAR_M, loud=level >= LOUD_DB,
        quiet=level < QUIET_DB, behind=behind,
        ambiguous=not (names & {"rhythmic", "loud_sudden", "alarming", "pleasant"}),
    )


def reaction_rule(situation: Situation) -> ReactionRule:
    """The first row of :data:`REACTION_TABLE` that matches (the last row matches anything)."""
    for rule in REACTION_TABLE:
        if rule.matches(situation):
            return rule
    raise AssertionError("REACTION_TABLE has no catch-all row")  # pragma: no cover


def choose_reaction(tags: Any, distance_m: float, loudness: float, rng: np.random.Generator,
                    *, azimuth_deg: float | None = None) -> str:
    """Pick a reaction from :data:`REACTION_TABLE`.

    ``tags``: a ``SoundClass``, its ``tags`` dict, a clip-info dict holding ``tags``, or tag
    names. ``loudness``: the clip's linear peak gain (``info['gain']``). ``azimuth_deg``: the
    source azimuth in the listener's frame (positive to the left), needed only for the
    "behind" rows. Draws exactly one number from ``rng``, so it is deterministic given rng.
    """
    rule = reaction_rule(describe_situation(tags, distance_m, loudness, azimuth_deg))
    names = [name for name, _ in rule.weights]
    weights = np.array([w for _, w in rule.weights], dtype=np.float64)
    u = float(rng.random())
    idx = int(np.searchsorted(np.cumsum(weights / weights.sum()), u, side="right"))
    return names[min(idx, len(names) - 1)]


# ------------------------------------------------------------------------------ small maths

_DEG = math.pi / 180.0
_TAU = 2.0 * math.pi


def _wrap(a):
    return (np.asarray(a, dtype=np.float64) + math.pi) % _TAU - math.pi


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _minjerk(x):
    """10x^3 - 15x^4 + 6x^5 on [0, 1], clamped: zero velocity and acceleration at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def _ramp(t, start: float, duration: float):
    """Minimum-jerk step from 0 (before ``start``) to 1 (after ``start + duration``)."""
    return _minjerk((t - start) / max(duration, 1e-6))


def _pulse(t, start: float, rise: float, hold: float, fall: float):
    """0 -> 1 over ``rise``, 1 for ``hold``, 1 -> 0 over ``fall`` (minimum-jerk edges)."""
    return _ramp(t, start, rise) - _ramp(t, start + rise + hold, fall)


def _softclip(x, limit: float):
    """Near-identity below ``limit``, saturating smoothly at +-``limit``."""
    x = np.asarray(x, dtype=np.float64)
    return x / (1.0 + (np.abs(x) / limit) ** 6) ** (1.0 / 6.0)


def _softmin(a, b, k: float = 300.0):
    """Smooth min, never above min(a, b) (by at most log(2) / k)."""
    return np.minimum(a, b) - np.log1p(np.exp(-k * np.abs(a - b))) / k


def _softmax(a, b, k: float = 300.0):
    return -_softmin(-a, -b, k)


def _smooth_below(x, half: int):
    """A C1-smooth curve that never exceeds ``x``: erode over +-half, then blur inside +-half."""
    half = max(2, half + (half % 2))
    e = ndimage.minimum_filter1d(x, 2 * half + 1, mode="nearest")
    e = ndimage.uniform_filter1d(e, half + 1, mode="nearest")
    return ndimage.uniform_filter1d(e, half + 1, mode="nearest")


def _smooth_noise(rng: np.random.Generator, t, n: int = 3, fmin: float = 0.06,
                  fmax: float = 0.35):
    """A slow random curve of peak amplitude <= 1: a few sinusoids with random phases."""
    f = rng.uniform(fmin, fmax, n)
    ph = rng.uniform(0.0, _TAU, n)
    a = rng.uniform(0.5, 1.0, n)
    return (a[:, None] * np.sin(_TAU * f[:, None] * t[None] + ph[:, None])).sum(0) / a.sum()


def _rot(axis: int, angle):
    """Rotation matrices (..., 3, 3) about x (0), y (1) or z (2) by ``angle`` radians."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i, j = ((1, 2), (2, 0), (0, 1))[axis]
    m[..., axis, axis] = 1.0
    m[..., i, i] = c
    m[..., j, j] = c
    m[..., i, j] = -s
    m[..., j, i] = s
    return m


def _ypr(yaw, pitch, roll):
    """R_y(yaw) R_x(pitch) R_z(roll) (written out): positive pitch bends forward (+y toward
    +z) and looks down, positive roll tilts the top toward the body's right (-x)."""
    yaw, pitch, roll = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64)
                                             for x in (yaw, pitch, roll)))
    ca, sa = np.cos(yaw), np.sin(yaw)
    cb, sb = np.cos(pitch), np.sin(pitch)
    cc, sc = np.cos(roll), np.sin(roll)
    m = np.empty(yaw.shape + (3, 3))
    m[..., 0, 0] = ca * cc + sa * sb * sc
    m[..., 0, 1] = sa * sb * cc - ca * sc
    m[..., 0, 2] = sa * cb
    m[..., 1, 0] = cb * sc
    m[..., 1, 1] = cb * cc
    m[..., 1, 2] = -sb
    m[..., 2, 0] = ca * sb * sc - sa * cc
    m[..., 2, 1] = sa * sc + ca * sb * cc
    m[..., 2, 2] = ca * cb
    return m


def _axis_rotation(axis: np.ndarray, angle):
    """Rodrigues: rotations (..., 3, 3) about the unit ``axis`` (3,) by ``angle`` (...)."""
    a = np.asarray(angle, dtype=np.float64)[..., None, None]
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * (k @ k)


def _normalize(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _frame(e1, e2):
    """Orthonormal frames (..., 3, 3), columns (e1, e2 made orthogonal to e1, e1 x e2)."""
    e1 = _normalize(e1)
    e2 = _normalize(e2 - (e2 * e1).sum(-1, keepdims=True) * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def _matrix_to_quat(m):
    """(..., 3, 3) -> (..., 4) unit quaternions (w, x, y, z), w >= 0 (Shepperd's method)."""
    r00, r11, r22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    sq = np.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22,
                   1 - r00 - r11 + r22], axis=-1)
    wx, wy, wz = (m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                  m[..., 1, 0] - m[..., 0, 1])
    xy, xz, yz = (m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0],
                  m[..., 1, 2] + m[..., 2, 1])
    cand = np.stack([
        np.stack([sq[..., 0], wx, wy, wz], -1),
        np.stack([wx, sq[..., 1], xy, xz], -1),
        np.stack([wy, xy, sq[..., 2], yz], -1),
        np.stack([wz, xz, yz, sq[..., 3]], -1),
    ], axis=-2)
    best = np.argmax(sq, axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def _quat_to_matrix(q):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1).reshape(q.shape[:-1] + (3, 3))


def _matrix_to_axis_angle(m):
    """(..., 3, 3) -> (..., 3) rotation vectors, angle in [0, pi].

    The quaternion comes from the trace where that is well conditioned (angles below about
    145 degrees, nearly every joint) and from Shepperd's method elsewhere."""
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    w = 0.5 * np.sqrt(np.maximum(1.0 + m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2], 0.0))
    q = np.empty((len(m), 4))
    q[:, 0] = w
    q[:, 1] = m[:, 2, 1] - m[:, 1, 2]
    q[:, 2] = m[:, 0, 2] - m[:, 2, 0]
    q[:, 3] = m[:, 1, 0] - m[:, 0, 1]
    q[:, 1:] /= 4.0 * np.maximum(w, 1e-12)[:, None]
    hard = w < 0.3
    if hard.any():
        q[hard] = _matrix_to_quat(m[hard])
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q = q.reshape(shape + (4,))
    v = q[..., 1:]
    n = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(n, q[..., 0])
    scale = np.where(n > 1e-9, angle / np.maximum(n, 1e-12), 2.0 / np.maximum(q[..., 0], 1e-12))
    return v * scale[..., None]


def _blend_rotations(a, b, w):
    """Normalised quaternion interpolation from ``a`` (w = 0) to ``b`` (w = 1), per frame."""
    qa, qb = _matrix_to_quat(a), _matrix_to_quat(b)
    sign = np.where((qa * qb).sum(-1, keepdims=True) < 0, -1.0, 1.0)
    w = np.asarray(w, dtype=np.float64)[..., None]
    q = (1.0 - w) * qa + w * sign * qb
    return _quat_to_matrix(q / np.linalg.norm(q, axis=-1, keepdims=True))


# ------------------------------------------------------------------------------ the rig

# Joint indices (mospa.body.joints.JOINT_NAMES order).
_PELVIS, _L_HIP, _R_HIP, _SPINE1, _L_KNEE, _R_KNEE, _SPINE2, _L_ANKLE, _R_ANKLE = range(9)
_SPINE3, _L_FOOT, _R_FOOT, _NECK, _L_COLLAR, _R_COLLAR, _HEAD = range(9, 16)
_L_SHOULDER, _R_SHOULDER, _L_ELBOW, _R_ELBOW, _L_WRIST, _R_WRIST = range(16, 22)
_SPINES = (_SPINE1, _SPINE2, _SPINE3)
_SIDE = (1.0, -1.0)  # +x is the left side: index 0 = left, 1 = right


@dataclass(frozen=True)
class _Chain:
    """A two-bone chain (root -> mid -> end) bending about one hinge axis of the mid joint.

    With the mid joint's local rotation R_a(phi), |t0 + R_a(phi) s0|^2 = k + 2 rho cos(phi - beta)
    (t0, s0: rest bone vectors), so the flexion for a root-end distance is closed-form.
    """

    mid: int
    t0: np.ndarray
    s0: np.ndarray
    axis: np.ndarray
    k: float
    rho: float
    beta: float
    phi_lo: float
    phi_hi: float
    d_min: float
    d_max: float

    @classmethod
    def build(cls, rest, root: int, mid: int, end: int, axis, phi_max: float) -> "_Chain":
        t0, s0 = rest[mid] - rest[root], rest[end] - rest[mid]
        a = np.asarray(axis, dtype=np.float64)
        a = a / np.linalg.norm(a)
        s_par = (s0 @ a) * a
        s_perp = s0 - s_par
        k = float(t0 @ t0 + s0 @ s0 + 2.0 * (t0 @ s_par))
        ca, sa = float(t0 @ s_perp), float(t0 @ np.cross(a, s_perp))
        rho, beta = math.hypot(ca, sa), math.atan2(sa, ca)
        lo, hi = max(0.0, beta), min(beta + math.pi, phi_max)

        def dist(phi: float) -> float:
            return math.sqrt(max(k + 2.0 * rho * math.cos(phi - beta), 0.0))

        return cls(mid, t0, s0, a, k, rho, beta, lo, hi, dist(hi), dist(lo))

    def distance(self, phi: float) -> float:
        """Root-end distance at flexion ``phi``."""
        return math.sqrt(max(self.k + 2.0 * self.rho * math.cos(phi - self.beta), 0.0))

    def flexion(self, d):
        q = np.clip((np.asarray(d) ** 2 - self.k) / (2.0 * self.rho), -1.0, 1.0)
        return np.clip(self.beta + np.arccos(q), self.phi_lo, self.phi_hi)

    def solve(self, root_pos, target, pole):
        """Global rotation of the upper bone (F, 3, 3) and the mid joint's local rotation
        (F, 3, 3) that put the end joint on ``target`` (exactly, when reachable), bending
        toward ``pole`` (a world direction the mid joint should stick out to)."""
        u = target - root_pos
        d = np.clip(np.linalg.norm(u, axis=-1), self.d_min, self.d_max)
        bend = _axis_rotation(self.axis, self.flexion(d))
        v = self.t0 + bend @ self.s0
        local = _frame(v, np.broadcast_to(self.axis, v.shape))
        world = _frame(u, np.cross(pole, u))
        return world @ np.swapaxes(local, -1, -2), bend


class _Rig:
    """Everything the generator derives from a skeleton's rest joints (cached per skeleton)."""

    def __init__(self, skeleton: Skeleton) -> None:
        rest = skeleton.rest_joints.numpy().astype(np.float64)
        self.skeleton = skeleton
        self.parents = skeleton.parents
        self.rest = rest
        self.offsets = rest.copy()
        self.offsets[1:] -= rest[list(skeleton.parents[1:])]
        # FK of the rest pose is the rest joints: lift it so the lowest foot joint is on y = 0.
        self.ground = float(-rest[list(FOOT_JOINTS), 1].min())
        self.legs = tuple(
            _Chain.build(rest, hip, knee, ankle, (1.0, 0.0, 0.0), 130.0 * _DEG)
            for hip, knee, ankle in ((_L_HIP, _L_KNEE, _L_ANKLE), (_R_HIP, _R_KNEE, _R_ANKLE))
        )
        self.arms = tuple(
            _Chain.build(rest, sh, el, wr, (0.0, -side, 0.0), 140.0 * _DEG)
            for (sh, el, wr), side in (((_L_SHOULDER, _L_ELBOW, _L_WRIST), 1.0),
                                       ((_R_SHOULDER, _R_ELBOW, _R_WRIST), -1.0))
        )
        ankles, feet, hips = [_L_ANKLE, _R_ANKLE], [_L_FOOT, _R_FOOT], [_L_HIP, _R_HIP]
        self.ankle_height = rest[ankles, 1] - rest[feet, 1]  # flat foot: ankle above its toe
        self.foot_vec = rest[feet] - rest[ankles]
        self.hip_off = rest[hips] - rest[_PELVIS]
        # Where each ankle sits relative to the pelvis, in the body's (x, z), stance 1 cm wider.
        self.home = rest[ankles][:, [0, 2]] - rest[_PELVIS, [0, 2]]
        self.home[:, 0] += np.array(_SIDE) * 0.01
        # Standing pelvis height (world, feet flat on y = 0): knees 13 degrees past their
        # straightest (the solver's reach cap keeps 10, so standing is never pinned to it).
        ys = []
        for f, leg in enumerate(self.legs):
            d = math.sqrt(leg.k + 2.0 * leg.rho * math.cos(leg.phi_lo + 13.0 * _DEG - leg.beta))
            h = math.hypot(*(self.home[f] - self.hip_off[f, [0, 2]]))
            ys.append(self.ankle_height[f] + math.sqrt(max(d * d - h * h, 0.0))
                      - self.hip_off[f, 1])
        self.stand_y = float(min(ys))


_RIGS: "weakref.WeakKeyDictionary[Skeleton, _Rig]" = weakref.WeakKeyDictionary()


def _rig(skeleton: Skeleton) -> _Rig:
    rig = _RIGS.get(skeleton)
    if rig is None:
        rig = _Rig(skeleton)
        _RIGS[skeleton] = rig
    return rig


def _fk_numpy(rig: _Rig, rotmats, root_pos, upto: int):
    """World positions and global rotations of joints 0..upto-1 (numpy, for the arm targets)."""
    pos = [root_pos]
    glob = [rotmats[:, 0]]
    for j in range(1, upto):
        p = rig.parents[j]
        pos.append(pos[p] + glob[p] @ rig.offsets[j])
        glob.append(glob[p] @ rotmats[:, j])
    return np.stack(pos, 1), np.stack(glob, 1)


# ------------------------------------------------------------------------------ plan & context


@dataclass
class _Step:
    foot: int
    lift: int
    land: int
    start: np.ndarray  # (x, z, yaw) of the ankle before
    end: np.ndarray  # and after
    height: float


class _Context:
    """The inputs of one sequence, resolved: time axis, source, genre, sound timing."""

    def __init__(self, rng, reaction, source_world, sound_info, genre, rig, fps, seconds,
                 initial_yaw):
        self.fps = float(fps)
        self.frames = int(round(fps * seconds))
        if self.frames < 2:
            raise ValueError(f"generate_motion: need at least 2 frames, got fps={fps}, "
                             f"seconds={seconds}")
        self.seconds = self.frames / self.fps
        self.t = np.arange(self.frames) / self.fps
        src = np.asarray(source_world, dtype=np.float64)
        if src.shape == (3,):
            src = np.broadcast_to(src, (self.frames, 3))
        if src.shape != (self.frames, 3):
            raise ValueError(f"source_world: expected shape (3,) or ({self.frames}, 3), "
                             f"got {src.shape}")
        if not np.isfinite(src).all():
            raise ValueError("source_world holds non-finite values")
        self.src = np.ascontiguousarray(src)
        self.genre = _genre(genre)
        self.amp = self.genre.amplitude
        self.speed = self.genre.speed
        self.rig = rig
        self.rng = rng
        self.reaction = reaction
        info = dict(sound_info or {})
        self.onset = float(np.clip(float(info.get("onset_s", 0.0)), 0.0, self.seconds))
        self.offset = float(np.clip(float(info.get("offset_s", self.seconds)), self.onset,
                                    self.seconds))
        self.gain = float(info.get("gain", 0.5))
        env = info.get("envelope")
        self.envelope = None
        if env is not None:
            env = np.asarray(env, dtype=np.float64).reshape(-1)
            if len(env):
                self.envelope = np.zeros(self.frames)
                self.envelope[: min(len(env), self.frames)] = env[: self.frames]
        self.bpm = info.get("bpm")
        self.beat_times = info.get("beat_times")
        self.event_times = [float(e) for e in info.get("event_times") or []]
        self.yaw0 = float(rng.uniform(-math.pi, math.pi)) if initial_yaw is None else float(
            initial_yaw)
        self.latency = self.genre.latency_s * float(rng.uniform(0.8, 1.25))
        self.t_react = min(self.onset + self.latency, self.seconds)

    def frame(self, time_s: float) -> int:
        return int(np.clip(round(time_s * self.fps), 0, self.frames - 1))

    def source_yaw(self, center, ref_yaw: float, at_s: float):
        """World yaw toward the source from ``center`` (F, 2), unwrapped over time, on the
        branch within pi of ``ref_yaw`` at ``at_s`` (so turns take the short way)."""
        d = self.src[:, [0, 2]] - center
        yaw = np.unwrap(np.arctan2(d[:, 0], d[:, 1]))
        i = self.frame(at_s)
        return yaw - _TAU * np.round((yaw[i] - ref_yaw) / _TAU)

    def source_pitch(self, center):
        """Elevation of the source seen from eye height (about 1.6 m)."""
        d = self.src - np.column_stack([center[:, 0], np.full(self.frames, 1.6), center[:, 1]])
        return np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2]))

    def loud_until(self, start: float, minimum: float) -> float:
        """When the sound stops being loud after ``start`` (envelope if given, else offset)."""
        end = self.offset
        if self.envelope is not None:
            i0 = self.frame(self.onset)
            env = self.envelope[i0:]
            if env.size and env.max() > 0:
                loud = np.nonzero(env > 0.25 * env.max())[0]
                if loud.size:
                    end = min(end, (i0 + loud[-1]) / self.fps)
        return float(np.clip(end, start + minimum, max(start + minimum, self.seconds - 1.0)))

    def beat_phase(self, start: float):
        """Beat phase (cycles; integer on each beat) over the sequence and the beat period."""
        beats = np.asarray(self.beat_times if self.beat_times is not None else [], dtype=float)
        bpm = float(self.bpm) if self.bpm else 0.0
        if beats.size >= 2:
            period = float(np.median(np.diff(beats)))
        elif bpm > 0:
            period = 60.0 / bpm
        else:
            period = 60.0 / 110.0
        if beats.size == 0:
            beats = np.array([self.onset])
        beats = np.sort(beats)
        # Extend the beat grid to cover the whole sequence at the same period.
        before = beats[0] - period * np.arange(int(beats[0] / period) + 2, 0, -1)
        after = beats[-1] + period * np.arange(1, int((self.seconds - beats[-1]) / period) + 3)
        grid = np.concatenate([before, beats, after])
        phase = np.interp(self.t, grid, np.arange(len(grid), dtype=float) - len(before))
        return phase, period


def _genre(genre: Any) -> GenreParams:
    if isinstance(genre, GenreParams):
        return genre
    if isinstance(genre, str):
        for g in GENRE_PARAMS:
            if g.name == genre:
                return g
        raise ValueError(f"unknown genre {genre!r}; genres are "
                         f"{[g.name for g in GENRE_PARAMS]}")
    idx = int(genre)
    if not 0 <= idx < len(GENRE_PARAMS):
        raise ValueError(f"genre index must be 0 (dull), 1 (neutral) or 2 (sensitive), got {genre}")
    return GENRE_PARAMS[idx]


class _Plan:
    """Per-frame goals a reaction sets; the solver turns them into a body."""

    def __init__(self, ctx: _Context) -> None:
        n = ctx.frames
        rate = math.sqrt(ctx.speed)
        self.heading = np.full(n, ctx.yaw0)  # body (pelvis) yaw
        self.center = np.zeros((n, 2))  # stance centre (x, z): where the pelvis stands over
        self.swing = np.full(n, 0.40 / rate)  # swing time of a step lifted at that frame
        self.double = np.full(n, 0.12 / rate)  # double support after a landing
        self.lift = np.full(n, 0.05)  # swing foot clearance (m)
        self.forced: list[tuple[int, int, int]] = []  # (foot, lift frame, land frame)
        self.gaze_yaw = self.heading.copy()  # world yaw the head looks toward ...
        self.gaze_weight = np.zeros(n)  # ... with this weight (0: straight along the torso)
        self.gaze_pitch = np.zeros(n)  # elevation to look at (radians, up positive)
        self.head = np.zeros((n, 3))  # extra head yaw, pitch, roll
        self.lean = np.zeros((n, 3))  # torso twist, forward lean, roll (spine, radians)
        self.crouch = np.zeros(n)  # pelvis lowering (m)
        self.hips_back = np.zeros(n)  # pelvis moved backward (m), balance while crouching
        self.bounce = np.zeros(n)  # vertical pelvis offset (m)
        self.pelvis_shift = np.zeros((n, 2))  # world (x, z) pelvis offset without stepping
        self.pelvis_tilt = np.zeros((n, 2))  # extra pelvis pitch, roll
        self.startle = np.zeros(n)  # flinch intensity
        self.ears = np.zeros(n)  # weight of hands-on-ears
        self.shield = np.zeros(n)  # weight of forearms shielding the head
        self.arm = np.zeros((2, n, 3))  # per arm extra abduction, flexion, elbow flexion
        self.events: dict[str, Any] = {}


# ------------------------------------------------------------------------------ reactions


def _profile(t, start: float, amount: float, v_max: float, t_acc: float):
    """A C2 smooth trapezoid from 0 to ``amount`` (> 0): speed ramps up over ``t_acc``
    (minimum-jerk), cruises at ``v_max``, ramps down. Returns (progress (F,), end time)."""
    t_acc = max(t_acc, 1e-3)
    cruise = max(0.0, amount / v_max - t_acc)
    if cruise == 0.0:
        v_max = amount / t_acc
    dt = t[1] - t[0]
    v = v_max * (_ramp(t, start, t_acc) - _ramp(t, start + t_acc + cruise, t_acc))
    done = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1])) * dt])
    # exact endpoint (the trapezoid rule leaves ~1e-4 relative error)
    full = t >= start + 2 * t_acc + cruise
    if full.any() and done[full][0] > 0:
        done = done * (amount / done[full][0])
    return np.minimum(done, amount), start + 2 * t_acc + cruise


def _add_turn(ctx: _Context, plan: _Plan, start: float, delta: float) -> float:
    """Turn the body by ``delta`` radians from ``start`` (about 110 deg/s cruising at speed
    1), stepping faster meanwhile; returns when the turn ends."""
    s = min(ctx.speed, 1.2)
    done, end = _profile(ctx.t, start, abs(delta), 1.9 * s, 0.3 / s)
    plan.heading = plan.heading + math.copysign(1.0, delta) * done
    window = _pulse(ctx.t, start - 0.2, 0.2, end - start, 0.4)
    rate = math.sqrt(ctx.speed)
    plan.swing = plan.swing + (0.30 / rate - plan.swing) * window
    plan.double = plan.double + (0.07 / rate - plan.double) * window
    plan.lift = plan.lift + (0.045 - plan.lift) * window
    plan.events.setdefault("turns", []).append(
        (ctx.frame(start), ctx.frame(end), round(math.degrees(delta), 2)))
    return end


def _look_and_turn(ctx: _Context, plan: _Plan, start: float, completeness: float,
                   min_turn: float = 15.0 * _DEG, track: bool = True) -> float:
    """Head snaps to the source, then the body turns to it (stepping) and keeps tracking a
    moving source. Returns when the (first) body turn ends."""
    t, s = ctx.t, ctx.speed
    az = ctx.source_yaw(plan.center, float(plan.heading[ctx.frame(start)]), start)
    delta = float(az[ctx.frame(start)] - plan.heading[ctx.frame(start)])
    head_time = (0.22 + 0.25 * abs(delta) / math.pi) / s
    w = _ramp(t, start, head_time)
    plan.gaze_yaw = np.where(w > 0, az, plan.gaze_yaw)
    plan.gaze_weight = np.maximum(plan.gaze_weight, w)
    plan.gaze_pitch = plan.gaze_pitch + w * 0.7 * np.clip(ctx.source_pitch(plan.center),
                                                          -0.6, 0.6)
    end = start + head_time
    body = delta * completeness
    if abs(body) >= min_turn:
        end = _add_turn(ctx, plan, start + 0.35 * head_time, body)
    first_end = end
    # A moving source: turn again whenever it drifts more than 35 degrees off.
    while track and end < ctx.seconds - 1.5:
        i0 = ctx.frame(end + 0.2)
        err = az[i0:] - plan.heading[i0:]
        off = np.nonzero(np.abs(err) > 35.0 * _DEG)[0]
        if not off.size:
            break
        begin = (i0 + off[0]) / ctx.fps
        if begin > ctx.seconds - 1.5:
            break
        ahead = ctx.frame(begin + 0.5)
        body = float(az[ahead] - plan.heading[ahead]) * completeness
        end = _add_turn(ctx, plan, begin, body)
    plan.events["target_yaw_deg"] = round(math.degrees(float(plan.heading[-1])), 3)
    return first_end


def _add_startle(ctx: _Context, plan: _Plan, start: float, strength: float) -> None:
    """A flinch: shoulders up, head pulled in, knees give, arms pulled in; decays in ~0.7 s.
    Each later discrete event (bang, shot) adds a weaker one (habituation)."""
    s = ctx.speed
    times = [start] + [e + ctx.latency * 0.5 for e in ctx.event_times if e > ctx.onset + 0.3]
    total = np.zeros(ctx.frames)
    for k, t0 in enumerate(times[:6]):
        if t0 >= ctx.seconds:
            break
        total += strength * 0.6 ** k * _pulse(ctx.t, t0, max(0.15, 0.12 / s), 0.08, 0.65 / s)
    plan.startle = plan.startle + total


def _travel(ctx: _Context, start: float, distance: float, v_max: float, t_acc: float):
    """Distance covered over time (F,) by a walk with smooth acceleration (a C2 trapezoid),
    finished at least 0.8 s before the end of the sequence."""
    available = ctx.seconds - 0.8 - start
    if available <= 0.4 or distance <= 0:
        return np.zeros(ctx.frames), 0.0
    t_acc = min(t_acc, available / 2.0)
    distance = min(distance, v_max * (available - t_acc))
    covered, _ = _profile(ctx.t, start, distance, v_max, t_acc)
    return covered, float(covered[-1])


def _react_idle(ctx: _Context, plan: _Plan) -> None:
    # A short glance toward the sound, bigger for the more sensitive genres.
    r = ctx.rng.uniform(0.25, 0.45)
    hold = ctx.rng.uniform(0.8, 1.6)
    az = ctx.source_yaw(plan.center, ctx.yaw0, ctx.t_react)
    w = min(1.0, r * ctx.amp) * _pulse(ctx.t, ctx.t_react, 0.6 / ctx.speed, hold, 1.0)
    plan.gaze_yaw = az
    plan.gaze_weight = w
    plan.events["glance_weight"] = round(float(w.max()), 3)


def _react_turn(ctx: _Context, plan: _Plan) -> None:
    loud = ctx.gain >= 0.3
    _add_startle(ctx, plan, ctx.t_react, 0.35 * ctx.amp if loud else 0.0)
    completeness = min(1.0, 0.5 + 0.5 * ctx.amp)
    _look_and_turn(ctx, plan, ctx.t_react, completeness)
    # Sensitive listeners lean in a little toward what they now face.
    lean = 0.04 * ctx.amp * _ramp(ctx.t, ctx.t_react + 0.8, 0.8)
    plan.lean[:, 1] += lean


def _react_approach(ctx: _Context, plan: _Plan) -> None:
    t, s = ctx.t, ctx.speed
    end = _look_and_turn(ctx, plan, ctx.t_react, 1.0, track=False)
    walk_start = max(ctx.t_react + 0.3, end - 0.35 * (end - ctx.t_react))
    i = ctx.frame(walk_start)
    to_src = ctx.src[i, [0, 2]] - plan.center[i]
    dist = float(np.linalg.norm(to_src))
    distance = float(np.clip(dist - 1.0, 0.0, 0.7 + 1.3 * ctx.amp))
    covered, distance = _travel(ctx, walk_start, distance, 0.7 + 0.25 * s, 0.8 / math.sqrt(s))
    direction = to_src / max(dist, 1e-9)
    plan.center = plan.center + covered[:, None] * direction[None]
    plan.lean[:, 1] += 0.06 * s * _pulse(t, walk_start, 0.5, max(distance / s - 0.5, 0.0), 0.8)
    # Keep looking at the source while walking (it may have moved).
    az = ctx.source_yaw(plan.center, float(plan.heading[i]), walk_start)
    plan.gaze_yaw = np.where(t >= walk_start, az, plan.gaze_yaw)
    plan.events["walk_m"] = round(distance, 3)


def _react_flee(ctx: _Context, plan: _Plan) -> None:
    t, s, a = ctx.t, ctx.speed, ctx.amp
    tr = ctx.t_react
    _add_startle(ctx, plan, tr, 0.8 * a)
    az = ctx.source_yaw(plan.center, ctx.yaw0, tr)
    delta = float(_wrap(az[ctx.frame(tr)] + math.pi - ctx.yaw0))
    if abs(delta) > 175.0 * _DEG:
        delta = math.copysign(abs(delta), ctx.rng.choice([-1.0, 1.0]))
    else:
        ctx.rng.random()
    # A glance at the source, then away.
    glance = max(0.25, 0.2 / s)
    glance_end = tr + glance + 0.15 + 0.45 / s
    plan.gaze_yaw = az
    plan.gaze_weight = _pulse(t, tr, glance, 0.15, 0.45 / s)
    turn_start = tr + 0.15 / s
    end = _add_turn(ctx, plan, turn_start, delta)
    walk_start = turn_start + 0.8 * (end - turn_start)
    yaw = ctx.yaw0 + delta
    direction = np.array([math.sin(yaw), math.cos(yaw)])
    v = 0.8 + 0.35 * s  # a hurried walk (the body model has no flight phase)
    covered, distance = _travel(ctx, walk_start, 0.5 + 2.3 * a, v, 0.9 / math.sqrt(s))
    plan.center = plan.center + covered[:, None] * direction[None]
    moving = np.gradient(covered) * ctx.fps / max(v, 1e-6)
    moving = np.clip(moving, 0.0, 1.0)
    plan.swing = plan.swing + (0.36 / math.sqrt(s) - plan.swing) * moving
    plan.double = plan.double + (0.07 / math.sqrt(s) - plan.double) * moving
    plan.lift = plan.lift + (0.08 - plan.lift) * moving
    plan.lean[:, 1] += (0.08 + 0.06 * s) * np.clip(moving, 0, 1)
    plan.crouch += 0.03 * np.clip(moving, 0, 1)
    # A look back over the shoulder while fleeing.
    back = float(ctx.rng.uniform(0.8, 1.4))
    glance = 0.7 * _pulse(t, walk_start + back, 0.3 / s, 0.35, 0.5 / s)
    az2 = ctx.source_yaw(plan.center, yaw, walk_start + back)
    plan.gaze_yaw = np.where(t > glance_end, az2, plan.gaze_yaw)
    plan.gaze_weight = np.maximum(plan.gaze_weight, glance)
    plan.events["target_yaw_deg"] = round(math.degrees(yaw), 3)
    plan.events["walk_m"] = round(distance, 3)


def _react_cover_ears(ctx: _Context, plan: _Plan) -> None:
    t, s, a = ctx.t, ctx.speed, ctx.amp
    tr = ctx.t_react
    _add_startle(ctx, plan, tr, 0.8 * a)
    hold_extra = float(ctx.rng.uniform(0.2, 0.6))
    release = ctx.loud_until(tr + 0.5, 1.2) + hold_extra
    raise_time = max(0.35, 0.45 / s)
    w = _pulse(t, tr + 0.05, raise_time, max(release - tr - raise_time, 0.2), 0.8 / s)
    plan.ears = w
    plan.crouch += (0.03 + 0.05 * a) * w
    az = ctx.source_yaw(plan.center, ctx.yaw0, tr)
    rel = float(_wrap(az[ctx.frame(tr)] - ctx.yaw0))
    side = math.sin(rel)  # > 0: source on the left
    # Lean and look away from the source, hunched.
    plan.lean[:, 1] += (0.10 + 0.08 * a) * w
    plan.lean[:, 2] += 0.12 * a * side * w
    plan.head[:, 0] += -0.30 * min(a, 1.2) * math.copysign(1.0, side) * w
    plan.head[:, 1] += 0.20 * w
    # A step away from the source for the less dull.
    away = -np.array([math.sin(az[ctx.frame(tr)]), math.cos(az[ctx.frame(tr)])])
    plan.center = plan.center + 0.15 * max(a - 0.5, 0.0) * away * _ramp(t, tr + 0.1, 0.6 / s)[
        :, None]
    # Afterwards, look toward the source; turn to it if it is well off (not the dull).
    after = release + 0.6 / s
    if after < ctx.seconds - 1.0:
        _look_and_turn(ctx, plan, after, 1.0 if a >= 1.0 else 0.0, min_turn=40.0 * _DEG,
                       track=False)
    plan.events["hands_on_ears"] = (ctx.frame(tr + 0.05 + raise_time), ctx.frame(release))


def _react_crouch(ctx: _Context, plan: _Plan) -> None:
    t, s, a = ctx.t, ctx.speed, ctx.amp
    tr = ctx.t_react
    _add_startle(ctx, plan, tr, 1.0 * a)
    depth = float(np.clip(0.10 + 0.20 * a, 0.08, 0.40))
    # Falling into the crouch cannot beat gravity: a minimum-jerk drop of `depth` peaks at
    # 5.77 depth / duck^2 downward, kept under about 9 m/s^2.
    duck = max(0.3 / s, math.sqrt(0.65 * depth))
    hold = float(ctx.rng.uniform(1.0, 1.8))
    rise = 1.1 / s
    up = max(ctx.loud_until(tr, 0.8) - tr, hold)
    w = _pulse(t, tr, duck, up, rise)
    plan.crouch += depth * w
    plan.hips_back += 0.45 * depth * w
    plan.lean[:, 1] += (0.25 + 0.6 * depth) * w
    plan.pelvis_tilt[:, 0] += 0.9 * depth * w
    plan.head[:, 1] += 0.1 * w
    plan.shield = _pulse(t, tr + 0.03, max(0.3, 0.4 / s), up, 0.9 * rise)
    # Once up again, look for the source (and turn to it if not dull).
    after = tr + duck + up + 0.5 * rise
    if after < ctx.seconds - 1.0:
        _look_and_turn(ctx, plan, after, 1.0 if a >= 1.0 else 0.0, min_turn=40.0 * _DEG,
                       track=False)
    plan.events["crouch_m"] = round(depth, 3)
    plan.events["crouch_frames"] = (ctx.frame(tr + duck), ctx.frame(tr + duck + up))


def _react_look_around(ctx: _Context, plan: _Plan) -> None:
    t, s, a = ctx.t, ctx.speed, ctx.amp
    tr = ctx.t_react
    rng = ctx.rng
    _add_startle(ctx, plan, tr, 0.2 * a)
    az = ctx.source_yaw(plan.center, ctx.yaw0, tr)
    rel = float(_wrap(az[ctx.frame(tr)] - ctx.yaw0))
    first = math.copysign(1.0, rel) if abs(rel) > 10 * _DEG else float(rng.choice([-1.0, 1.0]))
    width = min(1.0, 0.55 + 0.45 * a)
    angles = [first * rng.uniform(50, 75), -first * rng.uniform(50, 75),
              first * rng.uniform(70, 85)]
    holds = rng.uniform(0.45, 0.9, 3) / s
    saccade = 0.35 / s
    offsets = np.zeros(ctx.frames)
    previous, clock = 0.0, tr
    for angle, hold in zip(angles, holds):
        target = angle * _DEG * width
        offsets += (target - previous) * _ramp(t, clock, saccade)
        previous, clock = target, clock + saccade + hold
    # The last look is over the shoulder: the body turns partway toward that side.
    turn = first * (40.0 + 30.0 * rng.random()) * _DEG * width
    turn_start = clock - holds[-1] - 0.5 * saccade
    _add_turn(ctx, plan, turn_start, turn)
    # Finally settle the gaze on the source (when one can be heard) or straight ahead.
    settle = clock + 0.1
    plan.gaze_yaw = ctx.yaw0 + offsets
    w_settle = _ramp(t, settle, 0.5 / s)
    plan.gaze_yaw = (1 - w_settle) * plan.gaze_yaw + w_settle * az
    plan.gaze_weight = _ramp(t, tr, 0.2)
    plan.events["scan_deg"] = [round(x * width, 2) for x in angles]
    plan.events["target_yaw_deg"] = round(math.degrees(ctx.yaw0 + turn), 3)


def _react_dance(ctx: _Context, plan: _Plan) -> None:
    t, a = ctx.t, ctx.amp
    tr = ctx.t_react
    end = _look_and_turn(ctx, plan, tr, 1.0, track=False)
    phase, period = ctx.beat_phase(tr)
    start = max(end - 0.2, tr + 0.4)
    stop = max(ctx.offset, start + 1.0)
    w = _pulse(t, start, 0.8, max(stop - start - 0.8, 0.0), 0.8)
    wave = np.cos(_TAU * phase)  # +1 on the beat
    # Down on every beat, knees doing the work (the IK bends them).
    plan.bounce += -(0.02 + 0.02 * a) * 0.5 * (1.0 + wave) * w
    half = np.sin(math.pi * phase)  # one cycle every two beats
    plan.lean[:, 2] += 0.05 * a * half * w
    plan.lean[:, 0] += 0.08 * a * np.sin(math.pi * phase + 0.5) * w
    plan.head[:, 1] += 0.08 * a * 0.5 * (1.0 + wave) * w
    swing = (0.20 + 0.25 * a) * half * w
    for f in range(2):
        sign = 1.0 if f == 0 else -1.0
        plan.arm[f, :, 0] += (0.15 + 0.1 * a) * w
        plan.arm[f, :, 1] += sign * swing + 0.25 * w
        plan.arm[f, :, 2] += (1.0 + 0.3 * a * 0.5 * (1.0 + wave)) * w
    yaw = float(plan.heading[ctx.frame(start)])
    left = np.array([math.cos(yaw), -math.sin(yaw)])
    if a >= 0.8:
        # Stepping on every beat, alternating feet, the stance swaying side to side.
        sway = (0.06 + 0.04 * a) * np.sin(0.5 * math.pi * phase) * w
        plan.center = plan.center + sway[:, None] * left[None]
        swing_frames = max(int(round(0.5 * period * ctx.fps)), 12)
        k0 = int(math.ceil(phase[ctx.frame(start + 0.5)]))
        k1 = int(math.floor(phase[ctx.frame(stop)]))
        for k in range(k0, k1 + 1):
            land = int(np.searchsorted(phase, k - 0.04))
            if land >= ctx.frames - 2:
                break
            plan.forced.append((k % 2, land - swing_frames, land))
        plan.lift[:] = 0.03 + 0.02 * a
    else:
        plan.pelvis_shift += (0.025 * np.sin(0.5 * math.pi * phase) * w)[:, None] * left[None]
    plan.events["beat_period_s"] = round(period, 5)
    plan.events["dance_frames"] = (ctx.frame(start), ctx.frame(stop))


_BUILDERS: dict[str, Callable[[_Context, _Plan], None]] = {
    "turn": _react_turn,
    "flee": _react_flee,
    "approach": _react_approach,
    "cover_ears": _react_cover_ears,
    "crouch": _react_crouch,
    "look_around": _react_look_around,
    "dance": _react_dance,
    "idle": _react_idle,
}
assert set(_BUILDERS) == set(REACTIONS)


# ------------------------------------------------------------------------------ footsteps


def _home(rig: _Rig, plan: _Plan):
    """Where each ankle wants to be (2, F, 3): (x, z, foot yaw) under the stance centre."""
    yaw = plan.heading
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty((2, len(yaw), 3))
    for f in range(2):
        hx, hz = rig.home[f]
        out[f, :, 0] = plan.center[:, 0] + c * hx + s * hz
        out[f, :, 1] = plan.center[:, 1] - s * hx + c * hz
        out[f, :, 2] = yaw - _SIDE[f] * 5.0 * _DEG  # a little less toe-out than the rest pose
    return out


_POS_TOL = 0.045  # m a planted foot may be off its home before the planner steps
_YAW_TOL = 10.0 * _DEG
_MAX_STEP_YAW = 75.0 * _DEG
_MAX_SPLAY = 50.0 * _DEG  # between the two feet's yaws
_MAX_STRIDE = 0.65  # m, ankle to ankle
_MAX_TWIST = 38.0 * _DEG  # pelvis yaw relative to either foot (hip rotation)


def _plan_steps(ctx: _Context, plan: _Plan, home) -> list[_Step]:
    """Footsteps: a foot steps when its planted pose is too far from where the stance will
    want it; forced (foot, lift, land) steps (dance) are taken as given when there is time."""
    fps, n = ctx.fps, ctx.frames
    planted = home[:, 0].copy()
    steps: list[_Step] = []
    forced = sorted(plan.forced, key=lambda x: x[1])
    free, last, last_land = 1, -1, -10**9
    swing_f = np.maximum(np.round(plan.swing * fps).astype(int), 6)
    double_f = np.maximum(np.round(plan.double * fps).astype(int), 1)
    lead_f = np.round(0.5 * (plan.swing + 2 * plan.double) * fps).astype(int)

    def take(f: int, lift: int, land: int, at: int) -> None:
        nonlocal free, last, last_land
        target = home[f, int(np.clip(at, 0, n - 1))].copy()
        dyaw = float(_wrap(target[2] - planted[f, 2]))
        yaw = planted[f, 2] + float(np.clip(dyaw, -_MAX_STEP_YAW, _MAX_STEP_YAW))
        other = planted[1 - f, 2]  # no more than _MAX_SPLAY between the two feet
        target[2] = float(np.clip(yaw, other - _MAX_SPLAY, other + _MAX_SPLAY))
        reach = target[:2] - planted[1 - f, :2]  # and no stride beyond _MAX_STRIDE
        dist = float(np.hypot(*reach))
        if dist > _MAX_STRIDE:
            target[:2] = planted[1 - f, :2] + reach * (_MAX_STRIDE / dist)
        steps.append(_Step(f, lift, land, planted[f].copy(), target, float(plan.lift[lift])))
        planted[f] = target
        free, last, last_land = land + int(double_f[min(land, n - 1)]), f, land

    while free < n - 2:
        nxt = forced[0][1] if forced else n
        if forced and nxt < free:
            forced.pop(0)  # no time for it
            continue
        idx = np.arange(free, min(nxt, n))
        lift = None
        if idx.size:
            # Trigger on where the stance is now (no anticipation of later plans); aim the
            # foot where the stance will be half a stance after the landing.
            h = home[:, idx]
            at = np.clip(idx + swing_f[idx] + lead_f[idx], 0, n - 1)
            dp = np.hypot(h[..., 0] - planted[:, None, 0], h[..., 1] - planted[:, None, 1])
            dy = np.abs(_wrap(h[..., 2] - planted[:, None, 2]))
            err = np.maximum(dp / _POS_TOL, dy / _YAW_TOL)
            need = np.nonzero(err.max(0) > 1.0)[0]
            if need.size:
                i = int(need[0])
                cand = int(idx[i])
                land = cand + int(swing_f[cand])
                if land + int(double_f[cand]) <= nxt and land < n - 1:
                    lift, e, at_i = cand, err[:, i], int(at[i])
        if lift is None:
            if not forced:
                break
            f, lf, ld = forced.pop(0)
            take(f, lf, ld, ld)
            continue
        if last < 0 or lift - last_land > 0.5 * fps:
            # Starting to move: the foot on the side of the turn or of the sideways motion.
            dyaw = float(plan.heading[at_i] - plan.heading[lift])
            yaw = float(plan.heading[lift])
            lateral = float((plan.center[at_i] - plan.center[lift]) @ np.array(
                [math.cos(yaw), -math.sin(yaw)]))
            side = np.sign(dyaw) if abs(dyaw) > 5 * _DEG else (
                np.sign(lateral) if abs(lateral) > 0.02 else 0.0)
            pref = 0 if side > 0 else 1 if side < 0 else int(np.argmax(e))
            f = pref if e[pref] > 0.3 else int(np.argmax(e))
        else:
            f = 1 - last if e[1 - last] > 0.3 else int(np.argmax(e))
        take(f, lift, lift + int(swing_f[lift]), at_i)
    return steps


def _feet(ctx: _Context, rig: _Rig, plan: _Plan, steps: list[_Step], home):
    """Ankle targets (2, F, 3), foot yaw and pitch (2, F), contact (2, F: the toe planted)
    and the share of weight on the left foot (F,).

    A step: the heel rises about the planted toe (toe-off, starting before the lift while
    the other foot still bears weight), the toe leaves the ground after 6 % of the swing,
    the foot travels on a minimum-jerk path (toes up before landing), lands vertically flat.
    """
    n, fps = ctx.frames, ctx.fps
    xz = np.repeat(home[:, :1, :2], n, axis=1)
    yaw = np.repeat(home[:, :1, 2], n, axis=1)
    pitch = np.zeros((2, n))
    ankle_y = np.repeat(rig.ankle_height[:, None], n, axis=1)
    contact = np.ones((2, n), dtype=bool)
    weight_left = np.full(n, 0.5)
    frames = np.arange(n)
    prev_land = [0, 0]
    for st in sorted(steps, key=lambda x: x.lift):
        f, a, b = st.foot, st.lift, st.land
        vec = rig.foot_vec[f]
        length = float(np.hypot(*(st.end[:2] - st.start[:2])))
        reach = min(1.0, length / 0.45)
        heel = (6.0 + 24.0 * reach) * _DEG
        off = a + max(1, int(round(0.06 * (b - a))))
        first = a - int(min(0.25 * fps, 0.6 * max(a - prev_land[f], 0)))
        # toe-off: the ankle turns about the fixed toe
        r_yaw = _rot(1, st.start[2])
        ankle0 = np.array([st.start[0], rig.ankle_height[f], st.start[1]])
        toe = ankle0 + r_yaw @ vec
        roll = slice(first, off + 1)
        rho = heel * _minjerk((frames[roll] - first) / max(off - first, 1))
        ankle = toe - np.einsum("ij,fjk,k->fi", r_yaw, _rot(0, rho), vec)
        xz[f, roll] = ankle[:, [0, 2]]
        ankle_y[f, roll] = ankle[:, 1]
        pitch[f, roll] = rho
        lifted = ankle[-1]
        # swing
        span = slice(off, b + 1)
        tau = (frames[span] - off) / max(b - off, 1)
        th = _minjerk((tau - 0.15) / 0.75)  # rises first, lands vertically
        xz[f, span] = lifted[[0, 2]] + (st.end[:2] - lifted[[0, 2]]) * th[:, None]
        yaw[f, span] = st.start[2] + (st.end[2] - st.start[2]) * th
        base = lifted[1] + (rig.ankle_height[f] - lifted[1]) * _minjerk(tau)
        clearance = st.height * (0.8 + 0.2 * reach)
        ankle_y[f, span] = base + clearance * (4.0 * tau * (1.0 - tau)) ** 2
        toes_up = 12.0 * _DEG * reach * np.sin(math.pi * np.clip((tau - 0.35) / 0.65, 0, 1)) ** 2
        pitch[f, span] = heel * (1.0 - _minjerk((tau - 0.1) / 0.45)) - toes_up
        xz[f, b + 1:] = st.end[:2]
        yaw[f, b + 1:] = st.end[2]
        ankle_y[f, b + 1:] = rig.ankle_height[f]
        pitch[f, b + 1:] = 0.0
        contact[f, off + 1: b] = False
        prev_land[f] = b
        # Weight moves onto the other foot before the lift and back after the landing.
        ramp_s = max(0.15, 0.12 / ctx.speed)
        on_other = _pulse(ctx.t, a / fps - ramp_s, ramp_s, (b - a) / fps, ramp_s)
        weight_left += (0.5 if f == 1 else -0.5) * on_other
    ankles = np.stack([xz[..., 0], ankle_y, xz[..., 1]], axis=-1)
    return ankles, yaw, pitch, contact, np.clip(weight_left, 0.0, 1.0)


# ------------------------------------------------------------------------------ the body solver


def _solve(ctx: _Context, plan: _Plan) -> dict[str, Any]:
    rig, n, t = ctx.rig, ctx.frames, ctx.t
    rng = ctx.rng
    rest = rig.rest
    home = _home(rig, plan)
    steps = _plan_steps(ctx, plan, home)
    ankles, foot_yaw, foot_pitch, contact, w_left = _feet(ctx, rig, plan, steps, home)

    # --- idle life: breathing, slow sway, small head movements (always on)
    breath_f = float(rng.uniform(0.22, 0.32))
    breath = np.sin(_TAU * breath_f * t + rng.uniform(0, _TAU))
    sway_x, sway_z = _smooth_noise(rng, t), _smooth_noise(rng, t)
    sway_yaw, sway_roll = _smooth_noise(rng, t), _smooth_noise(rng, t)
    head_noise = np.stack([_smooth_noise(rng, t, fmax=0.5) for _ in range(3)], -1)
    arm_noise = np.stack([_smooth_noise(rng, t, fmax=0.4) for _ in range(4)], -1)

    # --- pelvis: over the feet (it cannot run ahead of them), yaw within reach of both
    body_yaw = foot_yaw + np.array(_SIDE)[:, None] * 5.0 * _DEG  # undo the toe-in of _home
    feet_yaw = 0.5 * (body_yaw[0] + body_yaw[1])
    fwd = np.stack([np.sin(feet_yaw), np.cos(feet_yaw)], -1)
    left = np.stack([np.cos(feet_yaw), -np.sin(feet_yaw)], -1)
    mid_home = 0.5 * (rig.home[0] + rig.home[1])
    over_feet = (0.5 * (ankles[0][:, [0, 2]] + ankles[1][:, [0, 2]])
                 - mid_home[0] * left - mid_home[1] * fwd)
    # Smoothed over about half a step period: the pelvis glides over the feet at an even pace
    # instead of surging with each swing (a symmetric kernel adds no lag).
    over_feet = ndimage.gaussian_filter1d(over_feet, 0.2 * ctx.fps, axis=0, mode="nearest")
    feet_gap = ankles[0][:, [0, 2]] - ankles[1][:, [0, 2]]  # left minus right, (F, 2)
    lead_left = (feet_gap * fwd).sum(-1)  # > 0: the left foot is ahead
    gap_side = (feet_gap * left).sum(-1)
    # Weight shift toward the support foot, eased like a real pelvis sway (no snapping).
    shift = ndimage.gaussian_filter1d(0.32 * (w_left - 0.5) * gap_side, 0.1 * ctx.fps,
                                      mode="nearest")
    pelvis_xz = (over_feet + shift[:, None] * left - plan.hips_back[:, None] * fwd
                 + plan.pelvis_shift + 0.008 * sway_x[:, None] * left
                 + 0.006 * sway_z[:, None] * fwd)
    lo = np.maximum(body_yaw[0], body_yaw[1]) - _MAX_TWIST
    hi = np.minimum(body_yaw[0], body_yaw[1]) + _MAX_TWIST
    mid, room = 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 1.0 * _DEG)
    pelvis_yaw = (mid + room * np.tanh((plan.heading - mid) / room) - 0.25 * lead_left
                  + 1.2 * _DEG * sway_yaw)
    pelvis_pitch = 0.25 * plan.lean[:, 1] + plan.pelvis_tilt[:, 0] + 0.01 * plan.startle
    pelvis_roll = (3.0 * _DEG * (2.0 * w_left - 1.0) + 0.8 * _DEG * sway_roll
                   + plan.pelvis_tilt[:, 1])
    g_pelvis = _ypr(pelvis_yaw, pelvis_pitch, pelvis_roll)

    # Height: standing, minus crouch, bounce, flinch; capped so both legs reach their feet.
    y_want = (rig.stand_y - plan.crouch + plan.bounce - 0.02 * plan.startle
              + 0.002 * breath)
    hip_rel = np.einsum("fij,lj->lfi", g_pelvis, rig.hip_off)  # (2, F, 3)
    caps_hi, caps_lo = [], []
    for f, leg in enumerate(rig.legs):
        hx = pelvis_xz[:, 0] + hip_rel[f, :, 0] - ankles[f, :, 0]
        hz = pelvis_xz[:, 1] + hip_rel[f, :, 2] - ankles[f, :, 2]
        h2 = hx * hx + hz * hz
        # Keep >= 10 degrees of knee flexion: near full extension the knee angle needed for
        # a given hip-ankle distance changes without bound (the IK singularity).
        top = leg.distance(leg.phi_lo + 10.0 * _DEG)
        bottom = leg.d_min + 0.02
        caps_hi.append(ankles[f, :, 1] + np.sqrt(np.maximum(top * top - h2, 0.0))
                       - hip_rel[f, :, 1])
        caps_lo.append(ankles[f, :, 1] + np.sqrt(np.maximum(bottom * bottom - h2, 0.0))
                       - hip_rel[f, :, 1])
    half = int(round(0.08 * ctx.fps))
    cap_hi = _smooth_below(np.minimum(*caps_hi), half)
    cap_lo = -_smooth_below(-np.maximum(*caps_lo), half)
    pelvis_y = _softmax(_softmin(y_want, cap_hi), np.minimum(cap_lo, cap_hi - 0.01))
    root = np.column_stack([pelvis_xz[:, 0], pelvis_y, pelvis_xz[:, 1]])

    rot = np.tile(np.eye(3), (n, NUM_JOINTS, 1, 1))
    rot[:, _PELVIS] = g_pelvis

    # --- legs: hip and knee by IK, ankle keeps the foot flat (pitched only in swing)
    for f, (leg, hip, knee, ankle) in enumerate(zip(
            rig.legs, (_L_HIP, _R_HIP), (_L_KNEE, _R_KNEE), (_L_ANKLE, _R_ANKLE))):
        hip_pos = root + hip_rel[f]
        foot_dir = np.stack([np.sin(foot_yaw[f]), np.zeros(n), np.cos(foot_yaw[f])], -1)
        toe = _normalize(np.einsum("fij,j->fi", _rot(1, foot_yaw[f]),
                                   rig.foot_vec[f] * np.array([1.0, 0.0, 1.0])))
        pole = _normalize(0.5 * foot_dir + 0.5 * toe)
        g_hip, bend = leg.solve(hip_pos, ankles[f], pole)
        g_knee = g_hip @ bend
        g_foot = _rot(1, foot_yaw[f]) @ _rot(0, foot_pitch[f])
        rot[:, hip] = np.swapaxes(g_pelvis, -1, -2) @ g_hip
        rot[:, knee] = bend
        rot[:, ankle] = np.swapaxes(g_knee, -1, -2) @ g_foot

    # --- spine, neck, head
    gaze_rel = plan.gaze_weight * (plan.gaze_yaw - pelvis_yaw)
    gaze_rel = _softclip(gaze_rel + plan.head[:, 0], 85.0 * _DEG)
    twist = 0.3 * gaze_rel + plan.lean[:, 0] + 0.32 * lead_left
    lean = plan.lean[:, 1] + 0.06 * plan.startle + 0.012 * breath
    roll = plan.lean[:, 2] + 0.6 * _DEG * sway_roll - 0.5 * (pelvis_roll - 0.8 * _DEG * sway_roll)
    for j, share in zip(_SPINES, (0.3, 0.35, 0.35)):
        rot[:, j] = _ypr(share * twist, share * lean - (0.5 * pelvis_pitch if j == _SPINE1 else 0),
                         share * roll)
    look_pitch = _softclip(-plan.gaze_weight * plan.gaze_pitch, 40.0 * _DEG)
    head_pitch = (look_pitch + plan.head[:, 1] - 0.55 * (lean + pelvis_pitch)
                  + 0.12 * plan.startle + 2.0 * _DEG * head_noise[:, 1])
    head_yaw = 0.7 * gaze_rel + 2.5 * _DEG * head_noise[:, 0]
    head_roll = plan.head[:, 2] - 0.4 * roll + 1.5 * _DEG * head_noise[:, 2]
    rot[:, _NECK] = _ypr(0.45 * head_yaw, 0.4 * head_pitch, 0.5 * head_roll)
    rot[:, _HEAD] = _ypr(0.55 * head_yaw, 0.6 * head_pitch, 0.5 * head_roll)

    # --- collars and procedural arms (hanging, swinging opposite to the legs, flinching)
    shrug = 1.2 * _DEG * breath + 0.22 * plan.startle + 0.10 * plan.ears
    for f, (collar, shoulder, elbow) in enumerate(
            ((_L_COLLAR, _L_SHOULDER, _L_ELBOW), (_R_COLLAR, _R_SHOULDER, _R_ELBOW))):
        side = _SIDE[f]
        rot[:, collar] = _rot(2, side * shrug)
        swing = -side * 0.9 * lead_left  # the left arm goes forward with the right foot
        abduct = (10.0 * _DEG + 0.2 * plan.startle + plan.arm[f, :, 0]
                  + 1.5 * _DEG * arm_noise[:, 2 * f])
        flex = (swing + 0.15 * plan.startle + plan.arm[f, :, 1]
                + 2.0 * _DEG * arm_noise[:, 2 * f + 1])
        bend = (14.0 * _DEG + 0.5 * np.maximum(flex, 0.0) + 0.5 * plan.startle
                + plan.arm[f, :, 2])
        rot[:, shoulder] = _rot(0, -flex) @ _rot(2, -side * (0.5 * math.pi - abduct))
        rot[:, elbow] = _axis_rotation(rig.arms[f].axis, np.clip(bend, 0.0, 2.4))

    # --- arm goals by IK: hands over the ears, forearms shielding the face
    goal = np.clip(plan.ears + plan.shield, 0.0, 1.0)
    if goal.max() > 0:
        pos, glob = _fk_numpy(rig, rot, root, _R_SHOULDER + 1)
        mix = plan.ears / np.maximum(plan.ears + plan.shield, 1e-9)
        for f, (shoulder, elbow, collar) in enumerate(
                ((_L_SHOULDER, _L_ELBOW, _L_COLLAR), (_R_SHOULDER, _R_ELBOW, _R_COLLAR))):
            side = _SIDE[f]
            ear = np.array([side * 0.115, -0.045, -0.035])
            face = np.array([side * 0.07, 0.05, 0.24])
            local = mix[:, None] * ear + (1.0 - mix[:, None]) * face
            target = pos[:, _HEAD] + np.einsum("fij,fj->fi", glob[:, _HEAD], local)
            pole_local = (mix[:, None] * np.array([side * 0.8, -0.35, 0.45])
                          + (1.0 - mix[:, None]) * np.array([side * 0.6, -0.8, 0.1]))
            pole = np.einsum("fij,fj->fi", glob[:, _SPINE3], pole_local)
            g_upper, bend = rig.arms[f].solve(pos[:, shoulder], target, pole)
            ik_shoulder = np.swapaxes(glob[:, collar], -1, -2) @ g_upper
            rot[:, shoulder] = _blend_rotations(rot[:, shoulder], ik_shoulder, goal)
            rot[:, elbow] = _blend_rotations(rot[:, elbow], bend, goal)

    # --- assemble: axis-angle poses, trans, FK through mospa.body
    poses = np.zeros((n, NUM_SMPLX_JOINTS, 3), dtype=np.float32)
    poses[:, :NUM_JOINTS] = _matrix_to_axis_angle(rot)
    trans = (root - rest[_PELVIS]).astype(np.float32)
    joints_t, glob_t = rig.skeleton.fk_matrices(
        torch.from_numpy(rot), torch.from_numpy(trans.astype(np.float64)), return_global=True)
    joints = joints_t.numpy().astype(np.float32)
    head_rot = glob_t[:, _HEAD].numpy().astype(np.float32)
    sound_source = world_to_local_ssl(ctx.src, glob_t[:, _PELVIS].numpy(),
                                      joints_t[:, _PELVIS].numpy()).astype(np.float32)

    events = dict(plan.events)
    events.update(
        reaction=ctx.reaction,
        genre=ctx.genre.name,
        onset_frame=ctx.frame(ctx.onset),
        reaction_frame=ctx.frame(ctx.t_react),
        latency_s=round(ctx.latency, 4),
        initial_yaw=ctx.yaw0,
        ground_offset=rig.ground,
        steps=[(st.foot, st.lift, st.land) for st in steps],
    )
    return {
        "poses": poses,
        "trans": trans,
        "joints": joints,
        "events": events,
        "contacts": contact.T.copy(),
        "head_pos": joints[:, _HEAD].copy(),
        "head_rot": head_rot,
        "sound_source": sound_source,
    }


# ------------------------------------------------------------------------------ entry point


def generate_motion(rng: np.random.Generator, reaction: str, source_world: Any,
                    sound_info: Mapping[str, Any] | None = None, genre: Any = 1,
                    skeleton: Skeleton | None = None, fps: float = 120, seconds: float = 10.0,
                    *, initial_yaw: float | None = 0.0) -> dict[str, Any]:
    """One sequence of a character reacting to a sound.

    Args:
        rng: numpy Generator; the same seed gives the same motion (one integer is drawn from
            it, so the caller's stream advances the same way for every reaction and genre).
        reaction: one of :data:`REACTIONS`.
        source_world: world position of the source, (3,) or per frame (F, 3).
        sound_info: ``onset_s``, ``offset_s``, ``gain``; ``bpm`` / ``beat_times`` for rhythmic
            sounds; ``event_times`` (discrete bangs); ``envelope`` (F,) loudness per frame.
        genre: 0 dull, 1 neutral, 2 sensitive (or the name, or a :class:`GenreParams`).
        skeleton: the body (default ``Skeleton.default()``).
        fps, seconds: frame rate and length (F = round(fps * seconds)).
        initial_yaw: the body's yaw at frame 0 (radians, 0 faces +z); None draws it from rng.
            The character starts with its pelvis over the origin.

    Returns a dict: ``poses`` (F, 55, 3) float32 SMPL-X axis-angle (joints 25..54 zero),
    ``trans`` (F, 3) float32 (root = rest pelvis + trans), ``joints`` (F, 25, 3) float32 from
    FK, ``contacts`` (F, 2) bool (left, right foot planted), ``head_pos`` (F, 3) and
    ``head_rot`` (F, 3, 3) float32 (the head joint's world pose: render binaural audio in its
    frame), ``sound_source`` (F, 3) float32 (the source in the root's local frame, as SAM's
    npz), and ``events`` (reaction, genre, onset/reaction frames, latency, steps as
    (foot, lift frame, land frame), turn targets and what else the reaction did).
    """
    if reaction not in _BUILDERS:
        raise ValueError(f"unknown reaction {reaction!r}; reactions are {REACTIONS}")
    skeleton = Skeleton.default() if skeleton is None else skeleton
    local = np.random.default_rng(int(rng.integers(0, 2**63 - 1)))
    ctx = _Context(local, reaction, source_world, sound_info, genre, _rig(skeleton), fps,
                   seconds, initial_yaw)
    plan = _Plan(ctx)
    _BUILDERS[reaction](ctx, plan)
    return _solve(ctx, plan)


def facing_yaw(joints: np.ndarray) -> np.ndarray:
    """Yaw (radians) of the horizontal facing direction cross(hip_l - hip_r, up) per frame."""
    across = joints[..., _L_HIP, :] - joints[..., _R_HIP, :]
    # cross(across, up) with up = +y: (-across_z, 0, across_x)
    return np.arctan2(-across[..., 2], across[..., 0])


__all__ = [
    "REACTIONS",
    "TAGS",
    "GenreParams",
    "GENRE_PARAMS",
    "Situation",
    "ReactionRule",
    "REACTION_TABLE",
    "NEAR_M",
    "FAR_M",
    "LOUD_DB",
    "QUIET_DB",
    "BEHIND_DEG",
    "describe_situation",
    "reaction_rule",
    "choose_reaction",
    "generate_motion",
    "facing_yaw",
]
