"""mospa.media.export and ``mospa export``: files re-read with independent parsers (bvh, numpy,
json) and rotations rebuilt with scipy, then put through our FK."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from bvh import Bvh
from scipy.spatial.transform import Rotation

from mospa.body.joints import JOINT_NAMES, PARENTS
from mospa.body.skeleton import Skeleton
from mospa.cli import main
from mospa.data.motion import sam_to_vector
from mospa.media import MediaError, export_bvh, export_json, export_motion, export_smplx
from mospa.media.export import EULER_ORDERS, euler_from_matrix, matrix_from_euler
from mospa.generation.sample import write_motion_npz


def random_motion(frames: int = 16, seed: int = 0, joints: int = 55):
    """Axis-angle poses (T, joints, 3) with large root turns, trans (T, 3)."""
    rng = np.random.default_rng(seed)
    poses = 0.4 * rng.standard_normal((frames, joints, 3))
    poses[:, 0] = Rotation.random(frames, random_state=seed).as_rotvec()  # any root orientation
    trans = np.cumsum(0.05 * rng.standard_normal((frames, 3)), axis=0) + [0.0, 1.2, 0.0]
    return poses, trans


def scipy_fk(skeleton: Skeleton, rotmats: np.ndarray, trans: np.ndarray) -> np.ndarray:
    return skeleton.fk_matrices(torch.from_numpy(rotmats), torch.from_numpy(trans)).numpy()


def reference_joints(poses, trans, skeleton=None):
    """FK of axis-angle poses, the rotations built by scipy."""
    skeleton = skeleton or Skeleton.default()
    mats = Rotation.from_rotvec(poses[:, :25].reshape(-1, 3)).as_matrix().reshape(len(poses), 25, 3, 3)
    return scipy_fk(skeleton, mats, trans)


def write_sam_npz(path, poses, trans, fps=None, ssl=None):
    extra = {} if fps is None else {"mocap_frame_rate": np.float64(fps)}
    if ssl is not None:
        extra["sound_source"] = ssl
    np.savez(path, poses=poses, trans=trans, betas=np.zeros(300), **extra)
    return path


# ---------------------------------------------------------------------- Euler
ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


@pytest.mark.parametrize("order", ORDERS)
def test_euler_angles_agree_with_scipy(order):
    mats = Rotation.random(500, random_state=1).as_matrix()
    ours = euler_from_matrix(mats, order)
    theirs = Rotation.from_matrix(mats).as_euler(order)  # upper case: intrinsic, R = R_I R_J R_K
    assert np.allclose(ours, theirs, atol=1e-10)
    assert np.allclose(Rotation.from_euler(order, ours).as_matrix(), mats, atol=1e-12)
    assert np.allclose(matrix_from_euler(theirs, order), mats, atol=1e-12)


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("middle", [90.0, -90.0])
def test_euler_angles_at_gimbal_lock_still_rebuild_the_matrix(order, middle):
    mats = Rotation.from_euler(order, [[30.0, middle, -50.0], [-120.0, middle, 10.0]], degrees=True).as_matrix()
    ours = euler_from_matrix(mats, order)
    assert np.allclose(Rotation.from_euler(order, ours).as_matrix(), mats, atol=1e-9)


def test_bvh_euler_orders_keep_the_least_used_axis_in_the_middle():
    assert EULER_ORDERS[0] == "ZXY"  # the root: heading (Y) never in the middle
    assert EULER_ORDERS[JOINT_NAMES.index("left_knee")] == "ZYX"  # knees bend about X
    assert EULER_ORDERS[JOINT_NAMES.index("right_elbow")] == "ZXY"  # elbows bend about Y


# ---------------------------------------------------------------------- BVH
def parse_bvh(text: str):
    """Joint names, parents (in our order), offsets and per-frame rotations/positions via `bvh`."""
    doc = Bvh(text)
    names = doc.get_joints_names()
    rest = {}
    parents = {}
    for name in names:
        parent = doc.joint_parent(name)
        parents[name] = parent.name if parent is not None else None
        offset = np.array(doc.joint_offset(name))
        rest[name] = offset + (rest[parents[name]] if parent is not None else 0.0)
    frames = doc.nframes
    rot = np.zeros((frames, 25, 3, 3))
    for name in names:
        j = JOINT_NAMES.index(name)
        channels = doc.joint_channels(name)[-3:]  # e.g. Zrotation Xrotation Yrotation
        assert all(c.endswith("rotation") for c in channels)
        order = "".join(c[0] for c in channels)
        angles = np.array(doc.frames_joint_channels(name, channels))
        rot[:, j] = Rotation.from_euler(order, angles, degrees=True).as_matrix()
    root = np.array(doc.frames_joint_channels(names[0], ["Xposition", "Yposition", "Zposition"]))
    rest_arr = np.stack([rest[n] for n in JOINT_NAMES])
    par = [-1 if parents[n] is None else JOINT_NAMES.index(parents[n]) for n in JOINT_NAMES]
    return doc, names, par, rest_arr, rot, root


def test_bvh_round_trip_through_the_bvh_parser_and_our_fk(tmp_path):
    poses, trans = random_motion(20)
    skeleton = Skeleton.default()
    ref = reference_joints(poses, trans, skeleton)
    rotmats = Rotation.from_rotvec(poses[:, :25].reshape(-1, 3)).as_matrix().reshape(20, 25, 3, 3)
    out = export_bvh(rotmats, trans, tmp_path / "m.bvh")
    doc, names, par, rest, rot, root = parse_bvh(out.read_text())
    assert sorted(names) == sorted(JOINT_NAMES) and names[0] == "pelvis"
    assert par == list(PARENTS)
    assert doc.nframes == 20 and doc.frame_time == pytest.approx(1 / 30, abs=1e-7)
    assert "Frame Time: 0.0333333" in out.read_text()
    assert doc.joint_channels("pelvis") == ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation",
                                            "Yrotation"]
    assert doc.joint_channels("left_knee") == ["Zrotation", "Yrotation", "Xrotation"]
    assert doc.joint_offset("pelvis") == (0.0, 0.0, 0.0)
    # offsets are the skeleton's bones (metres)
    bones = skeleton.rest_joints.numpy()
    assert np.allclose(rest[1:] - rest[0], bones[1:] - bones[0], atol=1e-6)
    # the file's rotations through OUR FK on the file's skeleton give the original joints
    joints = scipy_fk(Skeleton(rest), rot, root)
    assert np.abs(joints - ref).max() < 1e-4


def test_bvh_in_centimetres_scales_offsets_and_positions(tmp_path):
    poses, trans = random_motion(4, seed=2)
    rotmats = Rotation.from_rotvec(poses[:, :25].reshape(-1, 3)).as_matrix().reshape(4, 25, 3, 3)
    m = parse_bvh(export_bvh(rotmats, trans, tmp_path / "m.bvh").read_text())
    cm = parse_bvh(export_bvh(rotmats, trans, tmp_path / "cm.bvh", units="cm").read_text())
    assert np.allclose(cm[3], 100 * m[3], atol=1e-4) and np.allclose(cm[5], 100 * m[5], atol=1e-4)
    assert np.allclose(cm[4], m[4], atol=1e-6)
    ref = reference_joints(poses, trans)
    assert np.abs(scipy_fk(Skeleton(cm[3] / 100), cm[4], cm[5] / 100) - ref).max() < 1e-4


def test_bvh_angles_are_continuous_when_turning_round_and_bending_deeply(tmp_path):
    t = np.linspace(0, 1, 60)
    poses = np.zeros((60, 25, 3))
    poses[:, 0, 1] = ((4 * np.pi * t + np.pi) % (2 * np.pi)) - np.pi  # yaw spinning round twice
    knee, elbow = JOINT_NAMES.index("left_knee"), JOINT_NAMES.index("left_elbow")
    poses[:, knee, 0] = np.radians(150) * t  # a deep knee bend about X
    poses[:, elbow, 1] = np.radians(150) * t  # an elbow bend about Y
    rotmats = Rotation.from_rotvec(poses.reshape(-1, 3)).as_matrix().reshape(60, 25, 3, 3)
    doc = Bvh(export_bvh(rotmats, np.zeros((60, 3)), tmp_path / "spin.bvh").read_text())
    for name in ("pelvis", "left_knee", "left_elbow"):
        angles = np.array(doc.frames_joint_channels(name, doc.joint_channels(name)[-3:]))
        assert np.abs(np.diff(angles, axis=0)).max() < 20, name  # no 180- or 360-degree jumps
    yaw = np.array(doc.frames_joint_channels("pelvis", ["Yrotation"]))[:, 0]
    assert np.ptp(yaw) > 700  # and it does turn round twice
    knee_x = np.array(doc.frames_joint_channels("left_knee", ["Xrotation"]))[:, 0]
    assert knee_x[-1] == pytest.approx(150.0, abs=1e-4)


def test_bvh_from_a_sam_file_at_120_fps_and_from_a_300d_npy(tmp_path):
    poses, trans = random_motion(32, seed=3)
    path = write_sam_npz(tmp_path / "0012301.npz", poses.astype(np.float32), trans.astype(np.float32))
    out = export_motion(path, tmp_path / "a.bvh", "bvh")
    doc, _, _, rest, rot, root = parse_bvh(out.read_text())
    assert doc.nframes == 8  # SAM's 120 fps -> every 4th frame
    ref = reference_joints(poses[::4].astype(np.float32).astype(np.float64),
                           trans[::4].astype(np.float32).astype(np.float64))
    assert np.abs(scipy_fk(Skeleton(rest), rot, root) - ref).max() < 1e-4

    vec = sam_to_vector(poses, trans, Skeleton.default(), src_fps=30)
    np.save(tmp_path / "m.npy", vec)
    doc, _, _, rest, rot, root = parse_bvh(export_motion(tmp_path / "m.npy", tmp_path / "b.bvh", "bvh").read_text())
    assert doc.nframes == 32
    assert np.abs(scipy_fk(Skeleton(rest), rot, root) - vec[:, :75].reshape(32, 25, 3)).max() < 1e-4


# ---------------------------------------------------------------------- SMPL-X
def test_smplx_npz_has_the_blender_addon_keys_and_round_trips(tmp_path):
    poses, trans = random_motion(40, seed=4)
    path = write_sam_npz(tmp_path / "in.npz", poses, trans, fps=30)
    out = export_motion(path, tmp_path / "out.npz", "smplx")
    with np.load(out, allow_pickle=False) as z:  # the add-on loads without pickles
        data = {k: z[k] for k in z.files}
    for key in ("poses", "trans", "betas", "gender", "mocap_frame_rate"):
        assert key in data
    assert data["poses"].shape == (40, 165) and data["poses"].dtype == np.float64
    assert data["trans"].shape == (40, 3) and data["trans"].dtype == np.float64
    assert data["betas"].dtype == np.float64 and data["betas"].ndim == 1
    assert str(data["gender"]) == "neutral" and data["gender"].dtype.kind == "U"
    assert int(data["mocap_frame_rate"]) == 30 and int(data["mocap_framerate"]) == 30
    assert data["mocap_time_length"] == pytest.approx(40 / 30)
    # every joint's rotation is the input's (axis-angle may differ by 2 pi, the matrix may not)
    got = Rotation.from_rotvec(data["poses"].reshape(-1, 3)).as_matrix()
    want = Rotation.from_rotvec(poses.reshape(-1, 3)).as_matrix()
    assert np.allclose(got, want, atol=1e-8)  # the finger joints too (passed through)
    assert np.allclose(data["trans"], trans)
    joints = reference_joints(data["poses"].reshape(40, 55, 3), data["trans"])
    assert np.abs(joints - reference_joints(poses, trans)).max() < 1e-6
    assert np.allclose(data["pose_body"], data["poses"][:, 3:66])
    assert np.allclose(data["root_orient"], data["poses"][:, :3])


def test_smplx_from_300d_motion_zeroes_hands_and_matches_fk(tmp_path):
    poses, trans = random_motion(12, seed=5, joints=25)
    vec = sam_to_vector(poses, trans, Skeleton.default(), src_fps=30)
    np.savez(tmp_path / "m.npz", motion=vec)
    out = export_smplx(*_rot_trans(poses, trans), tmp_path / "direct.npz")
    via_file = export_motion(tmp_path / "m.npz", tmp_path / "file.npz", "smplx")
    for p in (out, via_file):
        with np.load(p) as z:
            assert not z["poses"][:, 75:].any()  # no hands in a 25-joint motion
            joints = reference_joints(z["poses"].reshape(12, 55, 3), z["trans"])
        assert np.abs(joints - vec[:, :75].reshape(12, 25, 3)).max() < 1e-5


def _rot_trans(poses, trans):
    return Rotation.from_rotvec(poses[:, :25].reshape(-1, 3)).as_matrix().reshape(len(poses), 25, 3, 3), trans


# ---------------------------------------------------------------------- JSON
def test_json_round_trip_equals_fk_joints_to_five_decimals(tmp_path):
    poses, trans = random_motion(24, seed=6)
    ssl = np.tile([0.3, 0.1, 2.0], (24, 1))
    path = write_sam_npz(tmp_path / "in.npz", poses, trans, fps=30, ssl=ssl)
    doc = json.loads(export_motion(path, tmp_path / "j.json", "json").read_text())
    assert doc["fps"] == 30 and doc["joints"] == list(JOINT_NAMES) and doc["parents"] == list(PARENTS)
    frames = np.array(doc["frames"])
    ref = reference_joints(poses, trans)
    assert frames.shape == (24, 25, 3)
    assert np.abs(frames - ref).max() <= 0.5e-5 + 1e-9
    world = Rotation.from_rotvec(poses[:, 0]).apply(ssl) + ref[:, 0]
    assert np.abs(np.array(doc["source"]) - world).max() <= 0.5e-5 + 1e-9

    out = export_json(ref, tmp_path / "plain.json")
    plain = json.loads(out.read_text())
    assert "source" not in plain and np.abs(np.array(plain["frames"]) - ref).max() <= 0.5e-5 + 1e-9


# ---------------------------------------------------------------------- errors and CLI
def test_bad_inputs_raise_media_error_naming_the_file(tmp_path):
    np.savez(tmp_path / "joints_only.npz", joints=np.zeros((5, 25, 3)))
    with pytest.raises(MediaError, match=r"joints_only\.npz.*rotations"):
        export_motion(tmp_path / "joints_only.npz", tmp_path / "x.bvh", "bvh")
    assert export_motion(tmp_path / "joints_only.npz", tmp_path / "x.json", "json").is_file()
    with pytest.raises(MediaError, match="absent.npz"):
        export_motion(tmp_path / "absent.npz", tmp_path / "x.bvh", "bvh")
    with pytest.raises(MediaError, match="fbx"):
        export_motion(tmp_path / "joints_only.npz", tmp_path / "x.fbx", "fbx")
    with pytest.raises(MediaError, match=r"bad\.bvh.*\(3, 24, 3, 3\)"):
        export_bvh(np.zeros((3, 24, 3, 3)), np.zeros((3, 3)), tmp_path / "bad.bvh")
    poses, trans = random_motion(6)
    np.savez(tmp_path / "odd.npz", poses=poses, trans=trans, fps=np.float64(25))
    with pytest.raises(MediaError, match=r"odd\.npz.*25 fps"):
        export_motion(tmp_path / "odd.npz", tmp_path / "y.bvh", "bvh")
    assert not (tmp_path / "x.bvh").exists() and not (tmp_path / "bad.bvh").exists()


def test_cli_exports_a_sampled_file_in_every_format(tmp_path, capsys):
    poses, trans = random_motion(15, seed=7, joints=25)
    vec = sam_to_vector(poses, trans, Skeleton.default(), src_fps=30)
    sample = write_motion_npz(tmp_path / "s.npz", vec, np.tile([1.0, 0.0, 1.0], (15, 1)), 1)
    ref = vec[:, :75].reshape(15, 25, 3)
    for fmt, name in (("bvh", "o.bvh"), ("smplx", "o.npz"), ("json", "o.json")):
        assert main(["export", str(sample), "--format", fmt, "--out", str(tmp_path / name)]) == 0
        assert "wrote" in capsys.readouterr().out
    mask = os.umask(0)
    os.umask(mask)
    assert {(tmp_path / n).stat().st_mode & 0o777 for n in ("o.bvh", "o.npz", "o.json")} == {0o666 & ~mask}
    _, _, _, rest, rot, root = parse_bvh((tmp_path / "o.bvh").read_text())
    assert np.abs(scipy_fk(Skeleton(rest), rot, root) - ref).max() < 1e-4
    with np.load(tmp_path / "o.npz") as z:
        assert np.abs(reference_joints(z["poses"].reshape(15, 55, 3), z["trans"]) - ref).max() < 1e-4
    assert np.abs(np.array(json.loads((tmp_path / "o.json").read_text())["frames"]) - ref).max() < 1e-4

    rc = main(["export", str(tmp_path / "nope.npz"), "--format", "bvh", "--out", str(tmp_path / "n.bvh")])
    assert rc == 2 and "nope.npz" in capsys.readouterr().err
