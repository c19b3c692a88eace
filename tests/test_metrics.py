"""mospa.evaluation.metrics against independent numpy/scipy computations and hand-made motions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.ndimage
import scipy.spatial
import scipy.stats
import torch

from mospa.body.joints import FOOT_JOINTS, JOINT_NAMES, NUM_JOINTS
from mospa.body.rotations import matrix_to_6d, rotation_about_y
from mospa.body.skeleton import Skeleton
from mospa.data.motion import MOTION_DIM, facing_direction, world_to_local_ssl
from mospa.evaluation.metrics import (
    APD,
    MPJPE,
    PFC,
    ApproachAgreement,
    Diversity,
    FacingError,
    FootSkating,
    FrechetDistance,
    PenetrationFloating,
    RPrecision,
    SwapConsistency,
    mean_ci,
    mirror_audio_features,
    mirror_joints,
    mirror_ssl,
    estimate_floor,
    ssl_to_world,
    summarize,
)
from mospa.evaluation.metrics.distribution import draw_batches, draw_pairs, draw_pools
from mospa.evaluation.metrics.joint_metrics import procrustes_align
from mospa.evaluation.metrics.spatial import net_yaw_change

LA, RA = JOINT_NAMES.index("left_ankle"), JOINT_NAMES.index("right_ankle")
LF, RF = JOINT_NAMES.index("left_foot"), JOINT_NAMES.index("right_foot")


def rng(seed=0):
    return np.random.default_rng(seed)


def rest() -> np.ndarray:
    return Skeleton.default().rest_joints.numpy()


def turning_clip(yaw_deg, root_xz=None) -> np.ndarray:
    """(T, 25, 3): the rest pose turned by yaw(t) about its pelvis, pelvis moved to root_xz(t)."""
    yaw = np.deg2rad(np.asarray(yaw_deg, dtype=np.float64))
    r = rotation_about_y(torch.from_numpy(yaw)).numpy()  # (T, 3, 3)
    body = rest() - rest()[0]
    joints = np.einsum("tab,jb->tja", r, body)
    joints[..., 1] += 1.0
    if root_xz is not None:
        joints[..., 0] += np.asarray(root_xz)[:, None, 0]
        joints[..., 2] += np.asarray(root_xz)[:, None, 1]
    return joints


# ---------------------------------------------------------------------- Frechet distance
def scipy_fid(a: np.ndarray, b: np.ndarray, eps=1e-8) -> float:
    mu1, mu2 = a.mean(0), b.mean(0)
    s1 = np.cov(a, rowvar=False) + eps * np.eye(a.shape[1])
    s2 = np.cov(b, rowvar=False) + eps * np.eye(a.shape[1])
    covmean = scipy.linalg.sqrtm(s1 @ s2).real
    return float(((mu1 - mu2) ** 2).sum() + np.trace(s1 + s2 - 2 * covmean))


def test_fid_matches_scipy_and_is_additive():
    g = rng(1)
    real = g.normal(size=(80, 6))
    fake = g.normal(size=(70, 6)) @ g.normal(size=(6, 6)) * 0.5 + 0.3
    m = FrechetDistance(6)
    m.update(torch.from_numpy(real), real=True)
    m.update(torch.from_numpy(fake).float(), real=False)
    fid = m.compute()["fid"]
    assert fid.dtype == torch.float64
    assert float(fid) == pytest.approx(scipy_fid(real, fake), rel=1e-6)

    split = FrechetDistance(6)
    for chunk in np.array_split(real, 3):
        split.update(torch.from_numpy(chunk), True)
    for chunk in np.array_split(fake, 4):
        split.update(torch.from_numpy(chunk).float(), False)
    assert float(split.compute()["fid"]) == pytest.approx(float(fid), rel=1e-10)

    same = FrechetDistance(6)
    same.update(torch.from_numpy(real), True)
    same.update(torch.from_numpy(real), False)
    assert abs(float(same.compute()["fid"])) < 1e-6


def test_fid_input_checks():
    m = FrechetDistance(4)
    with pytest.raises(ValueError):
        m.update(torch.zeros(3, 5), True)
    m.update(torch.zeros(1, 4), True)
    m.update(torch.zeros(5, 4), False)
    with pytest.raises(RuntimeError):
        m.compute()


# ---------------------------------------------------------------------- R-precision
def numpy_mospa_rprecision(audio, motion, pools, top_k):
    repeats, n, _ = pools.shape
    acc = np.zeros((repeats, top_k))
    for r in range(repeats):
        for i in range(n):
            d = [np.linalg.norm(motion[i] - audio[j]) for j in pools[r, i]]
            rank = sum(1 for x in d[1:] if x <= d[0])
            for k in range(top_k):
                acc[r, k] += rank < k + 1
    return acc / n


def test_rprecision_mospa_matches_numpy_loop():
    g = rng(2)
    audio = g.normal(size=(40, 5))
    motion = audio + 0.8 * g.normal(size=(40, 5))
    m = RPrecision(top_k=3, pool_size=8, repeats=3, seed=7)
    m.update(torch.from_numpy(audio[:25]), torch.from_numpy(motion[:25]))
    m.update(torch.from_numpy(audio[25:]), torch.from_numpy(motion[25:]))
    out = m.compute()

    pools = draw_pools(40, 8, 3, torch.Generator().manual_seed(7)).numpy()
    assert (pools[:, :, 0] == np.arange(40)).all()
    for r in range(3):
        for i in range(40):
            others = pools[r, i, 1:]
            assert len(set(others)) == 7 and i not in others
    ref = numpy_mospa_rprecision(audio, motion, pools, 3)
    for k in range(3):
        np.testing.assert_allclose(out[f"R@{k + 1}_all"].numpy(), ref[:, k], atol=1e-12)
        assert float(out[f"R@{k + 1}"]) == pytest.approx(ref[:, k].mean(), abs=1e-12)
    assert 0.0 < float(out["R@1"]) < float(out["R@2"]) < float(out["R@3"]) < 1.0
    assert float(out["matching_score"]) == pytest.approx(
        np.linalg.norm(audio - motion, axis=1).mean(), rel=1e-12)
    # the same seed gives the same pools; another seed other pools
    again = RPrecision(top_k=3, pool_size=8, repeats=3, seed=7)
    again.update(torch.from_numpy(audio), torch.from_numpy(motion))
    torch.testing.assert_close(again.compute()["R@1_all"], out["R@1_all"])


def test_rprecision_statistical_properties():
    g = torch.Generator().manual_seed(3)
    emb = torch.randn(320, 16, generator=g, dtype=torch.float64)
    same = RPrecision()
    same.update(emb, emb)
    out = same.compute()
    assert float(out["R@1"]) == 1.0 and out["R@1_all"].shape == (32,)

    # unrelated embeddings: about 1/32 for top-1 with pools of 32. The exact expectation for
    # given embeddings is hypergeometric: with c_i other audio embeddings at most as far as
    # the own one (out of n - 1), P(rank < k) = sum_{m<k} C(c_i, m) C(n-1-c_i, 31-m) / C(n-1, 31)
    n = 160
    audio = torch.randn(n, 8, generator=g, dtype=torch.float64)
    motion = torch.randn(n, 8, generator=g, dtype=torch.float64)
    chance = RPrecision(seed=1)
    chance.update(audio, motion)
    out = chance.compute()
    d = torch.cdist(motion, audio).numpy()
    closer = (d <= np.diag(d)[:, None]).sum(1) - 1
    for k in (1, 3):
        p = np.mean([sum(math.comb(c, m) * math.comb(n - 1 - c, 31 - m) for m in range(k))
                     / math.comb(n - 1, 31) for c in closer])
        assert abs(float(out[f"R@{k}"]) - p) < 0.01  # pool-draw noise: std about 0.003
        assert abs(p - k / 32) < 0.05

    # a collapsed evaluator (every embedding equal) must not score perfectly
    flat = RPrecision(pool_size=4, repeats=2)
    flat.update(torch.ones(8, 3), torch.ones(8, 3))
    assert float(flat.compute()["R@1"]) == 0.0


def test_rprecision_guo_matches_numpy():
    g = rng(4)
    audio = g.normal(size=(70, 6))
    motion = audio + 0.9 * g.normal(size=(70, 6))
    m = RPrecision(top_k=3, protocol="guo", pool_size=32, repeats=4, seed=5)
    m.update(torch.from_numpy(audio), torch.from_numpy(motion))
    out = m.compute()

    batches = draw_batches(70, 32, 4, torch.Generator().manual_seed(5)).numpy()
    assert batches.shape == (4, 2, 32)  # the incomplete last batch is dropped
    ref = np.zeros((4, 3))
    for r in range(4):
        hits = np.zeros(3)
        for idx in batches[r]:
            a, mo = audio[idx], motion[idx]
            dist = np.sqrt(((a[:, None, :] - mo[None, :, :]) ** 2).sum(-1))  # rows: audio
            order = np.argsort(dist, axis=1)
            for k in range(3):
                hits[k] += (order[:, : k + 1] == np.arange(32)[:, None]).any(axis=1).sum()
        ref[r] = hits / (2 * 32)
    for k in range(3):
        np.testing.assert_allclose(out[f"R@{k + 1}_all"].numpy(), ref[:, k], atol=1e-12)
    assert RPrecision(protocol="guo").repeats == 20


def test_rprecision_index_makes_order_irrelevant():
    g = rng(6)
    audio, motion = g.normal(size=(36, 4)), g.normal(size=(36, 4))
    whole = RPrecision(pool_size=8, repeats=2)
    whole.update(torch.from_numpy(audio), torch.from_numpy(motion))
    perm = g.permutation(36)
    shuffled = RPrecision(pool_size=8, repeats=2)
    shuffled.update(torch.from_numpy(audio[perm[:20]]), torch.from_numpy(motion[perm[:20]]),
                    index=torch.from_numpy(perm[:20]))
    # a padded sampler repeats samples: duplicates are dropped
    tail = np.concatenate([perm[20:], perm[:3]])
    shuffled.update(torch.from_numpy(audio[tail]), torch.from_numpy(motion[tail]),
                    index=torch.from_numpy(tail))
    a, b = whole.compute(), shuffled.compute()
    for key in a:
        torch.testing.assert_close(a[key], b[key])

    mixed = RPrecision(pool_size=4)
    mixed.update(torch.zeros(4, 2), torch.zeros(4, 2), index=torch.arange(4))
    mixed.update(torch.zeros(4, 2), torch.zeros(4, 2))
    with pytest.raises(ValueError):
        mixed.compute()
    small = RPrecision(pool_size=32)
    small.update(torch.zeros(10, 2), torch.zeros(10, 2))
    with pytest.raises(RuntimeError):
        small.compute()


# ---------------------------------------------------------------------- Diversity
def test_diversity_matches_numpy_with_same_pairs():
    g = rng(7)
    emb = g.normal(size=(90, 8))
    m = Diversity(pairs=64, repeats=5, seed=11)
    m.update(torch.from_numpy(emb[:50]))
    m.update(torch.from_numpy(emb[50:]).float())
    out = m.compute()
    pairs = draw_pairs(90, 64, 5, torch.Generator().manual_seed(11)).numpy()
    ref = np.array([
        np.mean([np.linalg.norm(emb[i] - emb[j]) for i, j in zip(pairs[r, 0], pairs[r, 1])])
        for r in range(5)
    ])
    np.testing.assert_allclose(out["diversity_all"].numpy(), ref, rtol=1e-6)
    assert float(out["diversity"]) == pytest.approx(ref.mean(), rel=1e-6)
    for r in range(5):  # each index set drawn without replacement
        assert len(set(pairs[r, 0])) == 64 and len(set(pairs[r, 1])) == 64
    # independent standard Gaussians in 8-d: E||x - y|| = 2 Gamma(4.5) / Gamma(4) = 3.88
    assert abs(float(out["diversity"]) - 2 * math.gamma(4.5) / math.gamma(4)) < 0.5


# ---------------------------------------------------------------------- APD
def test_apd_matches_double_loop():
    g = rng(8)
    joints = g.normal(size=(7, 10, NUM_JOINTS, 3))
    m = APD()
    m.update(torch.from_numpy(joints[:3]))
    m.update(torch.from_numpy(joints[3:]))
    ref = sum(
        np.linalg.norm((joints[i] - joints[j]).reshape(10, 75), ord="fro")
        for i in range(7) for j in range(7) if i != j
    ) / (7 * 6)
    assert float(m.compute()["apd"]) == pytest.approx(ref, rel=1e-10)

    vec = torch.zeros(7, 10, MOTION_DIM, dtype=torch.float64)
    vec[..., :75] = torch.from_numpy(joints.reshape(7, 10, 75))
    from_vec = APD()
    from_vec.update(vec)
    assert float(from_vec.compute()["apd"]) == pytest.approx(ref, rel=1e-10)


# ---------------------------------------------------------------------- MPJPE
def numpy_umeyama(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Align points x (J, 3) to y by a similarity with a proper rotation (Umeyama 1991)."""
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    u, s, vt = np.linalg.svd(yc.T @ xc / len(x))
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1
    r = u @ np.diag(d) @ vt
    scale = (s * d).sum() / (xc**2).sum(1).mean()
    return scale * xc @ r.T + my


