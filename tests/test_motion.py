"""mospa.data.motion: the 300-d layout, SAM <-> vector, canonicalization, SSL, stats."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mospa.body import Skeleton
from mospa.data import motion as M


@pytest.fixture(scope="module")
def skel() -> Skeleton:
    return Skeleton.default()


def _sequence(n=121, seed=0, scale=0.4):
    """A made-up 120-fps SAM-like sequence: (n, 55, 3) poses, (n, 3) trans, (n, 3) source."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None, None] / 120.0
    base = rng.normal(size=(1, 55, 3)) * scale
    wobble = rng.normal(size=(1, 55, 3)) * 0.2
    poses = base + wobble * np.sin(2 * math.pi * 0.7 * t)
    poses[:, 0] = rng.normal(size=3) * 1.5 + 0.1 * np.sin(t[:, 0] * 3)  # arbitrary heading
    trans = np.cumsum(rng.normal(size=(n, 3)) * 0.01, axis=0) + rng.normal(size=3)
    source = rng.normal(size=3) * 2 + np.cumsum(rng.normal(size=(n, 3)) * 0.01, axis=0)
    return poses, trans, source


def _np_fk(skel, poses, trans):
    return skel.fk(torch.as_tensor(poses, dtype=torch.float64),
                   torch.as_tensor(trans, dtype=torch.float64)).numpy()


# ---------------------------------------------------------------------------- layout
def test_layout_slices_cover_300():
    assert M.MOTION_DIM == 300 and M.MOTION_FPS == 30
    parts = [M.ROOT_POS, M.JOINT_POS, M.ROOT_ROT, M.LOCAL_ROT, M.VEL]
    widths = [s.stop - s.start for s in parts]
    assert widths == [3, 72, 6, 144, 75]
    assert parts[0].start == 0 and parts[-1].stop == 300
    assert all(a.stop == b.start for a, b in zip(parts, parts[1:]))
    assert (M.POS.start, M.POS.stop) == (0, 75)
    assert (M.ROT.start, M.ROT.stop) == (75, 225)
    assert list(M.LAYOUT.values()) == parts
    vec = np.arange(2 * 4 * 300, dtype=np.float64).reshape(2, 4, 300)
    pos = M.positions_from_vector(vec)
    assert pos.shape == (2, 4, 25, 3)
    assert pos[1, 2, 7, 1] == vec[1, 2, 3 * 7 + 1]
    r6 = M.rot6d_from_vector(torch.as_tensor(vec))
    assert r6.shape == (2, 4, 25, 6) and r6[0, 3, 5, 4] == vec[0, 3, 75 + 30 + 4]
    assert M.velocities_from_vector(vec)[0, 0, 24, 2] == vec[0, 0, 299]
    with pytest.raises(ValueError, match=r"\(\.\.\., T, 300\).*\(4, 299\)"):
        M.positions_from_vector(np.zeros((4, 299)))


# ---------------------------------------------------------------------------- building vectors
def test_vector_from_120fps_sequence(skel):
    poses, trans, _ = _sequence(121)
    vec = M.sam_to_vector(poses, trans, skel)
    assert isinstance(vec, np.ndarray) and vec.shape == (31, 300)  # frames 0, 4, ..., 120
    assert M.sam_to_vector(poses[:120], trans[:120], skel).shape == (30, 300)
    kept = slice(0, None, 4)
    # positions: FK of every 4th frame from 0; root = rest pelvis + trans
    joints = _np_fk(skel, poses[kept], trans[kept])
    np.testing.assert_allclose(M.positions_from_vector(vec), joints, atol=1e-12)
    np.testing.assert_allclose(vec[:, M.ROOT_POS], trans[kept] + skel.rest_joints.numpy()[0], atol=1e-12)
    # rotations: first two rows of the scipy matrices (root global = root local)
    mats = Rotation.from_rotvec(poses[kept, :25].reshape(-1, 3)).as_matrix().reshape(31, 25, 3, 3)
    np.testing.assert_allclose(vec[:, M.ROOT_ROT], mats[:, 0, :2, :].reshape(31, 6), atol=1e-12)
    np.testing.assert_allclose(vec[:, M.LOCAL_ROT], mats[:, 1:, :2, :].reshape(31, 144), atol=1e-12)
    # other pose layouts give the same vector
    np.testing.assert_allclose(M.sam_to_vector(poses.reshape(121, 165), trans, skel), vec, atol=0)
    np.testing.assert_allclose(M.sam_to_vector(poses[:, :25], trans, skel), vec, atol=0)
    # other frame rates
    assert M.sam_to_vector(poses, trans, skel, src_fps=60, fps=30).shape == (61, 300)
    with pytest.raises(ValueError, match="integer"):
        M.sam_to_vector(poses, trans, skel, src_fps=100, fps=30)
    # numpy dtype is kept; torch in -> torch out
    assert M.sam_to_vector(poses.astype(np.float32), trans.astype(np.float32), skel).dtype == np.float32
    tv = M.sam_to_vector(torch.as_tensor(poses), torch.as_tensor(trans), skel)
    assert torch.is_tensor(tv) and tv.dtype == torch.float64
    np.testing.assert_allclose(tv.numpy(), vec, atol=1e-12)


