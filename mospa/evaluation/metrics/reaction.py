"""Does the character react? Turn-toward-source, yaw magnitude, swap mirroring, genre ordering.

Pure functions on joint positions (N, T, 25, 3) in metres at 30 fps, the conventions of
`mospa.evaluation.metrics.spatial` (yaw positive toward +x, the body's left at rest; azimuth of a local
source `atan2(x, z)`, positive to the left). These are the numbers the learning benchmark and
the demo print; each is also meaningful on the ground truth, which is always printed beside.

- **turn-toward rate**: among the clips whose ground truth turns by more than ``turn_deg``
  (net yaw change over the clip), the fraction whose motion turns by more than ``turn_deg`` in
  the direction of the source's azimuth at frame 0 (a source on the left needs a left turn).
- **turn agreement**: among the same turning clips, the fraction whose motion turns by more
  than ``turn_deg`` in the ground truth's own direction. Where the data turns away (a
  character fleeing a blast), turning toward is wrong and this counts it so; the turn-toward
  rate of the ground truth itself is then below 1.
- **yaw ratio**: mean |net yaw change| of the motion over mean |net yaw change| of the ground
  truth, over every clip (1 = turns as much as the data; a mean pose gives 0).
- **swap mirror rate**: among the same turning clips, the fraction where the motion for the
  mirrored conditions (ears swapped, SSL x -> -x) and the motion for the original ones both
  turn by more than ``turn_deg`` and in opposite directions.
- **speed** per genre: mean joint speed (m/s); **latency** per genre: seconds from the sound's
  onset (first active frame) to the first frame whose mean joint speed exceeds
  ``react_speed`` m/s (clips without onset or reaction left out). The synthetic data makes
  dull < neutral < sensitive in speed and the reverse in latency.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import torch
from torch import Tensor

from mospa.body import source_frame
from mospa.data.motion import MOTION_FPS
from mospa.evaluation.metrics.spatial import net_yaw_change

TURN_DEG = 20.0
REACT_SPEED = 0.25  # m/s, mean over the 25 joints


def _joints(x: Tensor, name: str) -> Tensor:
    if not torch.is_tensor(x) or x.dim() != 4 or tuple(x.shape[-2:]) != (25, 3):
        raise ValueError(f"{name}: expected joints (N, T, 25, 3), got {getattr(x, 'shape', type(x))}")
    return x.detach().double()


def yaw_change_deg(joints: Tensor) -> Tensor:
    """(N, T, 25, 3) -> (N,) net yaw change in degrees (turns beyond 180 degrees kept)."""
    return torch.rad2deg(net_yaw_change(_joints(joints, "joints")))


def source_azimuth_deg(ssl_local: Tensor) -> Tensor:
    """(N, T, 3) or (N, 3) local SSL -> (N,) azimuth at frame 0, degrees, positive to the left."""
    s = ssl_local.detach().double()
    s = s[:, 0] if s.dim() == 3 else s
    return source_frame.azimuth_deg(s)


def turns_toward(yaw_deg: Tensor, azimuth_deg: Tensor, turn_deg: float = TURN_DEG) -> Tensor:
    """(N,) bool: turned by more than ``turn_deg`` toward the side the source was on."""
    return (yaw_deg.abs() > turn_deg) & (torch.sign(yaw_deg) == torch.sign(azimuth_deg))


def same_turn(yaw_deg: Tensor, gt_yaw_deg: Tensor, turn_deg: float = TURN_DEG) -> Tensor:
    """(N,) bool: turned by more than ``turn_deg`` in the ground truth's direction."""
    return (yaw_deg.abs() > turn_deg) & (torch.sign(yaw_deg) == torch.sign(gt_yaw_deg))