def test_mpjpe_variants_match_numpy():
    g = rng(9)
    gt = g.normal(size=(3, 5, NUM_JOINTS, 3))
    pred = gt + 0.3 * g.normal(size=gt.shape)
    p, q = torch.from_numpy(pred), torch.from_numpy(gt)

    def run(mode):
        m = MPJPE(mode=mode)
        m.update(p[:2], q[:2])
        m.update(p[2:], q[2:])
        return m.compute()

    err = np.linalg.norm(pred - gt, axis=-1)
    assert float(run("global")["mpjpe"]) == pytest.approx(1000 * err.mean(), rel=1e-10)
    rr = np.linalg.norm((pred - pred[..., :1, :]) - (gt - gt[..., :1, :]), axis=-1)
    assert float(run("root_relative")["r_mpjpe"]) == pytest.approx(1000 * rr.mean(), rel=1e-10)
    aligned = np.stack([[numpy_umeyama(pred[n, t], gt[n, t]) for t in range(5)] for n in range(3)])
    pa = np.linalg.norm(aligned - gt, axis=-1)
    assert float(run("procrustes")["pa_mpjpe"]) == pytest.approx(1000 * pa.mean(), rel=1e-8)
    # the release's M-MPJPE: every frame's joints centred on that frame's joint mean
    centred = np.linalg.norm((pred - pred.mean(-2, keepdims=True)) - (gt - gt.mean(-2, keepdims=True)), axis=-1)
    assert float(run("mean")["m_mpjpe"]) == pytest.approx(1000 * centred.mean(), rel=1e-10)
    shifted = MPJPE(mode="mean")  # blind to a per-frame translation, unlike MPJPE
    shifted.update(q + torch.from_numpy(g.normal(size=(3, 5, 1, 3))), q)
    assert float(shifted.compute()["m_mpjpe"]) < 1e-9
    mean = np.linalg.norm(pred.mean(1) - gt.mean(1), axis=-1)
    assert float(run("time_mean")["t_mpjpe"]) == pytest.approx(1000 * mean.mean(), rel=1e-10)
    with pytest.raises(ValueError):
        MPJPE(mode="nope")