def test_velocity_is_forward_difference_per_30fps_frame(skel):
    poses, trans, _ = _sequence(81, seed=1)
    vec = M.sam_to_vector(poses, trans, skel)
    pos = _np_fk(skel, poses[::4], trans[::4])  # independent of the vector's own channels
    vel = M.velocities_from_vector(vec)
    np.testing.assert_allclose(vel[:-1], np.diff(pos, axis=0), atol=1e-12)
    np.testing.assert_array_equal(vel[-1], 0.0)
    np.testing.assert_allclose(vec[:-1, M.VEL].reshape(-1, 25, 3), np.diff(pos, axis=0), atol=1e-12)


def test_sam_input_shape_errors(skel):
    poses, trans, _ = _sequence(8)
    with pytest.raises(ValueError, match=r"poses: expected .*\(8, 24, 3\)"):
        M.sam_to_vector(poses[:, :24], trans, skel)
    with pytest.raises(ValueError, match=r"trans: expected shape \(8, 3\), got \(7, 3\)"):
        M.sam_to_vector(poses, trans[:7], skel)
    with pytest.raises(ValueError, match=r"sound_source: expected shape \(8, 3\)"):
        M.sam_to_vector(poses, trans, skel, sound_source=np.zeros((6, 3)))


def test_round_trip_vector_sam_vector(skel):
    poses, trans, _ = _sequence(97, seed=2, scale=0.9)
    vec = M.sam_to_vector(poses, trans, skel)
    sam = M.vector_to_sam(vec, skel)
    assert sam["poses"].shape == (25, 55, 3) and sam["trans"].shape == (25, 3)
    assert sam["joints"].shape == (25, 25, 3)
    np.testing.assert_array_equal(sam["poses"][:, 25:], 0.0)
    np.testing.assert_allclose(sam["trans"], trans[::4], atol=1e-12)
    np.testing.assert_allclose(sam["joints"], M.positions_from_vector(vec), atol=1e-12)
    # same rotations as the input (axis-angle itself may differ by 2 pi wraps)
    np.testing.assert_allclose(
        Rotation.from_rotvec(sam["poses"][:, :25].reshape(-1, 3)).as_matrix(),
        Rotation.from_rotvec(poses[::4, :25].reshape(-1, 3)).as_matrix(), atol=1e-10)
    again = M.sam_to_vector(sam["poses"], sam["trans"], skel, src_fps=30, fps=30)
    np.testing.assert_allclose(again, vec, atol=1e-5)
    # float32 tensors, batched leading dims
    v32 = torch.as_tensor(np.stack([vec, vec[::-1].copy()]), dtype=torch.float32)
    s32 = M.vector_to_sam(v32, skel)
    assert s32["poses"].shape == (2, 25, 55, 3) and s32["poses"].dtype == torch.float32
    back = M.sam_to_vector(s32["poses"], s32["trans"], skel, src_fps=30)
    assert (back - v32)[:, :, :225].abs().max() < 1e-5