def mirrored_turn(yaw_deg: Tensor, yaw_mirrored_deg: Tensor, turn_deg: float = TURN_DEG) -> Tensor:
    """(N,) bool: both turn by more than ``turn_deg``, in opposite directions."""
    return (yaw_deg.abs() > turn_deg) & (yaw_mirrored_deg.abs() > turn_deg) & (yaw_deg * yaw_mirrored_deg < 0)


def mean_joint_speed(joints: Tensor, fps: float = MOTION_FPS) -> Tensor:
    """(N, T, 25, 3) -> (N, T-1) mean joint speed per frame, m/s."""
    j = _joints(joints, "joints")
    return (j[:, 1:] - j[:, :-1]).norm(dim=-1).mean(dim=-1) * fps


def body_motion_about_root(joints: Tensor, fps: float = MOTION_FPS) -> tuple[Tensor, Tensor]:
    """(N, T, 25, 3) -> per clip (N,) mean joint speed (m/s) and mean joint acceleration (m/s^2)
    of the 24 joints about the root (the pelvis subtracted: how the limbs move, not where the
    body goes); first and second forward differences over frames."""
    j = _joints(joints, "joints")
    rel = j[:, :, 1:] - j[:, :, :1]
    vel = (rel[:, 1:] - rel[:, :-1]) * fps
    acc = (vel[:, 1:] - vel[:, :-1]) * fps
    return vel.norm(dim=-1).mean(dim=(1, 2)), acc.norm(dim=-1).mean(dim=(1, 2))


def reaction_latency_s(joints: Tensor, active: Tensor, fps: float = MOTION_FPS,
                       react_speed: float = REACT_SPEED) -> Tensor:
    """(N,) seconds from the first active audio frame to the first frame at or after it whose
    mean joint speed exceeds ``react_speed``; NaN where there is no onset or no reaction."""
    speed = mean_joint_speed(joints, fps)
    act = torch.as_tensor(active).detach().bool()
    if act.shape != speed.shape[:1] + (speed.shape[1] + 1,):
        raise ValueError(f"active: expected (N, T) = {tuple(speed.shape[:1]) + (speed.shape[1] + 1,)}, "
                         f"got {tuple(act.shape)}")
    out = torch.full((speed.shape[0],), math.nan, dtype=torch.float64)
    for i in range(speed.shape[0]):
        on = torch.nonzero(act[i]).flatten()
        if on.numel() == 0:
            continue
        t0 = int(on[0])
        moving = torch.nonzero(speed[i, t0:] > react_speed).flatten()
        if moving.numel():
            out[i] = float(moving[0]) / fps
    return out


def _nanmean(x: Tensor) -> float:
    x = x[~torch.isnan(x)]
    return float(x.mean()) if x.numel() else math.nan


def _ordered(values: Sequence[float], increasing: bool) -> bool:
    v = [x for x in values]
    if any(math.isnan(x) for x in v):
        return False
    return all((a < b) if increasing else (a > b) for a, b in zip(v, v[1:]))