def test_pa_mpjpe_removes_similarity_only():
    g = rng(10)
    gt = g.normal(size=(2, 4, NUM_JOINTS, 3))
    q, _ = np.linalg.qr(g.normal(size=(3, 3)))
    q = q * np.sign(np.linalg.det(q))  # proper rotation
    moved = 1.7 * gt @ q.T + np.array([0.4, -2.0, 1.0])
    m = MPJPE(mode="procrustes")
    m.update(torch.from_numpy(moved), torch.from_numpy(gt))
    assert float(m.compute()["pa_mpjpe"]) < 1e-6
    glob = MPJPE()
    glob.update(torch.from_numpy(moved), torch.from_numpy(gt))
    assert float(glob.compute()["mpjpe"]) > 100.0

    # a mirror image is not a rotation: proper Procrustes cannot undo it
    mirrored = gt * np.array([-1.0, 1.0, 1.0])
    refl = MPJPE(mode="procrustes")
    refl.update(torch.from_numpy(mirrored), torch.from_numpy(gt))
    assert float(refl.compute()["pa_mpjpe"]) > 50.0

    # against scipy's disparity: sum of squared errors = |gt_c|^2 * disparity
    pred = moved + 0.01 * g.normal(size=moved.shape)
    a = procrustes_align(torch.from_numpy(pred[0, 0]), torch.from_numpy(gt[0, 0])).numpy()
    _, _, disparity = scipy.spatial.procrustes(gt[0, 0], pred[0, 0])
    yc = gt[0, 0] - gt[0, 0].mean(0)
    assert ((a - gt[0, 0]) ** 2).sum() == pytest.approx((yc**2).sum() * disparity, rel=1e-8)