def test_vector_from_rot6d_matches_sam_to_vector(skel):
    poses, trans, _ = _sequence(41, seed=3)
    vec = M.sam_to_vector(poses, trans, skel)
    again = M.vector_from_rot6d(M.rot6d_from_vector(vec), vec[:, M.ROOT_POS], skel)
    np.testing.assert_allclose(again, vec, atol=1e-12)


# ---------------------------------------------------------------------------- facing, canonical
def test_rest_pose_faces_plus_z(skel):
    rest = skel.fk(torch.zeros(25, 3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64))
    np.testing.assert_allclose(M.facing_direction(rest).numpy(), [0, 0, 1], atol=1e-12)
    # +x is the body's left: left hip has larger x
    assert rest[1, 0] > rest[2, 0]
    # turned by +90 degrees about Y the body faces +x
    aa = torch.zeros(25, 3, dtype=torch.float64)
    aa[0, 1] = math.pi / 2
    np.testing.assert_allclose(M.facing_direction(skel.fk(aa, torch.zeros(3))).numpy(), [1, 0, 0], atol=1e-12)


def _rotate_scene(skel, poses, trans, source, angle, shift):
    """Move a whole scene by x' = R_y x + shift, with scipy (independent of mospa)."""
    ry = Rotation.from_euler("y", angle)
    rest0 = skel.rest_joints.numpy()[0]
    new = poses.copy()
    new[:, 0] = (ry * Rotation.from_rotvec(poses[:, 0])).as_rotvec()
    new_trans = ry.apply(trans + rest0) + shift - rest0
    return new, new_trans, ry.apply(source) + shift


def _local_ssl_numpy(skel, poses, trans, source):
    rest0 = skel.rest_joints.numpy()[0]
    out = np.zeros_like(source)
    for t in range(len(poses)):
        r = Rotation.from_rotvec(poses[t, 0]).as_matrix()
        out[t] = r.T @ (source[t] - (trans[t] + rest0))
    return out


def test_canonicalize_faces_plus_z_and_starts_at_origin(skel):
    poses, trans, source = _sequence(61, seed=4)
    c = M.canonicalize(poses, trans, skel, sound_source_world=source)
    assert c.poses.shape == poses.shape
    np.testing.assert_array_equal(c.poses[:, 1:], poses[:, 1:])
    joints = _np_fk(skel, c.poses, c.trans)
    across = joints[0, 1] - joints[0, 2]
    fwd = np.cross(across, [0, 1, 0])
    fwd[1] = 0
    np.testing.assert_allclose(fwd / np.linalg.norm(fwd), [0, 0, 1], atol=1e-10)
    np.testing.assert_allclose(joints[0, 0, [0, 2]], 0.0, atol=1e-12)
    np.testing.assert_allclose(joints[0, 0, 1], _np_fk(skel, poses, trans)[0, 0, 1], atol=1e-12)
    # the move is rigid: x' = R_y x + offset for every joint of every frame
    orig = _np_fk(skel, poses, trans)
    np.testing.assert_allclose(joints, orig @ c.rotation.T + c.offset, atol=1e-10)
    yaw = np.arctan2(c.rotation[0, 2], c.rotation[0, 0])
    np.testing.assert_allclose(c.rotation, Rotation.from_euler("y", yaw).as_matrix(), atol=1e-12)
    # local SSL against a direct computation
    np.testing.assert_allclose(c.ssl, _local_ssl_numpy(skel, poses, trans, source), atol=1e-10)
    # flattened (N, 165) input works and keeps its layout
    cf = M.canonicalize(poses.reshape(61, 165), trans, skel)
    assert cf.ssl is None and cf.poses.shape == (61, 165)
    np.testing.assert_allclose(cf.poses.reshape(61, 55, 3), c.poses, atol=1e-12)


