"""Reaction metrics (mospa.evaluation.metrics.reaction) against numpy formulas on hand-made motions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mospa.body.skeleton import Skeleton
from mospa.evaluation.metrics.reaction import (
    body_motion_about_root,
    genre_swap,
    mean_joint_speed,
    mirrored_turn,
    reaction_by_situation,
    reaction_latency_s,
    reaction_summary,
    same_turn,
    source_azimuth_deg,
    turns_toward,
    yaw_change_deg,
)
from mospa.evaluation.metrics.spatial import mirror_joints

T = 60


def _yawed(yaw_deg: np.ndarray, shift: np.ndarray | None = None) -> np.ndarray:
    """(T,) yaw per frame -> (T, 25, 3): the rest skeleton turned about +y (a turns +z toward +x)."""
    rest = Skeleton.default().rest_joints.numpy()
    a = np.deg2rad(yaw_deg)[:, None]
    x, y, z = rest[None, :, 0], rest[:, 1], rest[None, :, 2]
    out = np.stack([x * np.cos(a) + z * np.sin(a), np.broadcast_to(y, (len(yaw_deg), rest.shape[0])), -x * np.sin(a) + z * np.cos(a)], -1)
    if shift is not None:
        out = out + shift[:, None, :]
    return out


def _clips(final_yaws) -> torch.Tensor:
    return torch.from_numpy(np.stack([_yawed(np.linspace(0.0, f, T)) for f in final_yaws]))


def test_yaw_change_matches_the_turn_given():
    finals = [0.0, 35.0, -70.0, 200.0]  # beyond 180 degrees is kept
    np.testing.assert_allclose(yaw_change_deg(_clips(finals)).numpy(), finals, atol=1e-6)


def test_source_azimuth_positive_to_the_left():
    ssl = torch.tensor([[1.0, 0.0, 1.0], [-2.0, 0.3, 0.0], [0.0, 0.0, -1.0]], dtype=torch.float64)
    expected = np.degrees(np.arctan2(ssl[:, 0].numpy(), ssl[:, 2].numpy()))
    np.testing.assert_allclose(source_azimuth_deg(ssl).numpy(), expected)
    np.testing.assert_allclose(source_azimuth_deg(ssl[:, None].expand(3, 5, 3)).numpy(), expected)


def test_turn_toward_and_mirror_masks():
    yaw = torch.tensor([30.0, -30.0, 10.0, 40.0])
    az = torch.tensor([50.0, 50.0, 50.0, -20.0])
    assert turns_toward(yaw, az).tolist() == [True, False, False, False]
    assert mirrored_turn(yaw, torch.tensor([-25.0, 25.0, -30.0, 40.0])).tolist() == [True, True, False, False]


def test_summary_rates_ratio_and_swap():
    gt = _clips([60.0, -60.0, 45.0, 5.0])                  # three turning clips, one still
    model = _clips([50.0, 30.0, 0.0, 0.0])                 # toward, away, none, none
    mirrored = torch.stack([mirror_joints(c) for c in model])  # an exact mirror of the model
    ssl = torch.tensor([[1.0, 0, 1], [-1.0, 0, 1], [1.0, 0, 0.2], [0.0, 0, 1]], dtype=torch.float64)
    r = reaction_summary(model, gt, ssl, mirrored_joints=mirrored)
    assert r["turning_clips"] == 3
    assert r["gt_turn_toward"] == pytest.approx(1.0)
    assert r["turn_toward"] == pytest.approx(1 / 3)
    assert r["yaw_ratio"] == pytest.approx((50 + 30) / (60 + 60 + 45 + 5), rel=1e-6)
    # the mirror turns the other way in the two clips that turn; clip 3 does not turn at all
    assert r["swap_mirror"] == pytest.approx(2 / 3)
    # a model that turns nowhere (the mean pose) scores 0 on all three
    still = _clips([0.0] * 4)
    r0 = reaction_summary(still, gt, ssl, mirrored_joints=still)
    assert (r0["turn_toward"], r0["yaw_ratio"], r0["swap_mirror"]) == (0.0, 0.0, 0.0)
    assert r0["turn_agreement"] == 0.0


def test_turn_agreement_follows_the_ground_truths_direction_not_the_source():
    assert same_turn(torch.tensor([30.0, -30.0, 10.0, -40.0]), torch.tensor([50.0, 50.0, 50.0, -25.0])).tolist() \
        == [True, False, False, True]
    # clip 1 flees: its ground truth turns away from a source on its right
    gt = _clips([60.0, 70.0, 45.0])
    ssl = torch.tensor([[1.0, 0, 1], [-1.0, 0, 1], [1.0, 0, 0.2]], dtype=torch.float64)
    toward = _clips([50.0, -50.0, 40.0])  # always toward the source
    r = reaction_summary(toward, gt, ssl)
    assert r["gt_turn_toward"] == pytest.approx(2 / 3) and r["turn_toward"] == pytest.approx(1.0)
    assert r["turn_agreement"] == pytest.approx(2 / 3)
    r = reaction_summary(gt, gt, ssl)
    assert r["turn_agreement"] == pytest.approx(1.0) and r["turn_toward"] == pytest.approx(2 / 3)


def test_speed_latency_and_genre_order():
    n_frames = 90
    base = _yawed(np.zeros(n_frames))
    clips, active = [], []
    # genre 0 moves slowly and late, genre 2 fast and early; sound starts at frame 10
    for g, (start, v) in enumerate([(40, 0.5), (25, 1.0), (15, 2.0)]):
        shift = np.zeros((n_frames, 3))
        steps = np.clip(np.arange(n_frames) - start, 0, None) * v / 30.0
        shift[:, 0] = steps
        clips.append(base + shift[:, None, :])
        a = np.zeros(n_frames, bool)
        a[10:] = True
        active.append(a)
    joints = torch.from_numpy(np.stack(clips))
    act = torch.from_numpy(np.stack(active))
    speed = mean_joint_speed(joints)
    np.testing.assert_allclose(speed[:, -1].numpy(), [0.5, 1.0, 2.0], atol=1e-9)
    lat = reaction_latency_s(joints, act)
    # first moving frame index f has speed (f -> f+1) > 0.25: f = start
    np.testing.assert_allclose(lat.numpy(), [(40 - 10) / 30, (25 - 10) / 30, (15 - 10) / 30], atol=1e-9)
    r = reaction_summary(joints, joints, torch.tensor([[0.0, 0, 1]] * 3), genre=torch.tensor([0, 1, 2]), active=act)
    assert r["speed_ordered"] and r["latency_ordered"]
    r_bad = reaction_summary(joints, joints, torch.tensor([[0.0, 0, 1]] * 3), genre=torch.tensor([2, 1, 0]), active=act)
    assert not r_bad["speed_ordered"] and not r_bad["latency_ordered"]
    no_sound = reaction_latency_s(joints, torch.zeros_like(act))
    assert torch.isnan(no_sound).all()
    assert math.isclose(r["per_genre"]["neutral"]["latency_s"], 0.5, abs_tol=1e-9)


def test_turning_share_genre_gap_and_the_body_columns_against_numpy():
    """turning_share counts every clip that turns by more than 20 degrees; genre_speed_gap is the
    sensitive genre's mean speed minus the dull one's; the body columns are the limbs' speed and
    acceleration about the root, a numpy formula here, blind to where the body goes."""
    rng = np.random.default_rng(4)
    base = _clips([0.0, 45.0, -90.0, 10.0]).numpy()  # two of four turn by more than 20 degrees
    wobble = base + rng.normal(scale=0.01, size=base.shape)
    carried = wobble + np.linspace(0.0, 3.0, T)[None, :, None, None]  # the same limbs, the body carried 3 m
    joints, gt = torch.from_numpy(wobble), torch.from_numpy(base)
    r = reaction_summary(joints, gt, torch.tensor([[1.0, 0, 1]] * 4), genre=torch.tensor([0, 1, 2, 2]))
    assert r["turning_share"] == 0.5 and r["gt_turning_share"] == 0.5
    rel = wobble[:, :, 1:] - wobble[:, :, :1]
    vel = np.diff(rel, axis=1) * 30.0
    acc = np.diff(vel, axis=1) * 30.0
    assert math.isclose(r["joint_speed"], np.linalg.norm(vel, axis=-1).mean(), rel_tol=1e-9)
    assert math.isclose(r["joint_accel"], np.linalg.norm(acc, axis=-1).mean(), rel_tol=1e-9)
    assert r["joint_accel"] > 5 * r["gt_joint_accel"]  # the wobble: jitter shows as acceleration
    speed, accel = body_motion_about_root(torch.from_numpy(carried))
    assert np.allclose(speed.numpy(), np.linalg.norm(vel, axis=-1).mean(axis=(1, 2)))
    assert np.allclose(accel.numpy(), np.linalg.norm(acc, axis=-1).mean(axis=(1, 2)))
    sp = mean_joint_speed(joints).mean(dim=1).numpy()
    assert math.isclose(r["genre_speed_gap"], sp[2:].mean() - sp[0], rel_tol=1e-9)


def test_reaction_by_situation_counts_each_situation_by_hand():
    """Per situation: the turning share, the turn-toward rate over that situation's turning clips
    and the mean joint speed, model and ground truth, counted here from the known turns."""
    gt = _clips([60.0, -60.0, 45.0, 5.0, -50.0, 0.0])       # turning: 0, 1, 2, 4
    model = _clips([50.0, 30.0, 0.0, 0.0, -40.0, 25.0])     # toward, away, none, none, toward, turns
    ssl = torch.tensor([[1.0, 0, 1], [-1.0, 0, 1], [1.0, 0, 0.2], [0.0, 0, 1], [-1.0, 0, 1], [1.0, 0, 1]],
                       dtype=torch.float64)
    sit = {"genre": ["dull", "dull", "sensitive", "sensitive", "sensitive", "dull"], "source": ["static"] * 6}
    out = reaction_by_situation(model, gt, ssl, sit)
    dull, sens = out["genre"]["dull"], out["genre"]["sensitive"]
    assert (dull["clips"], dull["turning_clips"], sens["clips"], sens["turning_clips"]) == (3, 2, 3, 2)
    # dull: clips 0 (toward), 1 (away), 5 (the model turns 25 deg, the ground truth stands)
    assert dull["turn_toward"] == pytest.approx(0.5) and dull["gt_turn_toward"] == pytest.approx(1.0)
    assert dull["turning_share"] == pytest.approx(1.0) and dull["gt_turning_share"] == pytest.approx(2 / 3)
    # sensitive: clip 2 (none), 3 (still, not turning), 4 (toward)
    assert sens["turn_toward"] == pytest.approx(0.5) and sens["turning_share"] == pytest.approx(1 / 3)
    speed = mean_joint_speed(model).mean(dim=1).numpy()
    gt_speed = mean_joint_speed(gt).mean(dim=1).numpy()
    assert dull["speed"] == pytest.approx(speed[[0, 1, 5]].mean()) and sens["gt_speed"] == pytest.approx(gt_speed[[2, 3, 4]].mean())
    everything = out["source"]["static"]
    whole = reaction_summary(model, gt, ssl)
    assert everything["turn_toward"] == pytest.approx(whole["turn_toward"]) and everything["clips"] == 6
    with pytest.raises(ValueError, match=r"situations\['genre'\]: 2 labels for 6 clips"):
        reaction_by_situation(model, gt, ssl, {"genre": ["dull", "dull"]})


def test_genre_swap_compares_each_clip_with_itself_against_numpy():
    rng = np.random.default_rng(5)
    lo = torch.from_numpy(rng.normal(size=(4, 20, 25, 3)) * 0.01)
    hi = lo.clone()
    hi[1:, :, :, 0] += torch.arange(20, dtype=torch.float64)[:, None] * 0.02  # clips 1-3 walk 0.6 m/s along x
    r = genre_swap(lo, hi)

    def speed(j):  # per clip: mean over frames and joints of |frame-to-frame step| x 30 fps
        return (np.linalg.norm(np.diff(j, axis=1), axis=-1) * 30).mean(axis=(1, 2))

    diff = speed(hi.numpy()) - speed(lo.numpy())
    assert r["genre_swap_gap"] == pytest.approx(diff.mean(), rel=1e-9)
    assert r["genre_swap_faster"] == pytest.approx(0.75)  # clip 0 is the same both times: not faster
    same = genre_swap(lo, lo)  # a model that ignores its genre
    assert same == {"genre_swap_gap": 0.0, "genre_swap_faster": 0.0}
    with pytest.raises(ValueError, match="low_joints and high_joints"):
        genre_swap(lo, hi[:, :10])