# ---------------------------------------------------------------------- foot skating
def standing(t: int) -> np.ndarray:
    clip = turning_clip(np.zeros(t))
    clip[..., 1] += 2.0  # every joint well above the ground ...
    clip[:, list(FOOT_JOINTS), 1] = 0.01  # ... but the feet, resting on it
    return clip


def test_foot_skating_hand_made_slide():
    t = 31
    clip = standing(t)
    clip[:, LF, 0] += 0.7 / 30 * np.arange(t)  # left foot slides at 0.7 m/s on the ground
    clip[:, RF, 2] += 2.0 / 30 * np.arange(t)  # right foot moves fast but in the air
    clip[:, RF, 1] = 0.2
    m = FootSkating()
    m.update(torch.from_numpy(clip[None]))
    out = m.compute()
    pairs = 4 * (t - 1)
    assert float(out["skating_ratio"]) == pytest.approx(30 / pairs)
    # the centred 5-frame average (zero padded) is 3/5 and 4/5 of 0.7 m/s at the first and the
    # last two frames: 0.42 < 0.5 at both ends, so 28 frames remain
    assert float(out["skating_ratio_avg"]) == pytest.approx(28 / pairs)
    assert float(out["skating_ratio_gmd"]) == pytest.approx(28 / 30)
    still = FootSkating()
    still.update(torch.from_numpy(standing(t)[None]))
    assert float(still.compute()["skating_ratio"]) == 0.0