@pytest.mark.parametrize("seed", [5, 6, 7])
def test_canonicalization_invariance(skel, seed):
    rng = np.random.default_rng(100 + seed)
    poses, trans, source = _sequence(121, seed=seed)
    angle = rng.uniform(-math.pi, math.pi)
    shift = rng.normal(size=3) * [3.0, 0.0, 3.0]  # canonicalization keeps height
    poses2, trans2, source2 = _rotate_scene(skel, poses, trans, source, angle, shift)
    assert np.abs(_np_fk(skel, poses2, trans2) - _np_fk(skel, poses, trans)).max() > 0.1

    kw = dict(canonicalize=True, ssl_frame="world")
    v1, s1 = M.sam_to_vector(poses, trans, skel, sound_source=source, **kw)
    v2, s2 = M.sam_to_vector(poses2, trans2, skel, sound_source=source2, **kw)
    np.testing.assert_allclose(v1, v2, atol=1e-9)
    np.testing.assert_allclose(s1, s2, atol=1e-9)
    np.testing.assert_allclose(s1, _local_ssl_numpy(skel, poses, trans, source)[::4], atol=1e-10)
    # canonicalize itself: same vectors and local SSL
    c1 = M.canonicalize(poses, trans, skel, sound_source_world=source)
    c2 = M.canonicalize(poses2, trans2, skel, sound_source_world=source2)
    np.testing.assert_allclose(c1.ssl, c2.ssl, atol=1e-9)
    np.testing.assert_allclose(_np_fk(skel, c1.poses, c1.trans), _np_fk(skel, c2.poses, c2.trans), atol=1e-9)
    # without canonicalization the vectors differ
    assert np.abs(M.sam_to_vector(poses, trans, skel) - M.sam_to_vector(poses2, trans2, skel)).max() > 0.1
    # a vertical shift is kept: it moves every position channel by exactly that height
    p3, t3, s3 = _rotate_scene(skel, poses, trans, source, angle, shift + [0, 0.25, 0])
    v3 = M.sam_to_vector(p3, t3, skel, canonicalize=True)
    dy = M.positions_from_vector(v3) - M.positions_from_vector(v1)
    np.testing.assert_allclose(dy[..., 1], 0.25, atol=1e-9)
    np.testing.assert_allclose(dy[..., [0, 2]], 0.0, atol=1e-9)
    # SAM-style local SSL is only downsampled
    local_120 = s1.repeat(4, 0)[:121]
    _, s_local = M.sam_to_vector(poses, trans, skel, canonicalize=True, sound_source=local_120)
    np.testing.assert_allclose(s_local, s1, atol=0)


def test_world_to_local_ssl_formula():
    rng = np.random.default_rng(8)
    rots = Rotation.random(50, random_state=9).as_matrix()
    root = rng.normal(size=(50, 3))
    src = rng.normal(size=(50, 3)) * 3
    want = np.stack([rots[t].T @ (src[t] - root[t]) for t in range(50)])
    np.testing.assert_allclose(M.world_to_local_ssl(src, rots, root), want, atol=1e-12)
    fixed = np.array([1.0, 2.0, -3.0])
    want_fixed = np.stack([rots[t].T @ (fixed - root[t]) for t in range(50)])
    np.testing.assert_allclose(M.world_to_local_ssl(fixed, rots, root), want_fixed, atol=1e-12)
    got_t = M.world_to_local_ssl(torch.as_tensor(src), torch.as_tensor(rots), torch.as_tensor(root))
    assert torch.is_tensor(got_t)
    np.testing.assert_allclose(got_t.numpy(), want, atol=1e-12)
    # a source straight ahead of a body facing +z is at +z in its local frame
    ahead = M.world_to_local_ssl(np.array([[0, 0, 2.0]]), np.eye(3)[None], np.zeros((1, 3)))
    np.testing.assert_allclose(ahead, [[0, 0, 2.0]])