def reaction_summary(
    joints: Tensor,
    gt_joints: Tensor,
    ssl_local: Tensor,
    *,
    mirrored_joints: Tensor | None = None,
    genre: Tensor | None = None,
    active: Tensor | None = None,
    genre_names: Sequence[str] = ("dull", "neutral", "sensitive"),
    turn_deg: float = TURN_DEG,
    fps: float = MOTION_FPS,
) -> dict[str, Any]:
    """Every number of the module docstring for one set of motions (and the ground truth's own).

    Keys: ``clips``, ``turning_clips``, ``turn_toward`` and ``gt_turn_toward`` (rates over the
    turning clips), ``turn_agreement``, ``yaw_ratio``, ``mean_abs_yaw_deg`` and ``gt_mean_abs_yaw_deg``,
    ``turning_share`` / ``gt_turning_share`` (the share of ALL clips that turn by more than
    ``turn_deg``), the body columns ``joint_speed`` / ``joint_accel`` and their ``gt_``
    (:func:`body_motion_about_root`, means over clips), ``swap_mirror`` (when
    ``mirrored_joints``), and with ``genre``: ``per_genre`` {name: {speed, gt_speed, latency_s,
    gt_latency_s}}, ``speed_ordered`` / ``gt_speed_ordered`` (dull < neutral < sensitive),
    ``genre_speed_gap`` / ``gt_genre_speed_gap`` (sensitive minus dull mean speed, m/s) and,
    with ``active``, ``latency_ordered`` / ``gt_latency_ordered``.
    """
    dy = yaw_change_deg(joints)
    dy_gt = yaw_change_deg(gt_joints)
    if dy.shape != dy_gt.shape:
        raise ValueError(f"joints and gt_joints: {tuple(joints.shape)} vs {tuple(gt_joints.shape)}")
    az = source_azimuth_deg(ssl_local)
    turning = dy_gt.abs() > turn_deg
    k = int(turning.sum())

    def rate(mask: Tensor) -> float:
        return float(mask[turning].double().mean()) if k else math.nan

    gt_mean = float(dy_gt.abs().mean())
    out: dict[str, Any] = {
        "clips": int(dy.numel()),
        "turning_clips": k,
        "turn_toward": rate(turns_toward(dy, az, turn_deg)),
        "gt_turn_toward": rate(turns_toward(dy_gt, az, turn_deg)),
        "turn_agreement": rate(same_turn(dy, dy_gt, turn_deg)),
        "yaw_ratio": float(dy.abs().mean()) / gt_mean if gt_mean > 0 else math.nan,
        "mean_abs_yaw_deg": float(dy.abs().mean()),
        "gt_mean_abs_yaw_deg": gt_mean,
        "turning_share": float((dy.abs() > turn_deg).double().mean()),
        "gt_turning_share": float(turning.double().mean()),
    }
    speed, accel = body_motion_about_root(joints, fps)
    gt_speed_r, gt_accel = body_motion_about_root(gt_joints, fps)
    out.update(joint_speed=float(speed.mean()), gt_joint_speed=float(gt_speed_r.mean()),
               joint_accel=float(accel.mean()), gt_joint_accel=float(gt_accel.mean()))
    if mirrored_joints is not None:
        out["swap_mirror"] = rate(mirrored_turn(dy, yaw_change_deg(mirrored_joints), turn_deg))
    if genre is not None:
        g = torch.as_tensor(genre).long().flatten()
        speed = mean_joint_speed(joints, fps).mean(dim=1)
        gt_speed = mean_joint_speed(gt_joints, fps).mean(dim=1)
        lat = reaction_latency_s(joints, active, fps) if active is not None else None
        gt_lat = reaction_latency_s(gt_joints, active, fps) if active is not None else None
        per: dict[str, Mapping[str, float]] = {}
        for i, name in enumerate(genre_names):
            sel = g == i
            per[name] = {
                "clips": int(sel.sum()),
                "speed": float(speed[sel].mean()) if sel.any() else math.nan,
                "gt_speed": float(gt_speed[sel].mean()) if sel.any() else math.nan,
                "latency_s": _nanmean(lat[sel]) if lat is not None else math.nan,
                "gt_latency_s": _nanmean(gt_lat[sel]) if gt_lat is not None else math.nan,
            }
        out["per_genre"] = per
        out["speed_ordered"] = _ordered([per[n]["speed"] for n in genre_names], increasing=True)
        out["gt_speed_ordered"] = _ordered([per[n]["gt_speed"] for n in genre_names], increasing=True)
        # the last genre's mean speed over the first's (sensitive - dull), m/s
        out["genre_speed_gap"] = per[genre_names[-1]]["speed"] - per[genre_names[0]]["speed"]
        out["gt_genre_speed_gap"] = per[genre_names[-1]]["gt_speed"] - per[genre_names[0]]["gt_speed"]
        if active is not None:
            out["latency_ordered"] = _ordered([per[n]["latency_s"] for n in genre_names], increasing=False)
            out["gt_latency_ordered"] = _ordered([per[n]["gt_latency_s"] for n in genre_names], increasing=False)
    return out