def numpy_gmd_skating(joints, feet, fps=30.0, height=0.05, speed=0.5):
    f = joints[:, :, feet]  # (N, T, K, 3)
    v = np.linalg.norm(f[:, 1:][..., [0, 2]] - f[:, :-1][..., [0, 2]], axis=-1) * fps
    avg = scipy.ndimage.uniform_filter1d(v, size=5, axis=1, mode="constant", origin=0)
    h = f[..., 1]
    contact = (h[:, :-1] < height) & (h[:, 1:] < height)
    inst = contact & (v > speed)
    return inst, inst & (avg > speed)


def test_foot_skating_matches_numpy_gmd():
    g = rng(11)
    clip = np.repeat(standing(40)[None], 3, axis=0)
    clip[:, :, list(FOOT_JOINTS)] += np.cumsum(0.02 * g.normal(size=(3, 40, 4, 3)), axis=1)
    m = FootSkating()
    m.update(torch.from_numpy(clip))
    out = m.compute()
    inst, avg = numpy_gmd_skating(clip, list(FOOT_JOINTS))
    _, avg_feet = numpy_gmd_skating(clip, [LF, RF])
    assert 0 < inst.sum() and avg.sum() < inst.sum()
    assert float(out["skating_ratio"]) == pytest.approx(inst.mean())
    assert float(out["skating_ratio_avg"]) == pytest.approx(avg.mean())
    assert float(out["skating_ratio_gmd"]) == pytest.approx(avg_feet.any(-1).mean())


# ---------------------------------------------------------------------- PFC
def numpy_edge_pfc(joint3d: np.ndarray, dt=1 / 30) -> float:
    """EDGE's per-clip loop, written for Y up."""
    root_v = (joint3d[1:, 0] - joint3d[:-1, 0]) / dt
    root_a = (root_v[1:] - root_v[:-1]) / dt
    root_a[:, 1] = np.maximum(root_a[:, 1], 0)
    root_a = np.linalg.norm(root_a, axis=-1)
    root_a /= root_a.max()
    feet = joint3d[:, [LA, LF, RA, RF]][..., [0, 2]]
    foot_v = np.linalg.norm(feet[2:] - feet[1:-1], axis=-1)
    left = np.minimum(foot_v[:, 0], foot_v[:, 1])
    right = np.minimum(foot_v[:, 2], foot_v[:, 3])
    return float((left * right * root_a).mean())


def test_pfc_matches_numpy():
    g = rng(12)
    clips = np.cumsum(0.03 * g.normal(size=(4, 25, NUM_JOINTS, 3)), axis=1) + rest()
    m = PFC()
    m.update(torch.from_numpy(clips[:1]))
    m.update(torch.from_numpy(clips[1:]))
    ref = 10000 * np.mean([numpy_edge_pfc(c.copy()) for c in clips])
    assert float(m.compute()["pfc"]) == pytest.approx(ref, rel=1e-9)
    still = PFC()
    still.update(torch.from_numpy(standing(10)[None]))
    assert float(still.compute()["pfc"]) == 0.0