# ---------------------------------------------------------------------------- stats
def test_motion_stats_streaming_and_io(tmp_path):
    rng = np.random.default_rng(10)
    chunks = [rng.normal(loc=5.0, scale=rng.uniform(0.1, 3, 300), size=(n, 300))
              for n in (7, 240, 1, 55)]
    chunks[1][:, 10] = 2.5  # a constant dimension
    chunks.append(rng.normal(size=(3, 4, 300)))  # leading batch dims
    data = np.concatenate([c.reshape(-1, 300) for c in chunks])
    stats = M.MotionStats.from_vectors(iter([chunks[0], torch.as_tensor(chunks[1])] + chunks[2:]))
    assert stats.count == data.shape[0]
    np.testing.assert_allclose(stats.mean, data.mean(0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(stats.std, data.std(0), rtol=1e-10, atol=1e-12)

    path = tmp_path / "stats" / "motion_stats.npz"
    stats.save(path)
    assert sorted(os.listdir(path.parent)) == ["motion_stats.npz"]  # no temp file left
    loaded = M.MotionStats.load(path)
    np.testing.assert_array_equal(loaded.mean, stats.mean)
    np.testing.assert_array_equal(loaded.std, stats.std)
    assert loaded.count == stats.count and loaded.eps == stats.eps

    x = data[:20]
    z = loaded.normalize(x)
    np.testing.assert_allclose(z, (x - data.mean(0)) / np.maximum(data.std(0), 1e-5), atol=1e-9)
    np.testing.assert_allclose(loaded.denormalize(z), x, atol=1e-9)
    zt = loaded.normalize(torch.as_tensor(x, dtype=torch.float32))
    assert zt.dtype == torch.float32
    np.testing.assert_allclose(zt.numpy(), z, atol=1e-4)
    const = M.MotionStats.from_vectors([np.ones((5, 300))])
    assert np.isfinite(const.normalize(np.ones((2, 300)))).all()
    with pytest.raises(ValueError, match="no frames"):
        M.MotionStats.from_vectors([])


def test_motion_stats_grouped_by_layout_part():
    rng = np.random.default_rng(0)
    scale = np.concatenate([np.full(3, 2.0), rng.uniform(0.01, 1.0, 72), np.full(6, 0.5),
                            rng.uniform(1e-4, 0.3, 144), np.full(75, 0.003)])
    x = rng.standard_normal((4000, 300)) * scale + 5.0
    stats = M.MotionStats.from_vectors([x])
    g = stats.grouped()
    np.testing.assert_array_equal(g.mean, stats.mean)
    for sl in M.LAYOUT.values():
        want = np.sqrt(np.mean(x[:, sl].std(axis=0) ** 2))
        np.testing.assert_allclose(g.std[sl], want, rtol=1e-9)
    # a nearly still dimension stays small after normalisation instead of unit variance
    still = 81 + int(np.argmin(scale[81:225]))
    assert g.normalize(x)[:, still].std() < 0.05 < stats.normalize(x)[:, still].std()
    np.testing.assert_allclose(g.denormalize(g.normalize(x)), x, atol=1e-9)


def test_mirror_vector_is_the_mirrored_motion(skel):
    from mospa.evaluation.metrics.spatial import mirror_joints

    poses, trans, _ = _sequence(n=121, seed=5)
    vec = M.sam_to_vector(poses, trans, skel)
    mir = M.mirror_vector(vec)
    # positions and velocities: the mirrored joints (x -> -x, left/right swapped)
    np.testing.assert_allclose(M.positions_from_vector(mir), mirror_joints(M.positions_from_vector(vec)), atol=1e-6)
    # rotations: FK of the mirrored rotations from the mirrored root lands on the mirrored joints
    rebuilt = M.vector_from_rot6d(M.rot6d_from_vector(mir), mir[..., 0:3], skel)
    np.testing.assert_allclose(M.positions_from_vector(rebuilt), M.positions_from_vector(mir), atol=1e-5)
    np.testing.assert_allclose(M.velocities_from_vector(rebuilt)[:-1], M.velocities_from_vector(mir)[:-1], atol=1e-5)
    # each 6D is still two orthonormal rows, and mirroring twice is the identity
    r6 = M.rot6d_from_vector(mir).reshape(-1, 6)
    np.testing.assert_allclose(np.linalg.norm(r6[:, :3], axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose((r6[:, :3] * r6[:, 3:]).sum(1), 0.0, atol=1e-5)
    np.testing.assert_allclose(M.mirror_vector(mir), vec, atol=1e-6)
    # a left turn becomes a right turn
    from mospa.evaluation.metrics.reaction import yaw_change_deg

    j = torch.as_tensor(M.positions_from_vector(vec))[None].double()
    jm = torch.as_tensor(M.positions_from_vector(mir))[None].double()
    assert float(yaw_change_deg(jm)) == pytest.approx(-float(yaw_change_deg(j)), abs=1e-6)
