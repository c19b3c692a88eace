"""mospa.training.losses: each term by hand, foot contact masking, FK sharing and the weight schedule."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mospa.training import losses as L
from mospa.body.rotations import axis_angle_to_matrix
from mospa.body.skeleton import Skeleton
from mospa.data.motion import MotionStats, vector_from_rotations

SK = Skeleton.default()
FEET = [7, 8, 10, 11]  # ankles and feet, written out independently of FOOT_JOINTS


def _motion(b=2, n=9, seed=0, scale=0.4, dtype=torch.float64):
    """Consistent 300-d vectors (positions are the FK of the rotations) of random poses."""
    g = torch.Generator().manual_seed(seed)
    aa = torch.randn(b, n, 25, 3, generator=g, dtype=dtype) * scale
    trans = torch.randn(b, n, 3, generator=g, dtype=dtype) * 0.2
    return vector_from_rotations(axis_angle_to_matrix(aa), trans, SK)


def _walk(steps, seed=0, b=1):
    """Fixed random pose whose root moves by steps[t] (metres, along x) from frame t to t+1."""
    g = torch.Generator().manual_seed(seed)
    aa = (torch.randn(b, 1, 25, 3, generator=g, dtype=torch.float64) * 0.3).expand(
        b, len(steps) + 1, 25, 3)
    x = np.concatenate([[0.0], np.cumsum(steps)])
    trans = torch.zeros(b, len(steps) + 1, 3, dtype=torch.float64)
    trans[..., 0] = torch.from_numpy(x)
    return vector_from_rotations(axis_angle_to_matrix(aa), trans, SK)


def _np(x):
    return x.detach().numpy()


def _mse_delta_np(p, t):
    dp, dt = np.diff(p, axis=-2), np.diff(t, axis=-2)
    return np.mean((p - t) ** 2) + np.mean((dp - dt) ** 2)


def _joints_np(v):
    return _np(v)[..., 0:75].reshape(*v.shape[:-1], 25, 3)


# ---------------------------------------------------------------------- terms by hand
def test_data_traj_rot_by_hand():
    g = torch.Generator().manual_seed(1)
    p = torch.randn(3, 7, 300, generator=g, dtype=torch.float64)
    t = torch.randn(3, 7, 300, generator=g, dtype=torch.float64)
    pn, tn = _np(p), _np(t)
    np.testing.assert_allclose(float(L.data_loss(p, t)), _mse_delta_np(pn, tn), rtol=1e-12)
    np.testing.assert_allclose(float(L.traj_loss(p, t)),
                               _mse_delta_np(pn[..., 0:3], tn[..., 0:3]), rtol=1e-12)
    np.testing.assert_allclose(float(L.rot_loss(p, t)),
                               _mse_delta_np(pn[..., 75:225], tn[..., 75:225]), rtol=1e-12)
    # A constant offset only shows up in the plain term, never in the delta term.
    np.testing.assert_allclose(float(L.data_loss(t + 0.5, t)), 0.25, rtol=1e-12)


def test_fk_joints_match_the_stored_positions():
    v = _motion(seed=2)
    np.testing.assert_allclose(_np(L.fk_joints(v, SK)), _joints_np(v), atol=1e-12)


def test_geo_loss_by_hand_and_zero_for_equal():
    t = _motion(seed=0)
    p = _motion(seed=1)
    assert float(L.geo_loss(t, t.clone(), SK)) == 0.0
    assert float(L.geo_loss(p, t, SK)) > 0.0
    # The vectors are consistent, so their stored positions are the FK the loss computes.
    expected = _mse_delta_np(_joints_np(p).reshape(2, 9, 75), _joints_np(t).reshape(2, 9, 75))
    np.testing.assert_allclose(float(L.geo_loss(p, t, SK)), expected, rtol=1e-9)


def test_geo_loss_uses_predicted_rotations_and_root_only():
    t = _motion(seed=0)
    p = t.clone()
    # Stored positions and velocities of the prediction do not enter FK.
    p[..., 3:75] += 1.0
    p[..., 225:300] -= 1.0
    assert float(L.geo_loss(p, t, SK)) == pytest.approx(0.0, abs=1e-20)
    # Shifting the predicted root by c moves every FK joint by c: mean(c^2) and no velocity.
    c = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
    p = t.clone()
    p[..., 0:3] += c
    np.testing.assert_allclose(float(L.geo_loss(p, t, SK)), float((c**2).mean()), rtol=1e-9)
    # A change of one predicted local rotation moves its children.
    p = t.clone()
    p[..., 75 + 6 * 4: 75 + 6 * 4 + 6] += 0.3  # left knee
    assert float(L.geo_loss(p, t, SK)) > 1e-6


# ---------------------------------------------------------------------- foot
STEPS = [0.005 if i % 3 == 0 else 0.05 for i in range(11)]  # contact at t = 0, 3, 6, 9


def test_foot_contact_from_ground_truth_speed():
    t = _walk(STEPS)
    contact = L.foot_contact(L.fk_joints(t, SK))
    assert contact.shape == (1, 11, 4)
    expected = np.array([i % 3 == 0 for i in range(11)])
    assert (contact.numpy() == expected[None, :, None]).all()


def test_foot_loss_masked_exactly_where_gt_is_slow():
    t = _walk(STEPS)
    p = _motion(b=1, n=12, seed=5)
    pj, tj = _joints_np(p), _joints_np(t)
    speed = np.linalg.norm(np.diff(tj[..., FEET, :], axis=-3), axis=-1)
    contact = speed <= 0.01
    assert 0 < contact.sum() < contact.size
    vel = np.diff(pj[..., FEET, :], axis=-3)
    expected = np.mean((vel * contact[..., None]) ** 2)
    np.testing.assert_allclose(float(L.foot_loss(p, t, SK)), expected, rtol=1e-9)
    # Threshold: below every GT speed nothing is masked in, above every speed all is.
    assert float(L.foot_loss(p, t, SK, threshold=1e-4)) == 0.0
    np.testing.assert_allclose(float(L.foot_loss(p, t, SK, threshold=1.0)),
                               np.mean(vel**2), rtol=1e-9)


def test_foot_loss_zero_for_static_feet_nonzero_otherwise():
    t = _walk(STEPS)
    static = _walk([0.0] * 11, seed=3)
    assert float(L.foot_loss(static, t, SK)) == 0.0
    # Moving only where the ground truth moves fast is not penalised ...
    fast_only = _walk([0.0 if i % 3 == 0 else 0.3 for i in range(11)], seed=3)
    assert float(L.foot_loss(fast_only, t, SK)) == 0.0
    # ... moving where the ground truth is in contact is.
    slip = _walk([0.2 if i % 3 == 0 else 0.0 for i in range(11)], seed=3)
    np.testing.assert_allclose(float(L.foot_loss(slip, t, SK)),
                               (4 * 4 * 0.2**2) / (11 * 4 * 3), rtol=1e-9)


# ---------------------------------------------------------------------- compute_losses
def test_only_requested_terms_and_fk_runs_once(monkeypatch):
    calls = []
    real = Skeleton.fk_6d

    def spy(self, *args, **kwargs):
        calls.append(1)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Skeleton, "fk_6d", spy)
    p, t = _motion(seed=1), _motion(seed=0)
    out = L.compute_losses(p, t, None, ("data", "traj"))
    assert list(out) == ["data", "traj"]
    assert calls == []
    out = L.compute_losses(p, t, SK, ("geo", "foot"))
    assert list(out) == ["geo", "foot"]
    assert len(calls) == 2  # prediction and target, once each, shared by geo and foot
    out = L.compute_losses(p, t, SK)
    assert list(out) == list(L.LOSS_TERMS)
    np.testing.assert_allclose(float(out["foot"]), float(L.foot_loss(p, t, SK)), rtol=1e-12)
    np.testing.assert_allclose(float(out["data"]), float(L.data_loss(p, t)), rtol=1e-12)
    with pytest.raises(ValueError, match="Skeleton"):
        L.compute_losses(p, t, None, ("geo",))


def test_unknown_terms_and_bad_shapes():
    p = t = _motion()
    with pytest.raises(ValueError, match=r"'speed'.*data, geo, foot, traj, rot"):
        L.compute_losses(p, t, SK, ("data", "speed"))
    with pytest.raises(ValueError, match="same shape"):
        L.data_loss(p, t[:, :5])
    with pytest.raises(ValueError, match=r"\(\.\.\., T, 300\)"):
        L.data_loss(p[..., :299], t[..., :299])
    with pytest.raises(ValueError, match="T >= 2"):
        L.data_loss(p[:, :1], t[:, :1])
    with pytest.raises(ValueError, match="mask"):
        L.data_loss(p, t, mask=torch.ones(3))


def test_sample_mask():
    p, t = _motion(b=3, seed=1), _motion(b=3, seed=0)
    full = L.compute_losses(p, t, SK, mask=torch.tensor([True, False, True]))
    sub = L.compute_losses(p[[0, 2]], t[[0, 2]], SK)
    for name in L.LOSS_TERMS:
        np.testing.assert_allclose(float(full[name]), float(sub[name]), rtol=1e-9)
    per = [float(L.data_loss(p[i:i + 1], t[i:i + 1])) for i in range(3)]
    w = L.data_loss(p, t, mask=torch.tensor([2.0, 1.0, 0.0]))
    np.testing.assert_allclose(float(w), (2 * per[0] + per[1]) / 3, rtol=1e-9)
    assert float(L.data_loss(p, t, mask=torch.zeros(3))) == 0.0


def test_denormalize_before_fk_terms():
    p, t = _motion(seed=1), _motion(seed=0)
    stats = MotionStats.from_vectors([t, p])
    pn, tn = stats.normalize(p), stats.normalize(t)
    raw = L.compute_losses(p, t, SK)
    normed = L.compute_losses(pn, tn, SK, denormalize=stats.denormalize)
    for name in ("geo", "foot"):
        np.testing.assert_allclose(float(normed[name]), float(raw[name]), rtol=1e-9)
    # The other terms are in the network's (normalised) space.
    np.testing.assert_allclose(float(normed["data"]), float(L.data_loss(pn, tn)), rtol=1e-12)
    assert abs(float(normed["data"]) - float(raw["data"])) > 1e-6


def test_gradients_finite():
    t = _motion(seed=0, dtype=torch.float32)
    for p0 in (_motion(seed=1, dtype=torch.float32), t.clone()):
        p = p0.clone().requires_grad_(True)
        out = L.compute_losses(p, t, SK)
        L.total_loss(out, {**L.PAPER_LOSS_WEIGHTS, "root": 1.0, "accel": 1.0}).backward()
        assert torch.isfinite(p.grad).all()
    assert p.grad.abs().sum() == 0  # at pred == target every term is at its minimum
    p = _motion(seed=1, dtype=torch.float32).requires_grad_(True)
    L.compute_losses(p, t, SK, ("geo",))["geo"].backward()
    assert p.grad[..., 75:225].abs().sum() > 0 and p.grad[..., 0:3].abs().sum() > 0
    assert p.grad[..., 3:75].abs().sum() == 0  # geo reads only rotations and root


# ---------------------------------------------------------------------- weights
def test_paper_schedule():
    base, sched = L.PAPER_LOSS_WEIGHTS, L.PAPER_LOSS_SCHEDULE
    ones = {name: 1.0 for name in ("data", "geo", "foot", "traj", "rot")}
    raised = {**ones, "traj": 3.0, "rot": 3.0}
    assert L.weights_at_epoch(base, sched, 0) == ones
    # epochs count from 1 here (the release's `epoch >= 5000`, epoch = index + 1); the module
    # passes current_epoch + 1 (tests/test_training.py)
    assert L.weights_at_epoch(base, sched, 4999) == ones
    assert L.weights_at_epoch(base, sched, 5000) == raised
    assert L.weights_at_epoch(base, sched, 5999) == raised
    # Pure: no state carried from a later epoch to an earlier one, inputs untouched.
    assert L.weights_at_epoch(base, sched, 0) == ones
    assert base == ones and sched == [{"epoch": 5000, "weights": {"traj": 3.0, "rot": 3.0}}]


def test_overlapping_schedule_entries():
    base = {"data": 1.0, "traj": 1.0, "rot": 1.0}
    sched = [  # deliberately out of order
        {"epoch": 10, "weights": {"traj": 2.0}},
        {"epoch": 5, "weights": {"traj": 5.0, "rot": 4.0}},
        {"epoch": 10, "weights": {"traj": 7.0, "geo": 0.5}},
    ]
    assert L.weights_at_epoch(base, sched, 4) == base
    assert L.weights_at_epoch(base, sched, 7) == {"data": 1.0, "traj": 5.0, "rot": 4.0}
    # Both epoch-10 entries apply in list order, over the epoch-5 one.
    assert L.weights_at_epoch(base, sched, 10) == {"data": 1.0, "traj": 7.0, "rot": 4.0, "geo": 0.5}
    assert L.weights_at_epoch(base, None, 10) == base
    # Epoch order, not list order: the later epoch wins even when listed first.
    late_first = [{"epoch": 10, "weights": {"traj": 2.0}}, {"epoch": 5, "weights": {"traj": 5.0}}]
    assert L.weights_at_epoch(base, late_first, 10)["traj"] == 2.0
    assert L.weights_at_epoch(base, late_first, 9)["traj"] == 5.0


def test_schedule_errors():
    with pytest.raises(ValueError, match=r"'dat'.*data, geo, foot, traj, rot"):
        L.weights_at_epoch({"dat": 1.0}, [], 0)
    # Unknown names in an entry fail even before that entry's epoch.
    with pytest.raises(ValueError, match=r"'trajectory'.*valid terms"):
        L.weights_at_epoch({"data": 1.0}, [{"epoch": 100, "weights": {"trajectory": 3}}], 0)
    with pytest.raises(ValueError, match="epoch"):
        L.weights_at_epoch({"data": 1.0}, [{"weights": {"data": 2}}], 0)
    with pytest.raises(ValueError, match=">= 0"):
        L.weights_at_epoch({"data": -1.0}, [], 0)


def test_total_loss_and_active_terms():
    losses = {"data": torch.tensor(2.0), "traj": torch.tensor(0.5)}
    assert float(L.total_loss(losses, {"data": 1.0, "traj": 3.0, "geo": 0.0})) == 3.5
    with pytest.raises(ValueError, match="not computed"):
        L.total_loss(losses, {"data": 1.0, "traj": 1.0, "geo": 1.0})
    with pytest.raises(ValueError, match="no weight"):
        L.total_loss(losses, {"data": 1.0})
    with pytest.raises(ValueError, match="'speed'"):
        L.total_loss({"speed": torch.tensor(1.0)}, {"speed": 1.0})
    assert L.active_terms({"rot": 3.0, "data": 1.0, "geo": 0.0}) == ("data", "rot")


def test_root_term_is_the_mse_of_the_root_dims_with_delta():
    """loss term "root": root position 0:3, root rotation 75:81, root velocity 225:228 and their
    frame deltas, against a numpy formula; the other 288 dims do not enter it."""
    p, t = _motion(seed=1), _motion(seed=0)
    idx = [0, 1, 2, 75, 76, 77, 78, 79, 80, 225, 226, 227]
    assert list(L.ROOT_DIMS) == idx
    a, b = p.numpy()[..., idx], t.numpy()[..., idx]
    expect = ((a - b) ** 2).mean() + ((np.diff(a, axis=-2) - np.diff(b, axis=-2)) ** 2).mean()
    out = L.compute_losses(p, t, None, ("root",))
    np.testing.assert_allclose(float(out["root"]), expect, rtol=1e-12)
    q = p.clone()
    q[..., 3:75] += 1.0
    q[..., 81:225] -= 0.5
    np.testing.assert_allclose(float(L.compute_losses(q, t, None, ("root",))["root"]), expect, rtol=1e-12)
    # not one of the paper's weights
    assert "root" not in L.PAPER_LOSS_WEIGHTS


def test_accel_term_is_the_fk_joints_second_difference_against_numpy():
    """accel: MSE of the FK joints' second difference over frames, prediction against target
    (numpy on the same FK joints), masked like the others; not one of the paper's weights; a
    smooth prediction of a jittery target (or the reverse) costs, the target itself does not."""
    p, t = _motion(seed=1), _motion(seed=0)
    pj, tj = (L.fk_joints(x, SK).numpy() for x in (p, t))
    expect = ((np.diff(pj, n=2, axis=-3) - np.diff(tj, n=2, axis=-3)) ** 2).mean()
    out = L.compute_losses(p, t, SK, ("accel",))
    np.testing.assert_allclose(float(out["accel"]), expect, rtol=1e-9)
    assert float(L.compute_losses(t, t, SK, ("accel",))["accel"]) == 0.0
    m = torch.tensor([True, False])
    sub = L.compute_losses(p[:1], t[:1], SK, ("accel",))["accel"]
    np.testing.assert_allclose(float(L.compute_losses(p, t, SK, ("accel",), mask=m)["accel"]), float(sub), rtol=1e-9)
    assert "accel" not in L.PAPER_LOSS_WEIGHTS and "accel" in L.FK_TERMS
    with pytest.raises(ValueError, match="T >= 3"):
        L.accel_loss_from_joints(torch.zeros(1, 2, 25, 3), torch.zeros(1, 2, 25, 3))