# ---------------------------------------------------------------------- floor
def test_estimate_floor_is_a_percentile_of_the_lowest_foot():
    g = rng(13)
    clips = standing(40)[None].repeat(3, axis=0) + 0.7  # a capture whose ground is not y = 0
    clips[:, :, list(FOOT_JOINTS), 1] += np.abs(0.1 * g.normal(size=(3, 40, 4)))
    clips[0, 5, LF, 1] = -3.0  # one outlier frame does not move a low percentile
    lowest = clips[:, :, list(FOOT_JOINTS), 1].min(-1)
    for q in (0.0, 5.0, 50.0):
        assert estimate_floor(torch.from_numpy(clips), q) == pytest.approx(np.percentile(lowest, q), abs=1e-12)
    assert estimate_floor(torch.from_numpy(clips), 5.0) == pytest.approx(0.71, abs=0.01)
    with pytest.raises(ValueError, match="percentile"):
        estimate_floor(torch.from_numpy(clips), 101.0)


# ---------------------------------------------------------------------- penetration / floating
def test_penetration_and_floating_hand_made():
    clip = standing(3)
    clip[..., 1] += 1.0
    lowest = np.array([-0.015, 0.0, 0.025])
    clip[:, LF, 1] = lowest
    m = PenetrationFloating()
    m.update(torch.from_numpy(clip[None]))
    out = m.compute()
    assert float(out["penetration"]) == pytest.approx(10.0 / 3)
    assert float(out["floating"]) == pytest.approx(20.0 / 3)


# ---------------------------------------------------------------------- spatial
def test_facing_error_front_side_behind():
    t = 60
    clip = turning_clip(np.full(t, 30.0))
    ahead = np.array([5 * math.sin(math.radians(30)), 1.0, 5 * math.cos(math.radians(30))])
    side = np.array([5 * math.sin(math.radians(120)), 3.0, 5 * math.cos(math.radians(120))])
    behind = -ahead * np.array([1, 0, 1])

    def err(source):
        m = FacingError()
        m.update(torch.from_numpy(clip[None]), torch.from_numpy(source[None]))
        return m.compute()

    assert float(err(ahead)["facing_error_deg"]) == pytest.approx(0.0, abs=1e-6)
    assert float(err(side)["facing_error_deg"]) == pytest.approx(90.0, abs=1e-6)
    assert float(err(behind)["facing_error_last_deg"]) == pytest.approx(180.0, abs=1e-6)
    # the facing direction used is mospa's: +z for the rest pose
    np.testing.assert_allclose(facing_direction(turning_clip([0.0]))[0], [0, 0, 1], atol=1e-12)

    # a body that turns to the source in its last second: 0 there, 90 before
    yaw = np.where(np.arange(t) < t - 30, 0.0, 90.0)
    turn = turning_clip(yaw)
    source = np.array([[5.0, 1.0, 0.0]])  # +x: 90 degrees to the left at rest
    m = FacingError(fps=30, last_seconds=1.0)
    m.update(torch.from_numpy(turn[None]), torch.from_numpy(np.repeat(source[None], t, 1)))
    out = m.compute()
    assert float(out["facing_error_last_deg"]) == pytest.approx(0.0, abs=1e-6)
    assert float(out["facing_error_deg"]) == pytest.approx(45.0, abs=1e-6)


def test_approach_agreement():
    t = 90
    source = torch.tensor([[0.0, 1.0, 5.0]], dtype=torch.float64)
    forward = np.stack([np.zeros(t), np.linspace(0, 2, t)], 1)  # walk 2 m toward the source
    approach = turning_clip(np.zeros(t), forward)
    stay = turning_clip(np.zeros(t))
    avoid = turning_clip(np.zeros(t), -forward)
    clips = lambda *c: torch.from_numpy(np.stack(c))  # noqa: E731
    m = ApproachAgreement(dead_zone=0.1)
    m.update(clips(approach, stay, avoid, approach), clips(approach, stay, avoid, avoid),
             source.expand(4, 3))
    out = m.compute()
    assert float(out["approach_accuracy"]) == pytest.approx(0.75)
    expect = torch.zeros(3, 3, dtype=torch.float64)
    expect[0, 0] = expect[1, 1] = expect[2, 2] = expect[2, 0] = 1
    torch.testing.assert_close(out["approach_confusion"], expect)