def genre_swap(low_joints: Tensor, high_joints: Tensor, fps: float = MOTION_FPS) -> dict[str, float]:
    """The genre's effect on the same clips, a paired counterfactual (like the swap mirror for
    direction): every test clip generated twice with the same start noise and inputs, once as the
    first genre (dull) and once as the last (sensitive). Returns ``genre_swap_gap``, the mean over
    clips of the sensitive minus the dull generation's mean joint speed (m/s,
    :func:`mean_joint_speed`), and ``genre_swap_faster``, the share of clips whose sensitive
    generation moves faster. A model that ignores its genre gives exactly 0 and 0. The ordering
    across clips (``speed_ordered``, ``genre_speed_gap``) compares different clips, whose sounds
    and sources move them more than their genre does; this compares each clip with itself."""
    lo = _joints(low_joints, "low_joints")
    hi = _joints(high_joints, "high_joints")
    if lo.shape != hi.shape:
        raise ValueError(f"low_joints and high_joints: {tuple(lo.shape)} vs {tuple(hi.shape)}")
    diff = mean_joint_speed(hi, fps).mean(dim=1) - mean_joint_speed(lo, fps).mean(dim=1)
    return {"genre_swap_gap": float(diff.mean()), "genre_swap_faster": float((diff > 0).double().mean())}


def reaction_by_situation(
    joints: Tensor,
    gt_joints: Tensor,
    ssl_local: Tensor,
    situations: Mapping[str, Sequence[str]],
    *,
    turn_deg: float = TURN_DEG,
    fps: float = MOTION_FPS,
) -> dict[str, dict[str, dict[str, float]]]:
    """The reaction numbers of each situation, model next to ground truth.

    ``situations``: {axis: one label per clip} (e.g. ``{"source": ["static", "moving", ...],
    "genre": [...]}``). Returns {axis: {label: {clips, turning_clips, turning_share,
    gt_turning_share, turn_toward, gt_turn_toward, speed, gt_speed}}}: the numbers of
    :func:`reaction_summary` on that label's clips alone (turn-toward over the label's turning
    clips, NaN where it has none), and the mean joint speed (m/s, :func:`mean_joint_speed`).
    """
    n = int(_joints(joints, "joints").shape[0])
    out: dict[str, dict[str, dict[str, float]]] = {}
    speed = mean_joint_speed(joints, fps).mean(dim=1)
    gt_speed = mean_joint_speed(gt_joints, fps).mean(dim=1)
    for axis, labels in situations.items():
        labels = list(labels)
        if len(labels) != n:
            raise ValueError(f"situations[{axis!r}]: {len(labels)} labels for {n} clips")
        out[axis] = {}
        for label in sorted(set(labels)):
            sel = torch.tensor([lab == label for lab in labels])
            s = reaction_summary(joints[sel], gt_joints[sel], ssl_local[sel], turn_deg=turn_deg, fps=fps)
            out[axis][label] = {
                "clips": int(sel.sum()), "turning_clips": s["turning_clips"],
                "turning_share": s["turning_share"], "gt_turning_share": s["gt_turning_share"],
                "turn_toward": s["turn_toward"], "gt_turn_toward": s["gt_turn_toward"],
                "speed": float(speed[sel].mean()), "gt_speed": float(gt_speed[sel].mean()),
            }
    return out


__all__ = [
    "TURN_DEG",
    "body_motion_about_root",
    "REACT_SPEED",
    "yaw_change_deg",
    "source_azimuth_deg",
    "turns_toward",
    "mirrored_turn",
    "mean_joint_speed",
    "genre_swap",
    "reaction_latency_s",
    "reaction_summary",
    "reaction_by_situation",
]
