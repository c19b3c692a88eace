"""mospa.body: joint tables, rotation conversions, the skeleton and FK against smplx."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import scipy.sparse
import torch
from scipy.spatial.transform import Rotation

from mospa.body import joints as J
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

# Written out here independently of mospa.body.joints (REFERENCE section 4 plus the
# SMPL-X hand chains), so the tables are checked against a second copy.
REF_NAMES = (
    "pelvis left_hip right_hip spine1 left_knee right_knee spine2 left_ankle right_ankle "
    "spine3 left_foot right_foot neck left_collar right_collar head left_shoulder "
    "right_shoulder left_elbow right_elbow left_wrist right_wrist jaw left_eye right_eye"
).split()
REF_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15]
SMPLX_PARENTS_55 = REF_PARENTS + [
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,  # left hand
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,  # right hand
]


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float64)


# ---------------------------------------------------------------------------- joint tables
def test_joint_tables_match_reference():
    assert J.NUM_JOINTS == 25 and J.NUM_SMPLX_JOINTS == 55
    assert list(J.JOINT_NAMES) == REF_NAMES
    assert list(J.PARENTS) == REF_PARENTS
    assert list(J.SMPLX_PARENTS) == SMPLX_PARENTS_55
    assert J.FOOT_JOINTS == (7, 8, 10, 11)
    assert [J.JOINT_NAMES[i] for i in J.FOOT_JOINTS] == [
        "left_ankle", "right_ankle", "left_foot", "right_foot"]
    assert len(J.REST_JOINTS_RAW) == 25


def test_mirror_permutation():
    m = J.MIRROR
    assert sorted(m) == list(range(25))
    assert all(m[m[i]] == i for i in range(25))
    for i, name in enumerate(REF_NAMES):
        partner = REF_NAMES[m[i]]
        if name.startswith("left_"):
            assert partner == "right_" + name[5:]
        elif name.startswith("right_"):
            assert partner == "left_" + name[6:]
        else:
            assert partner == name
    # The tree is mirror-symmetric: parent of a mirrored joint is the mirrored parent.
    for i in range(1, 25):
        assert J.PARENTS[m[i]] == m[J.PARENTS[i]]


# ---------------------------------------------------------------------------- rotations
def test_axis_angle_to_matrix_matches_scipy():
    rng = np.random.default_rng(0)
    aa = rng.normal(size=(200, 3)) * 1.2
    ours = axis_angle_to_matrix(_t(aa)).numpy()
    np.testing.assert_allclose(ours, Rotation.from_rotvec(aa).as_matrix(), atol=1e-12)
    # any leading dims
    ours4 = axis_angle_to_matrix(_t(aa.reshape(5, 4, 10, 3))).numpy()
    np.testing.assert_allclose(ours4.reshape(200, 3, 3), ours, atol=1e-15)


def test_matrix_to_axis_angle_matches_scipy():
    rng = np.random.default_rng(1)
    mats = Rotation.random(500, random_state=2).as_matrix()
    ours = matrix_to_axis_angle(_t(mats)).numpy()
    np.testing.assert_allclose(ours, Rotation.from_matrix(mats).as_rotvec(), atol=1e-10)
    # round trip with our own forward map
    aa = rng.normal(size=(300, 3))
    aa = aa / np.linalg.norm(aa, axis=-1, keepdims=True) * rng.uniform(0, math.pi - 1e-3, (300, 1))
    back = matrix_to_axis_angle(axis_angle_to_matrix(_t(aa))).numpy()
    np.testing.assert_allclose(back, aa, atol=1e-9)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rotations_at_zero_and_small_angles(dtype):
    zero = torch.zeros(3, dtype=dtype)
    assert torch.equal(axis_angle_to_matrix(zero), torch.eye(3, dtype=dtype))
    assert torch.allclose(matrix_to_axis_angle(torch.eye(3, dtype=dtype)), zero)
    for scale in (1e-9, 1e-6, 1e-4, 9e-4, 1.1e-3, 1e-2):
        aa = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]) * scale
        ref = Rotation.from_rotvec(aa).as_matrix()
        r = axis_angle_to_matrix(torch.tensor(aa, dtype=dtype))
        tol = 1e-7 if dtype == torch.float32 else 1e-14
        np.testing.assert_allclose(r.double().numpy(), ref, atol=tol)
        back = matrix_to_axis_angle(torch.tensor(ref, dtype=torch.float64)).numpy()
        np.testing.assert_allclose(back, aa, rtol=1e-8, atol=1e-15)


def test_axis_angle_gradient_finite_at_zero():
    aa = torch.zeros(4, 3, dtype=torch.float64, requires_grad=True)
    axis_angle_to_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()
    # dR/d aa_k at 0 is the generator skew(e_k)
    jac = torch.autograd.functional.jacobian(axis_angle_to_matrix, torch.zeros(3, dtype=torch.float64))
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0
        gen = np.cross(e, np.eye(3)).T  # column i = e x e_i, i.e. skew(e)
        np.testing.assert_allclose(jac[..., k].numpy(), gen, atol=1e-12)
    # matrix_to_axis_angle at the identity: finite gradients too
    m = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1).requires_grad_(True)
    matrix_to_axis_angle(m).sum().backward()
    assert torch.isfinite(m.grad).all()


def test_matrix_to_axis_angle_at_exactly_pi():
    rng = np.random.default_rng(3)
    axes = np.concatenate([np.eye(3), -np.eye(3), rng.normal(size=(30, 3)),
                           [[1, 1, 0], [0, 1, 1], [1, 0, 1], [1, 1, 1]]])
    axes = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    mats = Rotation.from_rotvec(axes * math.pi).as_matrix()  # independent matrices
    out = matrix_to_axis_angle(_t(mats)).numpy()
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), math.pi, atol=1e-9)
    # axis recovered up to its (meaningless at pi) sign
    dots = np.abs(np.sum(out / math.pi * axes, axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    np.testing.assert_allclose(Rotation.from_rotvec(out).as_matrix(), mats, atol=1e-9)
    # float32 too
    out32 = matrix_to_axis_angle(torch.tensor(mats, dtype=torch.float32)).double().numpy()
    np.testing.assert_allclose(np.abs(np.sum(out32 / math.pi * axes, -1)), 1.0, atol=1e-5)


@pytest.mark.parametrize("eps", [1e-7, 1e-5, 1e-3, 3e-2])
def test_matrix_to_axis_angle_near_pi(eps):
    rng = np.random.default_rng(4)
    axes = rng.normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    aa = axes * (math.pi - eps)
    mats = Rotation.from_rotvec(aa).as_matrix()
    out = matrix_to_axis_angle(_t(mats)).numpy()
    np.testing.assert_allclose(out, aa, atol=1e-7)


def test_6d_is_first_two_rows_and_inverts():
    mats = Rotation.random(100, random_state=5).as_matrix()
    d6 = matrix_to_6d(_t(mats)).numpy()
    np.testing.assert_array_equal(d6[:, :3], mats[:, 0, :])
    np.testing.assert_array_equal(d6[:, 3:], mats[:, 1, :])
    np.testing.assert_allclose(sixd_to_matrix(_t(d6)).numpy(), mats, atol=1e-14)
    aa = Rotation.from_matrix(mats).as_rotvec()
    np.testing.assert_allclose(axis_angle_to_6d(_t(aa)).numpy(), d6, atol=1e-12)
    np.testing.assert_allclose(sixd_to_axis_angle(_t(d6)).numpy(), aa, atol=1e-10)


def test_sixd_to_matrix_gram_schmidt_is_proper():
    rng = np.random.default_rng(6)
    raw = rng.normal(size=(200, 6))
    m = sixd_to_matrix(_t(raw)).numpy()
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    # first row is the normalized first 3-vector; second row lies in span(a1, a2)
    a1, a2 = raw[:, :3], raw[:, 3:]
    np.testing.assert_allclose(m[:, 0], a1 / np.linalg.norm(a1, axis=-1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(np.sum(m[:, 1] * np.cross(a1, a2), -1), 0.0, atol=1e-10)
    assert (np.sum(m[:, 1] * a2, -1) > 0).all()


def test_rotation_about_y_matches_scipy():
    ang = np.array([-2.0, -0.3, 0.0, 0.7, 3.1])
    np.testing.assert_allclose(rotation_about_y(_t(ang)).numpy(),
                               Rotation.from_euler("y", ang[:, None]).as_matrix(), atol=1e-14)
    # positive angle takes +z toward +x
    np.testing.assert_allclose(rotation_about_y(math.pi / 2).double().numpy() @ [0, 0, 1],
                               [1, 0, 0], atol=1e-7)


def test_rotation_shape_errors():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\).*\(4, 2\)"):
        axis_angle_to_matrix(torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        sixd_to_matrix(torch.zeros(5))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        matrix_to_axis_angle(torch.zeros(3, 4))


# ---------------------------------------------------------------------------- skeleton
def test_default_skeleton_is_symmetric():
    rest = Skeleton.default().rest_joints.numpy()
    raw = np.asarray(J.REST_JOINTS_RAW)
    for i, name in enumerate(REF_NAMES):
        j = J.MIRROR[i]
        np.testing.assert_allclose(rest[j], rest[i] * [-1, 1, 1], atol=1e-15)
        if name.startswith("left_"):
            assert rest[i, 0] > 0
            np.testing.assert_allclose(rest[i, 0], (abs(raw[i, 0]) + abs(raw[j, 0])) / 2)
            np.testing.assert_allclose(rest[i, 1:], (raw[i, 1:] + raw[j, 1:]) / 2)
        elif not name.startswith("right_"):
            assert rest[i, 0] == 0.0
            np.testing.assert_array_equal(rest[i, 1:], raw[i, 1:])
    assert rest[15, 1] - rest[10, 1] > 1.5  # head well above the feet (metres)


def _fk_reference(rest, parents, poses, trans):
    """Plain numpy FK, one frame at a time, with scipy rotations."""
    out = np.zeros(poses.shape[:-2] + (25, 3))
    flat_p, flat_t = poses.reshape(-1, poses.shape[-2], 3), trans.reshape(-1, 3)
    flat_o = out.reshape(-1, 25, 3)
    for b in range(flat_p.shape[0]):
        loc = Rotation.from_rotvec(flat_p[b, :25]).as_matrix()
        glob = [None] * 25
        for j in range(25):
            if parents[j] < 0:
                glob[j] = loc[j]
                flat_o[b, j] = rest[j] + flat_t[b]
            else:
                p = parents[j]
                glob[j] = glob[p] @ loc[j]
                flat_o[b, j] = flat_o[b, p] + glob[p] @ (rest[j] - rest[p])
    return out


def test_fk_matches_numpy_reference_and_leading_dims():
    rng = np.random.default_rng(7)
    sk = Skeleton.default()
    poses = rng.normal(size=(2, 3, 55, 3)) * 0.5
    trans = rng.normal(size=(2, 3, 3))
    ref = _fk_reference(sk.rest_joints.numpy(), REF_PARENTS, poses, trans)
    np.testing.assert_allclose(sk.fk(_t(poses), _t(trans)).numpy(), ref, atol=1e-12)
    np.testing.assert_allclose(sk.fk(_t(poses[..., :25, :]), _t(trans)).numpy(), ref, atol=1e-12)
    # rest pose, zero trans: the rest joints
    np.testing.assert_allclose(sk.fk(torch.zeros(25, 3, dtype=torch.float64), torch.zeros(3)).numpy(),
                               sk.rest_joints.numpy(), atol=1e-15)
    # fk_6d and fk_matrices agree; globals are the chained products
    mats = axis_angle_to_matrix(_t(poses[..., :25, :]))
    pos_m, glob = sk.fk_matrices(mats, _t(trans), return_global=True)
    np.testing.assert_allclose(sk.fk_6d(matrix_to_6d(mats), _t(trans)).numpy(), ref, atol=1e-12)
    np.testing.assert_allclose(pos_m.numpy(), ref, atol=1e-12)
    g20 = mats[..., 0, :, :]
    for j in (3, 6, 9, 13, 16, 18, 20):
        g20 = g20 @ mats[..., j, :, :]
    np.testing.assert_allclose(glob[..., 20, :, :].numpy(), g20.numpy(), atol=1e-12)
    for j in range(25):  # every joint's global rotation (FK runs by tree level, not by joint)
        want = mats[..., 0, :, :] if j == 0 else glob[..., REF_PARENTS[j], :, :] @ mats[..., j, :, :]
        np.testing.assert_allclose(glob[..., j, :, :].numpy(), want.numpy(), atol=1e-12)
    # float32 stays float32
    out32 = sk.fk(_t(poses).float(), _t(trans).float())
    assert out32.dtype == torch.float32
    np.testing.assert_allclose(out32.double().numpy(), ref, atol=1e-5)


def test_fk_gradients_flow():
    sk = Skeleton.default()
    poses = torch.zeros(6, 25, 3, dtype=torch.float64)
    poses[3:] = torch.randn(3, 25, 3, dtype=torch.float64) * 0.3
    poses.requires_grad_(True)
    trans = torch.randn(6, 3, dtype=torch.float64, requires_grad=True)
    sk.fk(poses, trans).pow(2).sum().backward()
    assert torch.isfinite(poses.grad).all() and torch.isfinite(trans.grad).all()
    assert poses.grad[:, :22].abs().sum(-1).gt(0).sum() > 100  # non-leaf joints move children
    np.testing.assert_allclose(poses.grad[:, 22:].numpy(), 0.0)  # leaves (jaw, eyes) move nothing
    d6 = axis_angle_to_6d(torch.randn(4, 25, 3)).requires_grad_(True)
    sk.fk_6d(d6, torch.zeros(4, 3)).sum().backward()
    assert torch.isfinite(d6.grad).all() and d6.grad.abs().sum() > 0


def test_fk_shape_errors():
    sk = Skeleton.default()
    with pytest.raises(ValueError, match=r"expected axis-angle poses of shape .*got \(4, 24, 3\)"):
        sk.fk(torch.zeros(4, 24, 3), torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"expected trans of shape .*got \(4, 2\)"):
        sk.fk(torch.zeros(4, 25, 3), torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"\(5, 3\).*\(4,\)"):
        sk.fk(torch.zeros(4, 25, 3), torch.zeros(5, 3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 25, 3, 3\).*\(4, 25, 3\)"):
        sk.fk_matrices(torch.zeros(4, 25, 3), torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 25, 6\).*\(4, 25, 3\)"):
        sk.fk_6d(torch.zeros(4, 25, 3), torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"\(25, 3\).*\(24, 3\)"):
        Skeleton(np.zeros((24, 3)))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_fk_on_cuda():
    sk = Skeleton.default()
    poses = torch.randn(8, 55, 3, dtype=torch.float64) * 0.4
    trans = torch.randn(8, 3, dtype=torch.float64)
    cpu = sk.fk(poses, trans)
    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 1e-5)):
        p = poses.to("cuda", dtype).requires_grad_(True)
        out = sk.fk(p, trans.to("cuda", dtype))
        assert out.device.type == "cuda" and out.dtype == dtype
        np.testing.assert_allclose(out.detach().double().cpu().numpy(), cpu.numpy(), atol=tol)
        out.sum().backward()
        assert torch.isfinite(p.grad).all()


# ---------------------------------------------------------------------------- against smplx
def _make_smplx_model(path, num_shapedirs: int, seed: int = 0):
    """A made-up SMPL-X model file with every key smplx.SMPLX reads.

    Vertices: V = 10475 (the real count; smplx picks extra keypoints by fixed vertex ids up
    to 9929). Each joint regresses from 12 vertices placed around a target joint position.
    Arrays are float32, as smplx rounds everything to float32 while loading anyway.
    """
    rng = np.random.default_rng(seed)
    n_verts, n_joints = 10475, 55
    targets = np.zeros((n_joints, 3))
    targets[:25] = np.asarray(J.REST_JOINTS_RAW)
    for hand, wrist, side in ((25, 20, 1.0), (40, 21, -1.0)):
        for f in range(5):
            for k in range(3):
                targets[hand + 3 * f + k] = targets[wrist] + [side * 0.03 * (k + 1), -0.005 * k,
                                                              0.02 * (f - 2)]
    v_template = rng.uniform(-0.8, 0.8, size=(n_verts, 3)) * [1.0, 1.2, 0.3]
    regressor = np.zeros((n_joints, n_verts))
    chosen = rng.permutation(n_verts)[: n_joints * 12].reshape(n_joints, 12)
    for j in range(n_joints):
        v_template[chosen[j]] = targets[j] + rng.normal(scale=0.01, size=(12, 3))
        w = rng.uniform(0.2, 1.0, size=12)
        regressor[j, chosen[j]] = w / w.sum()
    scale = 0.002 if num_shapedirs > 20 else 0.006
    shapedirs = (rng.normal(size=(n_verts, 3, num_shapedirs)) * scale)
    posedirs = rng.normal(size=(n_verts, 3, (n_joints - 1) * 9)).astype(np.float32) * 1e-3
    weights = rng.uniform(size=(n_verts, n_joints)) ** 8
    weights /= weights.sum(-1, keepdims=True)
    kintree = np.stack([np.array([2**32 - 1] + SMPLX_PARENTS_55[1:], dtype=np.int64),
                        np.arange(n_joints)]).astype(np.uint32)
    data = dict(
        v_template=v_template.astype(np.float32),
        f=rng.integers(0, n_verts, size=(2000, 3)).astype(np.int64),
        J_regressor=regressor.astype(np.float32),
        kintree_table=kintree,
        shapedirs=shapedirs.astype(np.float32),
        posedirs=posedirs,
        weights=weights.astype(np.float32),
        hands_componentsl=np.eye(45, dtype=np.float32),
        hands_componentsr=np.eye(45, dtype=np.float32),
        hands_meanl=rng.normal(size=45).astype(np.float32) * 0.1,
        hands_meanr=rng.normal(size=45).astype(np.float32) * 0.1,
        lmk_faces_idx=rng.integers(0, 2000, size=51).astype(np.int64),
        lmk_bary_coords=np.full((51, 3), 1 / 3, dtype=np.float32),
    )
    np.savez(path, **data)
    return data


@pytest.fixture(scope="module")
def smplx_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("smplx_models")
    small = folder / "SMPLX_NEUTRAL_v11.npz"   # 10 shape + 10 expression components
    big = folder / "SMPLX_NEUTRAL_2020.npz"    # 300 shape + 100 expression components
    data_small = _make_smplx_model(small, 20, seed=1)
    _make_smplx_model(big, 400, seed=2)
    pkl = folder / "SMPLX_NEUTRAL_v11.pkl"
    pkl_data = dict(data_small)
    pkl_data["J_regressor"] = scipy.sparse.csc_matrix(data_small["J_regressor"].astype(np.float64))
    with open(pkl, "wb") as fh:
        pickle.dump(pkl_data, fh, protocol=2)
    return {"small": small, "big": big, "pkl": pkl}


@pytest.mark.parametrize("which,num_betas", [("small", 10), ("big", 300)])
def test_fk_matches_smplx(smplx_files, which, num_betas):
    import smplx
    path = smplx_files[which]
    batch = 6
    g = torch.Generator().manual_seed(11)
    betas = torch.randn(num_betas, generator=g, dtype=torch.float64)
    global_orient = torch.randn(batch, 3, generator=g, dtype=torch.float64) * 1.5
    body_pose = torch.randn(batch, 63, generator=g, dtype=torch.float64) * 0.6
    head_poses = torch.randn(batch, 3, 3, generator=g, dtype=torch.float64) * 0.3
    transl = torch.randn(batch, 3, generator=g, dtype=torch.float64)
    model = smplx.SMPLX(
        model_path=str(path), ext="npz", num_betas=num_betas, num_expression_coeffs=10,
        use_pca=False, flat_hand_mean=False, use_face_contour=False,
        batch_size=batch, dtype=torch.float64,
    )
    assert model.num_betas == num_betas
    with torch.no_grad():
        out = model(
            betas=betas.expand(batch, -1), global_orient=global_orient, body_pose=body_pose,
            jaw_pose=head_poses[:, 0], leye_pose=head_poses[:, 1], reye_pose=head_poses[:, 2],
            left_hand_pose=torch.randn(batch, 45, generator=g, dtype=torch.float64),
            right_hand_pose=torch.randn(batch, 45, generator=g, dtype=torch.float64),
            # smplx regresses joints from the shape *and expression* blend shapes; SAM has no
            # expression, and FK on 25 joints assumes none
            expression=torch.zeros(batch, 10, dtype=torch.float64),
            transl=transl,
        )
    expected = out.joints[:, :25].numpy()

    poses = torch.cat([global_orient[:, None], body_pose.reshape(batch, 21, 3), head_poses], dim=1)
    # SAM stores 300 betas: extra ones beyond the file's shape space must be ignored
    sam_betas = torch.cat([betas, torch.randn(300 - num_betas + 5, dtype=torch.float64)])
    sk = Skeleton.from_smplx(path, sam_betas)
    got = sk.fk(poses, transl).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-6)
    got32 = sk.fk(poses.float(), transl.float()).double().numpy()
    np.testing.assert_allclose(got32, expected, atol=1e-5)
    # the 55-joint input (hands ignored) gives the same
    full = torch.cat([poses, torch.randn(batch, 30, 3, dtype=torch.float64)], dim=1)
    np.testing.assert_allclose(sk.fk(full, transl).numpy(), got, atol=0)
    # betas change the rest joints (the shape path is really exercised)
    assert np.abs(Skeleton.from_smplx(path).rest_joints.numpy() - sk.rest_joints.numpy()).max() > 1e-3
    # rest pose at zero trans: smplx's shaped joints
    with torch.no_grad():
        zeros = torch.zeros(batch, 66, dtype=torch.float64)
        rest = model(betas=betas.expand(batch, -1), global_orient=zeros[:, :3],
                     body_pose=zeros[:, 3:], transl=zeros[:, :3]).joints[0, :25].numpy()
    np.testing.assert_allclose(sk.rest_joints.numpy(), rest, atol=1e-6)


def test_from_smplx_pkl_and_betas_handling(smplx_files):
    with np.load(smplx_files["small"]) as data:
        vt, sd, jr = (data[k].astype(np.float64) for k in ("v_template", "shapedirs", "J_regressor"))
    betas = np.linspace(-1, 1, 7)
    ref = jr[:25] @ (vt + sd[:, :, :7] @ betas)
    np.testing.assert_allclose(Skeleton.from_smplx(smplx_files["small"], betas).rest_joints.numpy(),
                               ref, atol=1e-12)
    np.testing.assert_allclose(Skeleton.from_smplx(smplx_files["pkl"], betas[None]).rest_joints.numpy(),
                               ref, atol=1e-12)
    # a 20-column file holds 10 shape + 10 expression columns: only 10 betas count
    b300 = np.random.default_rng(0).normal(size=300)
    ref10 = jr[:25] @ (vt + sd[:, :, :10] @ b300[:10])
    np.testing.assert_allclose(Skeleton.from_smplx(smplx_files["small"], b300).rest_joints.numpy(),
                               ref10, atol=1e-12)


def test_from_smplx_errors(tmp_path):
    missing = tmp_path / "nope" / "SMPLX_NEUTRAL.npz"
    with pytest.raises(FileNotFoundError, match="SMPLX_NEUTRAL.npz"):
        Skeleton.from_smplx(missing)
    bad = tmp_path / "bad.npz"
    np.savez(bad, v_template=np.zeros((10, 3)))
    with pytest.raises(KeyError, match=r"bad\.npz.*J_regressor.*shapedirs"):
        Skeleton.from_smplx(bad)
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, v_template=np.zeros((10, 3)), shapedirs=np.zeros((10, 3, 4)),
             J_regressor=np.zeros((55, 11)))
    with pytest.raises(ValueError, match=r"wrong\.npz.*J_regressor \(55, 11\)"):
        Skeleton.from_smplx(wrong)


def test_skeleton_pickles_without_device_cache():
    sk = Skeleton.default()
    poses = torch.randn(3, 25, 3, dtype=torch.float64)
    before = sk.fk(poses, torch.zeros(3, 3, dtype=torch.float64))
    sk.fk(poses.float(), torch.zeros(3, 3))  # fills the cache for another dtype
    clone = pickle.loads(pickle.dumps(sk))
    assert clone._cache == {} and clone._index_cache == {}
    assert torch.equal(clone.fk(poses, torch.zeros(3, 3, dtype=torch.float64)), before)