def test_swap_consistency_with_mirrored_motion():
    t = 40
    turn = turning_clip(np.linspace(0, 60, t), np.stack([np.linspace(0, 1, t), np.zeros(t)], 1))
    big = turning_clip(np.linspace(0, 270, t))
    orig = np.stack([turn, big])
    m = SwapConsistency()
    m.update(torch.from_numpy(orig), torch.from_numpy(mirror_joints(orig)))
    out = m.compute()
    assert float(out["swap_yaw_error_deg"]) == pytest.approx(0.0, abs=1e-6)
    assert float(out["swap_opposite_fraction"]) == 1.0
    np.testing.assert_allclose(np.rad2deg(net_yaw_change(torch.from_numpy(orig)).numpy()),
                               [60.0, 270.0], atol=1e-6)
    # the same turn under mirrored conditions: not mirrored at all
    bad = SwapConsistency()
    bad.update(torch.from_numpy(orig[:1]), torch.from_numpy(orig[:1]))
    out = bad.compute()
    assert float(out["swap_yaw_error_deg"]) == pytest.approx(120.0, abs=1e-6)
    assert float(out["swap_opposite_fraction"]) == 0.0


def test_mirror_helpers_and_ssl_to_world():
    audio = torch.arange(8.0).reshape(1, 8)
    torch.testing.assert_close(mirror_audio_features(audio),
                               torch.tensor([[4.0, 5, 6, 7, 0, 1, 2, 3]]))
    arr = np.random.default_rng(0).normal(size=(3, 4))
    twice = mirror_audio_features(mirror_audio_features(arr, ("rms", "active")), ("rms", "active"))
    np.testing.assert_array_equal(twice, arr)
    with pytest.raises(ValueError):
        mirror_audio_features(arr, "mfcc")
    np.testing.assert_array_equal(mirror_ssl(np.array([[1.0, 2.0, 3.0]])), [[-1.0, 2.0, 3.0]])
    # mirrored joints face the mirrored way
    clip = turning_clip(np.full(2, 40.0))
    np.testing.assert_allclose(facing_direction(mirror_joints(clip)),
                               mirror_ssl(facing_direction(clip)), atol=1e-12)

    g = torch.Generator().manual_seed(0)
    n, t = 2, 5
    rot = torch.linalg.qr(torch.randn(n, t, 3, 3, generator=g, dtype=torch.float64))[0]
    rot = rot * torch.linalg.det(rot)[..., None, None]  # proper rotations
    pos = torch.randn(n, t, 3, generator=g, dtype=torch.float64)
    world = torch.randn(n, t, 3, generator=g, dtype=torch.float64)
    vec = torch.zeros(n, t, MOTION_DIM, dtype=torch.float64)
    vec[..., 0:3] = pos
    vec[..., 75:81] = matrix_to_6d(rot)
    local = world_to_local_ssl(world, rot, pos)
    torch.testing.assert_close(ssl_to_world(local, vec), world)


# ---------------------------------------------------------------------- stats
def test_mean_ci_against_scipy():
    values = np.random.default_rng(1).normal(size=32)
    mean, half = mean_ci(values)
    lo, hi = scipy.stats.t.interval(0.95, len(values) - 1, loc=values.mean(),
                                    scale=scipy.stats.sem(values))
    assert mean == pytest.approx(values.mean())
    assert half == pytest.approx((hi - lo) / 2, rel=1e-12)
    mean, half = mean_ci(torch.from_numpy(values), method="guo")
    assert half == pytest.approx(1.96 * values.std() / math.sqrt(32), rel=1e-12)
    assert math.isnan(mean_ci([1.0])[1])
    with pytest.raises(ValueError):
        mean_ci(values, method="z")


def test_summarize_flattens_results():
    res = {"R@1": torch.tensor(0.5, dtype=torch.float64),
           "R@1_all": torch.tensor([0.4, 0.6], dtype=torch.float64),
           "fid": torch.tensor(3.0), "approach_confusion": torch.eye(3)}
    out = summarize(res)
    assert set(out) == {"R@1", "R@1_ci", "fid"}
    assert out["R@1"] == pytest.approx(0.5)
    assert out["R@1_ci"] == pytest.approx(mean_ci([0.4, 0.6])[1])
