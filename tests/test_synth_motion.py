"""mospa.synth.choreography: the synthetic listener's motion.

Checked against independent computations (FK through mospa.body, facing and local SSL written
out here), on behaviour (turning to the source, fleeing, approaching, tempo, genres) and on
motion quality (planted feet, ground contact, joint limits, smoothness).
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np
import pytest
import torch

from mospa.body.joints import FOOT_JOINTS, JOINT_NAMES
from mospa.body.skeleton import Skeleton
from mospa.synth import choreography as R
from mospa.synth.choreography import (
    GENRE_PARAMS,
    REACTION_TABLE,
    REACTIONS,
    choose_reaction,
    describe_situation,
    generate_motion,
)

FPS = 120
FRAMES = 1200
SKELETON = Skeleton.default()
L_HIP, R_HIP = JOINT_NAMES.index("left_hip"), JOINT_NAMES.index("right_hip")
HEAD = JOINT_NAMES.index("head")
L_EYE, R_EYE = JOINT_NAMES.index("left_eye"), JOINT_NAMES.index("right_eye")
L_KNEE, R_KNEE = JOINT_NAMES.index("left_knee"), JOINT_NAMES.index("right_knee")
L_ELBOW, R_ELBOW = JOINT_NAMES.index("left_elbow"), JOINT_NAMES.index("right_elbow")
L_WRIST, R_WRIST = JOINT_NAMES.index("left_wrist"), JOINT_NAMES.index("right_wrist")
L_ANKLE, R_ANKLE = JOINT_NAMES.index("left_ankle"), JOINT_NAMES.index("right_ankle")
TOES = (JOINT_NAMES.index("left_foot"), JOINT_NAMES.index("right_foot"))


def _info(bpm: float = 120.0, onset: float = 1.0, offset: float = 8.0) -> dict:
    return {"onset_s": onset, "offset_s": offset, "gain": 0.5, "bpm": bpm,
            "beat_times": [float(b) for b in np.arange(onset, offset, 60.0 / bpm)]}


def source(az_deg: float, dist: float = 3.0, height: float = 1.2) -> np.ndarray:
    """A world position at azimuth ``az_deg`` (positive to the left of the rest body)."""
    a = math.radians(az_deg)
    return np.array([dist * math.sin(a), height, dist * math.cos(a)])


@functools.lru_cache(maxsize=None)
def motion(reaction: str, az: float = 60.0, genre: int = 1, seed: int = 0, dist: float = 3.0,
           bpm: float = 120.0) -> dict:
    return generate_motion(np.random.default_rng(seed), reaction, source(az, dist),
                           _info(bpm), genre, SKELETON)


def wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def facing(joints: np.ndarray) -> np.ndarray:
    """Yaw of the horizontal part of cross(hip_l - hip_r, up), written out independently."""
    across = joints[..., L_HIP, :] - joints[..., R_HIP, :]
    fwd = np.cross(across, np.array([0.0, 1.0, 0.0]))
    return np.arctan2(fwd[..., 0], fwd[..., 2])


def yaw_to(joints: np.ndarray, target: np.ndarray) -> np.ndarray:
    d = target[..., [0, 2]] - joints[..., 0, [0, 2]]
    return np.arctan2(d[..., 0], d[..., 1])


def head_yaw(joints: np.ndarray) -> np.ndarray:
    eyes = 0.5 * (joints[:, L_EYE] + joints[:, R_EYE]) - joints[:, HEAD]
    return np.arctan2(eyes[:, 0], eyes[:, 2])


def joint_travel(out: dict) -> float:
    j = out["joints"].astype(np.float64)
    start = out["events"]["onset_frame"]
    return float(np.linalg.norm(np.diff(j[start:], axis=0), axis=-1).sum())


def motion_onset_s(out: dict, threshold: float = 0.02) -> float:
    """Seconds after the sound onset until the mean joint displacement exceeds 2 cm."""
    j = out["joints"].astype(np.float64)
    start = out["events"]["onset_frame"]
    moved = np.linalg.norm(j[start:] - j[start], axis=-1).mean(-1) > threshold
    assert moved.any()
    return float(np.argmax(moved)) / FPS


def max_acceleration(joints: np.ndarray) -> float:
    j = joints.astype(np.float64)
    return float((np.linalg.norm(j[2:] - 2 * j[1:-1] + j[:-2], axis=-1) * FPS * FPS).max())


# ------------------------------------------------------------------------------ tables


def test_genre_params_are_ordered():
    dull, neutral, sensitive = GENRE_PARAMS
    assert [g.name for g in GENRE_PARAMS] == ["dull", "neutral", "sensitive"]
    assert dull.latency_s > neutral.latency_s > sensitive.latency_s > 0
    assert dull.amplitude < neutral.amplitude < sensitive.amplitude
    assert dull.speed < neutral.speed < sensitive.speed


def test_reaction_table_rows_are_valid():
    assert REACTION_TABLE[-1].matches(describe_situation({}, 2.0, 0.5))  # catch-all last
    for rule in REACTION_TABLE:
        assert rule.situation
        assert rule.weights and all(name in REACTIONS for name, _ in rule.weights)
        assert all(w > 0 for _, w in rule.weights)
        assert set(rule.tags) <= set(R.TAGS)


def _choices(tags, distance, loudness, azimuth=None, n=300):
    rng = np.random.default_rng(0)
    return [choose_reaction(tags, distance, loudness, rng, azimuth_deg=azimuth) for _ in range(n)]


def test_choose_reaction_follows_the_table():
    near, loud = 1.5, 0.6
    dance = _choices({"rhythmic": True, "pleasant": True}, 2.0, 0.4)
    assert dance.count("dance") > 0.7 * len(dance) and set(dance) <= {"dance", "approach"}
    assert set(_choices({"loud_sudden": True}, near, loud)) == {"crouch", "flee", "cover_ears"}
    assert set(_choices({"loud_sudden": True}, 5.0, loud, azimuth=20)) == {"turn", "look_around"}
    assert set(_choices({"alarming": True}, near, loud)) == {"cover_ears", "flee"}
    assert set(_choices({"alarming": True}, 5.0, 0.3)) == {"turn", "flee"}
    assert set(_choices({"pleasant": True}, 3.0, 0.3)) == {"approach", "turn"}
    quiet = _choices({"rhythmic": True}, 8.0, 0.03)
    assert quiet.count("idle") > 0.6 * len(quiet)
    behind = _choices({}, 3.0, 0.3, azimuth=160)
    assert set(behind) == {"look_around", "turn"} and behind.count("look_around") > 150
    # The situation flags themselves
    s = describe_situation({"alarming": True}, 8.0, 0.03, azimuth_deg=-170)
    assert s.far and s.quiet and s.behind and not s.near and not s.loud and not s.ambiguous


def test_choose_reaction_accepts_sound_classes_and_is_deterministic():
    from mospa.synth import sounds
    for name, sc in sounds.SOUND_CLASSES.items():
        a = _choices(sc, 2.0, 0.5, azimuth=30, n=20)
        b = _choices(sc.tags, 2.0, 0.5, azimuth=30, n=20)
        c = _choices({"tags": sc.tags}, 2.0, 0.5, azimuth=30, n=20)  # a clip-info dict
        assert a == b == c, name
        assert set(a) <= set(REACTIONS)
    rng = np.random.default_rng(5)
    choose_reaction(["loud_sudden"], 1.0, 0.7, rng)
    probe = np.random.default_rng(5)
    probe.random()
    assert rng.random() == probe.random()  # exactly one draw


# ------------------------------------------------------------------------------ outputs


def test_rest_pose_faces_plus_z():
    joints = SKELETON.fk(torch.zeros(1, 55, 3), torch.zeros(1, 3)).numpy()
    assert abs(facing(joints)[0]) < 1e-6  # cross(hip_l - hip_r, up) is +z at rest
    across = joints[0, L_HIP] - joints[0, R_HIP]
    assert np.cross([0.0, 1.0, 0.0], across)[2] < 0  # the other order points backward


@pytest.mark.parametrize("reaction", REACTIONS)
def test_shapes_dtypes_and_fk(reaction):
    out = motion(reaction)
    poses, trans, joints = out["poses"], out["trans"], out["joints"]
    assert poses.shape == (FRAMES, 55, 3) and poses.dtype == np.float32
    assert trans.shape == (FRAMES, 3) and trans.dtype == np.float32
    assert joints.shape == (FRAMES, 25, 3) and joints.dtype == np.float32
    assert out["contacts"].shape == (FRAMES, 2) and out["contacts"].dtype == bool
    assert out["head_rot"].shape == (FRAMES, 3, 3) and out["sound_source"].shape == (FRAMES, 3)
    assert np.all(poses[:, 25:] == 0)
    assert np.isfinite(poses).all() and np.isfinite(joints).all()
    # The stored poses reproduce the returned joints through mospa.body FK.
    fk = SKELETON.fk(torch.from_numpy(poses).double(), torch.from_numpy(trans).double()).numpy()
    np.testing.assert_allclose(fk, joints, atol=1e-4)
    np.testing.assert_allclose(joints[:, 0], SKELETON.rest_joints.numpy()[0] + trans, atol=1e-5)
    ev = out["events"]
    assert ev["reaction"] == reaction and ev["genre"] == "neutral"
    assert ev["reaction_frame"] >= ev["onset_frame"] == FPS
    # SSL in the root frame, as SAM stores it: R_root^T (s - p_root).
    rot = SKELETON.fk(torch.from_numpy(poses).double(), torch.from_numpy(trans).double(),
                      return_global=True)[1][:, 0].numpy()
    local = np.einsum("fji,fj->fi", rot, source(60.0) - joints[:, 0])
    np.testing.assert_allclose(out["sound_source"], local, atol=1e-4)


def test_starts_at_origin_facing_plus_z_on_the_ground():
    out = motion("idle")
    j = out["joints"]
    assert np.abs(j[0, 0, [0, 2]]).max() < 0.02
    assert abs(math.degrees(facing(j[:1])[0])) < 3.0
    assert abs(j[0, list(FOOT_JOINTS), 1].min()) < 1e-3


def test_deterministic_for_a_seed():
    a = generate_motion(np.random.default_rng(3), "flee", source(40), _info(), 2, SKELETON)
    b = generate_motion(np.random.default_rng(3), "flee", source(40), _info(), 2, SKELETON)
    c = generate_motion(np.random.default_rng(4), "flee", source(40), _info(), 2, SKELETON)
    for key in ("poses", "trans", "joints"):
        np.testing.assert_array_equal(a[key], b[key])
    assert a["events"] == b["events"]
    assert not np.array_equal(a["poses"], c["poses"])


def test_rejects_bad_input():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="unknown reaction"):
        generate_motion(rng, "panic", source(0), _info(), 1, SKELETON)
    with pytest.raises(ValueError, match="source_world"):
        generate_motion(rng, "turn", np.zeros((10, 3)), _info(), 1, SKELETON)
    with pytest.raises(ValueError, match="genre"):
        generate_motion(rng, "turn", source(0), _info(), 3, SKELETON)


# ------------------------------------------------------------------------------ behaviour


@pytest.mark.parametrize("genre", [1, 2])
@pytest.mark.parametrize("az", [-150, -90, -45, 45, 90, 150])
def test_turn_faces_the_source(az, genre):
    out = motion("turn", az, genre)
    j = out["joints"]
    assert abs(math.degrees(facing(j[:1])[0])) < 5.0
    err = math.degrees(float(wrap(facing(j[-1:]) - yaw_to(j[-1:], source(az)))[0]))
    assert abs(err) < 20.0, f"az {az} genre {genre}: facing error {err:.1f} deg"
    if abs(az) > 60:
        assert len(out["events"]["steps"]) >= 2  # it stepped round, not pivoted on the spot


def test_turn_with_random_initial_yaw_uses_world_positions():
    for seed in range(4):
        out = generate_motion(np.random.default_rng(seed), "turn", source(100), _info(), 1,
                              SKELETON, initial_yaw=None)
        j = out["joints"]
        assert abs(float(wrap(facing(j[:1])[0] - out["events"]["initial_yaw"]))) < math.radians(5)
        err = float(wrap(facing(j[-1:]) - yaw_to(j[-1:], source(100)))[0])
        assert abs(math.degrees(err)) < 20.0


def test_head_leads_the_torso():
    out = motion("turn", 120, 1)
    j = out["joints"]
    target = yaw_to(j, source(120))
    head_on = np.abs(wrap(head_yaw(j) - target)) < math.radians(20)
    body_on = np.abs(wrap(facing(j) - target)) < math.radians(20)
    assert head_on.any() and body_on.any()
    assert np.argmax(head_on) + 0.2 * FPS < np.argmax(body_on)


def test_moving_source_is_tracked():
    t = np.arange(FRAMES) / FPS
    path = np.stack([-4.0 + 0.8 * t, np.full(FRAMES, 1.2), np.full(FRAMES, 2.5)], -1)
    out = generate_motion(np.random.default_rng(1), "turn", path, _info(), 2, SKELETON)
    assert len(out["events"]["turns"]) >= 2
    j = out["joints"]
    err = np.abs(wrap(facing(j) - yaw_to(j, path)))
    assert math.degrees(err[-1]) < 40.0
    assert math.degrees(err[400:].mean()) < 35.0


@pytest.mark.parametrize("az", [0, 90, 180])
def test_flee_moves_away_and_approach_moves_closer(az):
    for reaction, sign in (("flee", 1.0), ("approach", -1.0)):
        out = motion(reaction, az, 1, dist=4.0)
        j = out["joints"]
        s = source(az, 4.0)
        start = np.linalg.norm(j[out["events"]["onset_frame"], 0, [0, 2]] - s[[0, 2]])
        end = np.linalg.norm(j[-1, 0, [0, 2]] - s[[0, 2]])
        assert sign * (end - start) > (1.0 if reaction == "flee" else 0.5), (reaction, az)


@pytest.mark.parametrize("reaction", ["flee", "crouch", "cover_ears", "dance", "turn"])
def test_genre_orders_amplitude_and_latency(reaction):
    outs = [motion(reaction, 110, g, seed=7, dist=4.0) for g in range(3)]
    travel = [joint_travel(o) for o in outs]
    assert travel[0] < travel[1] < travel[2], travel
    onset = [motion_onset_s(o) for o in outs]
    assert onset[0] > onset[1] > onset[2], onset
    if reaction == "flee":
        disp = [np.linalg.norm(o["joints"][-1, 0, [0, 2]] - o["joints"][0, 0, [0, 2]])
                for o in outs]
        assert disp[0] < disp[1] < disp[2], disp
    if reaction == "crouch":
        depth = [o["joints"][0, 0, 1] - o["joints"][:, 0, 1].min() for o in outs]
        assert depth[0] < depth[1] < depth[2], depth


@pytest.mark.parametrize("bpm", [90.0, 120.0, 140.0])
def test_dance_bounces_to_the_beat(bpm):
    for genre in (0, 2):
        out = motion("dance", 30, genre, bpm=bpm)
        first, last = out["events"]["dance_frames"]
        y = out["joints"][first + FPS: last, 0, 1].astype(np.float64)
        y = (y - y.mean()) * np.hanning(len(y))
        spec = np.abs(np.fft.rfft(y, 16384))
        freq = np.fft.rfftfreq(16384, 1.0 / FPS)
        band = (freq > 0.4) & (freq < 6.0)
        peak = freq[band][np.argmax(spec[band])] * 60.0
        assert min(abs(peak / bpm - 1.0), abs(peak / (2 * bpm) - 1.0)) < 0.05, (bpm, genre, peak)
    # The stepping dancer lands a foot on (about) every beat.
    lands = [land for _, _, land in out["events"]["steps"] if first <= land < last]
    rate = len(lands) / ((last - first) / FPS) * 60.0
    assert abs(rate / bpm - 1.0) < 0.15


def test_crouch_bends_the_knees_and_cover_ears_reaches_the_head():
    out = motion("crouch", 60, 1)
    j, p = out["joints"], out["poses"]
    assert j[0, 0, 1] - j[:, 0, 1].min() > 0.15
    assert np.degrees(p[:, [L_KNEE, R_KNEE], 0].max()) > 60.0
    out = motion("cover_ears", 60, 1)
    on, off = out["events"]["hands_on_ears"]
    j = out["joints"][on:off]
    for wrist in (L_WRIST, R_WRIST):
        assert np.linalg.norm(j[:, wrist] - j[:, HEAD], axis=-1).max() < 0.16


def test_walking_gait_alternates_feet_and_swings_arms():
    out = motion("flee", 180, 1, dist=4.0)
    steps = out["events"]["steps"]
    feet = [f for f, _, _ in steps]
    assert len(steps) >= 5
    assert sum(a != b for a, b in zip(feet, feet[1:])) >= len(feet) - 2  # alternating
    contacts = out["contacts"]
    assert contacts.any(axis=1).all()  # never both feet in the air
    j = out["joints"].astype(np.float64)
    fwd = np.stack([np.sin(facing(j)), np.cos(facing(j))], -1)
    legs = ((j[:, L_ANKLE, [0, 2]] - j[:, R_ANKLE, [0, 2]]) * fwd).sum(-1)
    arms = ((j[:, L_WRIST, [0, 2]] - j[:, R_WRIST, [0, 2]]) * fwd).sum(-1)
    walking = np.abs(legs) > 0.15
    assert walking.sum() > FPS
    assert np.corrcoef(legs[walking], arms[walking])[0, 1] < -0.5  # arms opposite to legs


def test_idle_is_never_frozen():
    j = motion("idle")["joints"].astype(np.float64)
    speed = np.linalg.norm(np.diff(j, axis=0), axis=-1).sum(-1) * FPS
    assert speed.min() > 1e-3  # something always moves
    assert np.ptp(j[:, HEAD], axis=0).max() > 0.005  # visible sway
    assert np.ptp(j[:, 0], axis=0).max() < 0.1  # but it stays where it is


# ------------------------------------------------------------------------------ quality

QUALITY_CASES = [(r, az, g) for r in REACTIONS for az, g in ((60, 0), (-150, 1), (180, 2))]


@pytest.mark.parametrize("reaction,az,genre", QUALITY_CASES)
def test_feet_planted_on_the_ground(reaction, az, genre):
    out = motion(reaction, az, genre, dist=4.0)
    j = out["joints"].astype(np.float64)
    # Every frame the lowest foot joint touches the ground (no floating, no penetration).
    lowest = j[:, list(FOOT_JOINTS), 1].min(-1)
    assert lowest.min() > -0.01 and lowest.max() < 0.03
    assert np.abs(lowest).max() < 0.002
    # A foot the generator calls planted does not move at all.
    for f, toe in enumerate(TOES):
        both = out["contacts"][1:, f] & out["contacts"][:-1, f]
        step = np.linalg.norm(np.diff(j[:, toe], axis=0), axis=-1)[both]
        assert step.max(initial=0.0) < 1e-4
    # Geometric check, blind to the labels: toe within 1.5 cm of the ground = in contact.
    for toe in TOES:
        h = j[:, toe, 1]
        low = (h[1:] < 0.015) & (h[:-1] < 0.015)
        v = np.linalg.norm(np.diff(j[:, toe][:, [0, 2]], axis=0), axis=-1) * FPS
        # Only the instants of lift-off and touch-down (toe still below 1.5 cm) move at all:
        # measured worst cases 0.2 cm/s mean, 0.75 % of frames above 10 cm/s, 24 cm/s max.
        assert v[low].mean() < 0.01  # m/s
        assert (v[low] > 0.10).mean() < 0.02
        assert v[low].max() < 0.5
        edges = np.diff(np.concatenate([[0], (h < 0.015).astype(int), [0]]))
        for start, stop in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
            drift = np.linalg.norm(j[stop - 1, toe, [0, 2]] - j[start, toe, [0, 2]])
            assert drift < 0.01  # per contact phase


@pytest.mark.parametrize("reaction,az,genre", QUALITY_CASES)
def test_joint_limits(reaction, az, genre):
    p = motion(reaction, az, genre, dist=4.0)["poses"].astype(np.float64)
    angles = np.degrees(np.linalg.norm(p[:, 1:25], axis=-1))
    assert angles.max() < 150.0, JOINT_NAMES[1 + int(angles.max(0).argmax())]
    knees = p[:, [L_KNEE, R_KNEE]]
    assert knees[..., 0].min() > -1e-4  # knees only flex (about their x hinge) ...
    assert np.abs(knees[..., 1:]).max() < 1e-4  # ... and nothing else
    assert np.degrees(knees[..., 0].max()) < 135.0
    elbows = p[:, [L_ELBOW, R_ELBOW]]
    assert elbows[:, 0, 1].max() < 1e-4 and elbows[:, 1, 1].min() > -1e-4  # flex only
    assert np.abs(elbows[..., [0, 2]]).max() < 1e-4
    hips = np.degrees(np.linalg.norm(p[:, [1, 2]], axis=-1))
    assert hips.max() < 125.0


@pytest.mark.parametrize("reaction,az,genre", QUALITY_CASES)
def test_smooth(reaction, az, genre):
    j = motion(reaction, az, genre, dist=4.0)["joints"]
    assert max_acceleration(j) < 200.0  # m/s^2; a 1.5 cm jump in one frame is 216
    speed = np.linalg.norm(np.diff(j.astype(np.float64), axis=0), axis=-1) * FPS
    assert speed.max() < 10.0
    root_acc = max_acceleration(j[:, :1])
    assert root_acc < 20.0  # the pelvis: about 2 g


def test_smoothness_check_catches_a_jump():
    j = motion("turn", 60, 1)["joints"].copy()
    assert max_acceleration(j) < 200.0
    j[600:, 20] += np.float32(0.015)
    assert max_acceleration(j) > 200.0


def test_generation_speed():
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for k in range(16):
        generate_motion(rng, REACTIONS[k % len(REACTIONS)], source(37.0 * k), _info(), k % 3,
                        SKELETON)
    per = (time.perf_counter() - start) / 16
    assert per < 0.25, f"{per * 1000:.0f} ms per sequence"
