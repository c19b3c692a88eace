"""Metrics on joint positions: APD, MPJPE variants, foot skating, PFC, penetration/floating.

Inputs are world joint positions in metres, (N, T, J, 3) with Y up and the ground at
``y = ground`` (default 0; `mospa eval` passes the floor `estimate_floor` finds in the
ground truth, or ``eval.floor``), or 300-d motion vectors (N, T, 300) (see `mospa.evaluation.metrics.common`).
Foot metrics index the joints by name from `mospa.body.joints` (ankles 7/8, feet 10/11).

Returned keys:

- `APD`: ``apd`` (metres, Frobenius norm of a (T x 3J) difference).
- `MPJPE`: ``mpjpe`` / ``r_mpjpe`` / ``pa_mpjpe`` / ``m_mpjpe`` / ``t_mpjpe`` for mode global /
  root_relative / procrustes / mean (the release's M-MPJPE) / time_mean, in mm (``scale`` = 1000
  per metre).
- `FootSkating`: ``skating_ratio``, ``skating_ratio_avg``, ``skating_ratio_gmd``.
- `PFC`: ``pfc``.
- `PenetrationFloating`: ``penetration``, ``floating`` (mm).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from mospa.body.joints import FOOT_JOINTS, JOINT_NAMES
from mospa.data.motion import MOTION_FPS
from mospa.evaluation.metrics.common import EvalMetric, check_joints, check_same_shape, make_rows, ordered_rows

LEFT_ANKLE = JOINT_NAMES.index("left_ankle")
RIGHT_ANKLE = JOINT_NAMES.index("right_ankle")
LEFT_FOOT = JOINT_NAMES.index("left_foot")
RIGHT_FOOT = JOINT_NAMES.index("right_foot")
ROOT = JOINT_NAMES.index("pelvis")
UP_AXIS = 1  # Y up
HORIZONTAL = (0, 2)

MPJPE_MODES = {
    "global": "mpjpe",
    "root_relative": "r_mpjpe",
    "procrustes": "pa_mpjpe",
    "mean": "m_mpjpe",
    "time_mean": "t_mpjpe",
}


# ---------------------------------------------------------------------- APD
def average_pairwise_distance(x: Tensor) -> Tensor:
    """x (N, ...) -> sum over ordered pairs i != j of ||x_i - x_j||_F / (N (N - 1)), float64."""
    n = x.shape[0]
    if n < 2:
        raise RuntimeError(f"APD needs at least 2 predictions, got {n}")
    flat = x.reshape(n, -1).to(torch.float64)
    sq = flat.square().sum(dim=1)
    d2 = (sq[:, None] + sq[None, :] - 2.0 * flat @ flat.T).clamp_min(0.0)
    d2.fill_diagonal_(0.0)
    return d2.sqrt().sum() / (n * (n - 1))


class APD(EvalMetric):
    """Average pairwise distance of the predictions, one per test clip (the release's formula).

    ``update(joints (B, T, J, 3) | vectors (B, T, 300), index=None)``: all clips of one length.
    ``compute() -> {"apd": Tensor}``, in metres (Frobenius norm of the (T x 3J) difference
    summed over ordered pairs i != j, divided by N (N - 1)).
    """

    higher_is_better = None  # closest to the real motion's value is best

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("rows", default=[], dist_reduce_fx="cat")

    def update(self, joints: Tensor, index: Any = None) -> None:
        j = check_joints(joints, "joints", num_joints=None).detach()
        self.rows.append(make_rows(j.reshape(j.shape[0], -1), index, self.device))

    def compute(self) -> dict[str, Tensor]:
        return {"apd": average_pairwise_distance(ordered_rows(self.rows))}


# ---------------------------------------------------------------------- MPJPE
def procrustes_align(pred: Tensor, target: Tensor) -> Tensor:
    """Similarity-align each pose of pred to target: (..., J, 3) -> (..., J, 3).

    Finds scale s, proper rotation R (det +1) and translation t minimising
    sum_j ||s R p_j + t - q_j||^2 (Umeyama/Kabsch: SVD of the cross-covariance with the
    sign of the last singular direction fixed), returns s R p_j + t. float64 inside.
    """
    p, q = pred.to(torch.float64), target.to(torch.float64)
    mp, mq = p.mean(dim=-2, keepdim=True), q.mean(dim=-2, keepdim=True)
    x, y = p - mp, q - mq
    h = x.transpose(-1, -2) @ y  # (..., 3, 3) = sum_j x_j y_j^T
    u, s, vh = torch.linalg.svd(h)
    v = vh.transpose(-1, -2)
    d = torch.linalg.det(v @ u.transpose(-1, -2))
    d = torch.where(d < 0, -torch.ones_like(d), torch.ones_like(d))
    signs = torch.stack((torch.ones_like(d), torch.ones_like(d), d), dim=-1)
    rot = v @ (signs[..., :, None] * u.transpose(-1, -2))  # V diag(1, 1, d) U^T
    scale = (s * signs).sum(dim=-1) / x.square().sum(dim=(-1, -2)).clamp_min(1e-300)
    aligned = scale[..., None, None] * (x @ rot.transpose(-1, -2)) + mq
    return aligned.to(pred.dtype) if pred.is_floating_point() else aligned


def joint_errors(pred: Tensor, target: Tensor, mode: str = "global", root: int = ROOT) -> Tensor:
    """Per-joint position errors (same unit as the input), float64.

    pred, target (N, T, J, 3). global: (N, T, J) ||pred - target||; root_relative: both
    minus their root joint per frame; procrustes: pred similarity-aligned to target per frame;
    mean: the release's M-MPJPE, (N, T, J) error after centring each frame's joints of pred and
    of target on that frame's joint mean; time_mean: (N, J) error of the clip's time-averaged
    pose (mospa's earlier guess at M-MPJPE, not the paper's number).
    """
    if mode not in MPJPE_MODES:
        raise ValueError(f"mode: expected one of {tuple(MPJPE_MODES)}, got {mode!r}")
    p, q = pred.to(torch.float64), target.to(torch.float64)
    if mode == "root_relative":
        p = p - p[..., root : root + 1, :]
        q = q - q[..., root : root + 1, :]
    elif mode == "procrustes":
        p = procrustes_align(p, q)
    elif mode == "mean":
        p = p - p.mean(dim=-2, keepdim=True)
        q = q - q.mean(dim=-2, keepdim=True)
    elif mode == "time_mean":
        p, q = p.mean(dim=-3), q.mean(dim=-3)
    return (p - q).norm(dim=-1)


class MPJPE(EvalMetric):
    """Mean per-joint position error between predictions and ground truth, in mm.

    mode: "global" (MPJPE), "root_relative" (R-MPJPE, root joint subtracted per frame),
    "procrustes" (PA-MPJPE, per-frame similarity alignment: scale, proper rotation,
    translation), "mean" (M-MPJPE as the release: each frame's joints centred on their mean),
    "time_mean" (error of the time-averaged pose); see `joint_errors`. scale: output units per
    input unit (1000: metres -> mm).
    ``update(pred, target)``, each (B, T, J, 3) or (B, T, 300);
    ``compute() -> {"mpjpe" | "r_mpjpe" | "pa_mpjpe" | "m_mpjpe" | "t_mpjpe": Tensor}`` (the mean
    over all joints, frames and clips).
    """

    higher_is_better = False

    def __init__(self, mode: str = "global", scale: float = 1000.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if mode not in MPJPE_MODES:
            raise ValueError(f"mode: expected one of {tuple(MPJPE_MODES)}, got {mode!r}")
        self.mode, self.scale = mode, float(scale)
        self.add_state("error_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, pred: Tensor, target: Tensor) -> None:
        p = check_joints(pred, "pred", num_joints=None).detach()
        q = check_joints(target, "target", num_joints=None).detach()
        check_same_shape(p, q, "pred, target")
        err = joint_errors(p.to(self.device), q.to(self.device), self.mode)
        self.error_sum = self.error_sum + err.sum()
        self.count = self.count + err.numel()

    def compute(self) -> dict[str, Tensor]:
        if int(self.count) == 0:
            raise RuntimeError("no samples: update the metric before compute")
        return {MPJPE_MODES[self.mode]: self.scale * self.error_sum / self.count}


# ---------------------------------------------------------------------- foot skating (GMD)
def horizontal_speeds(points: Tensor, fps: float) -> Tensor:
    """(N, T, K, 3) -> (N, T - 1, K) horizontal speed between frames t and t + 1, per second."""
    step = points[:, 1:] - points[:, :-1]
    return step[..., list(HORIZONTAL)].norm(dim=-1) * fps


def centred_average(x: Tensor, window: int, dim: int = 1) -> Tensor:
    """Moving average over `dim` like scipy.ndimage.uniform_filter1d(size=window,
    mode="constant", origin=0): centred, zero-padded, always divided by `window`."""
    x = x.movedim(dim, -1)
    left, right = window // 2, (window - 1) // 2
    padded = F.pad(x, (left, right))
    return padded.unfold(-1, window, 1).mean(dim=-1).movedim(-1, dim)


def skating_masks(
    joints: Tensor,
    feet: Sequence[int] = FOOT_JOINTS,
    fps: float = MOTION_FPS,
    height: float = 0.05,
    speed: float = 0.5,
    window: int = 5,
    ground: float = 0.0,
) -> tuple[Tensor, Tensor]:
    """GMD's skating test per (clip, frame pair, foot): two (N, T - 1, K) bool masks.

    contact = foot height < `height` at t and t + 1; `inst` = contact and the horizontal speed
    between t and t + 1 > `speed` (m/s); `avg` = inst and the `window`-frame centred average of
    that speed > `speed` too (GMD's rule).
    """
    pts = joints[:, :, list(feet)].to(torch.float64)
    h = pts[..., UP_AXIS] - ground
    contact = (h[:, :-1] < height) & (h[:, 1:] < height)
    v = horizontal_speeds(pts, fps)
    inst = contact & (v > speed)
    avg = inst & (centred_average(v, window, dim=1) > speed)
    return inst, avg


class FootSkating(EvalMetric):
    """Foot skating ratio after GMD (contact below `height` m at t and t + 1, horizontal speed
    above `speed` m/s).

    ``update(joints (B, T, 25, 3) | vectors (B, T, 300))``, T >= 2.
    ``compute()`` keys:
    - ``skating_ratio``: fraction of (foot, frame pair) with contact and instantaneous speed
      above `speed`, over the feet `feet` (default the ankles and feet 7, 8, 10, 11);
    - ``skating_ratio_avg``: the same, also requiring the `window`-frame (5) centred average
      speed above `speed` (GMD's two-part test);
    - ``skating_ratio_gmd``: GMD's own number: fraction of frame pairs where the left or right
      foot joint (10, 11) fails the two-part test (GMD pooled over clips of equal length).
    Pooled over all frames of all clips.
    """

    higher_is_better = False

    def __init__(
        self,
        fps: float = MOTION_FPS,
        height: float = 0.05,
        speed: float = 0.5,
        window: int = 5,
        feet: Sequence[int] = FOOT_JOINTS,
        ground: float = 0.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.fps, self.height, self.speed = float(fps), float(height), float(speed)
        self.window, self.ground = int(window), float(ground)
        self.feet = tuple(int(f) for f in feet)
        if self.window < 1 or not self.feet:
            raise ValueError("window must be positive and feet non-empty")
        for name in ("skate", "skate_avg", "pairs", "skate_gmd", "frames"):
            self.add_state(name, torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, joints: Tensor) -> None:
        j = check_joints(joints, "joints").detach().to(self.device)
        if j.shape[1] < 2:
            raise ValueError(f"joints: FootSkating needs at least 2 frames, got {j.shape[1]}")
        kw = dict(fps=self.fps, height=self.height, speed=self.speed, window=self.window,
                  ground=self.ground)
        inst, avg = skating_masks(j, self.feet, **kw)
        _, avg_gmd = skating_masks(j, (LEFT_FOOT, RIGHT_FOOT), **kw)
        self.skate = self.skate + inst.sum()
        self.skate_avg = self.skate_avg + avg.sum()
        self.pairs = self.pairs + inst.numel()
        self.skate_gmd = self.skate_gmd + avg_gmd.any(dim=-1).sum()
        self.frames = self.frames + avg_gmd.shape[0] * avg_gmd.shape[1]

    def compute(self) -> dict[str, Tensor]:
        if int(self.pairs) == 0:
            raise RuntimeError("no samples: update the metric before compute")
        pairs, frames = self.pairs.to(torch.float64), self.frames.to(torch.float64)
        return {
            "skating_ratio": self.skate / pairs,
            "skating_ratio_avg": self.skate_avg / pairs,
            "skating_ratio_gmd": self.skate_gmd / frames,
        }


# ---------------------------------------------------------------------- PFC (EDGE)
def pfc_per_clip(joints: Tensor, fps: float = MOTION_FPS) -> Tensor:
    """EDGE's physical foot contact score per clip, times 10000: (N, T, J, 3) -> (N,).

    a_t = ||root acceleration||, its vertical component clamped to >= 0 first (EDGE: upward
    acceleration needs ground support, downward is free fall), divided by its maximum over the
    clip; v = horizontal foot displacement per frame (not per second: EDGE's choice), with the
    frame indices aligned to a_t as in EDGE (v_t from frame t + 1 to t + 2);
    score = mean_t[min(v_LA, v_LF) * min(v_RA, v_RF) * a_t]. A clip whose root never accelerates
    scores 0 (EDGE would divide by zero). Needs T >= 3.
    """
    p = joints.to(torch.float64)
    root = p[:, :, ROOT]
    vel = (root[:, 1:] - root[:, :-1]) * fps
    acc = (vel[:, 1:] - vel[:, :-1]) * fps  # (N, T - 2, 3)
    up = acc[..., UP_AXIS].clamp_min(0.0)
    acc = torch.cat((acc[..., :UP_AXIS], up[..., None], acc[..., UP_AXIS + 1 :]), dim=-1)
    a = acc.norm(dim=-1)
    peak = a.amax(dim=-1, keepdim=True)
    a = torch.where(peak > 0, a / peak.clamp_min(1e-300), torch.zeros_like(a))
    feet = p[:, :, [LEFT_ANKLE, LEFT_FOOT, RIGHT_ANKLE, RIGHT_FOOT]][..., list(HORIZONTAL)]
    v = (feet[:, 2:] - feet[:, 1:-1]).norm(dim=-1)  # (N, T - 2, 4)
    left = torch.minimum(v[..., 0], v[..., 1])
    right = torch.minimum(v[..., 2], v[..., 3])
    return 10000.0 * (left * right * a).mean(dim=-1)


class PFC(EvalMetric):
    """EDGE's physical foot contact score (lower is better), the mean of `pfc_per_clip`.

    ``update(joints (B, T, 25, 3) | vectors (B, T, 300))``, T >= 3.
    ``compute() -> {"pfc": Tensor}``. fps only scales the acceleration, which is normalised
    by its maximum: the score does not depend on it.
    """

    higher_is_better = False

    def __init__(self, fps: float = MOTION_FPS, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.fps = float(fps)
        self.add_state("score_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("clips", torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, joints: Tensor) -> None:
        j = check_joints(joints, "joints").detach().to(self.device)
        if j.shape[1] < 3:
            raise ValueError(f"joints: PFC needs at least 3 frames, got {j.shape[1]}")
        scores = pfc_per_clip(j, self.fps)
        self.score_sum = self.score_sum + scores.sum()
        self.clips = self.clips + scores.numel()

    def compute(self) -> dict[str, Tensor]:
        if int(self.clips) == 0:
            raise RuntimeError("no samples: update the metric before compute")
        return {"pfc": self.score_sum / self.clips}


# ---------------------------------------------------------------------- ground contact
def estimate_floor(joints: Tensor, percentile: float = 5.0, feet: Sequence[int] = FOOT_JOINTS) -> float:
    """The floor height (metres, Y up) of ground-truth motion: the ``percentile``-th percentile
    (numpy's linear interpolation) of the per-frame lowest foot joint height, pooled over every
    frame of every clip of (N, T, 25, 3). The feet joints sit a few cm above the sole, and a
    capture's ground need not be y = 0: contact thresholds are relative to this height."""
    if not 0.0 <= float(percentile) <= 100.0:
        raise ValueError(f"percentile must be in [0, 100], got {percentile}")
    h = joints[..., list(feet), UP_AXIS].detach().to(torch.float64).amin(dim=-1)
    if h.numel() == 0:
        raise ValueError("estimate_floor: no frames")
    return float(np.percentile(h.cpu().numpy().reshape(-1), float(percentile)))


def ground_distances(
    joints: Tensor, tolerance: float = 0.005, ground: float = 0.0
) -> tuple[Tensor, Tensor]:
    """Per frame (N, T), metres: penetration max(0, -(m + tol)) and floating max(0, m - tol),
    m = the lowest joint's height above the ground."""
    m = joints[..., UP_AXIS].to(torch.float64).amin(dim=-1) - ground
    return (-(m + tolerance)).clamp_min(0.0), (m - tolerance).clamp_min(0.0)


class PenetrationFloating(EvalMetric):
    """Ground penetration and floating of the lowest joint, mean over frames, in mm.

    ``update(joints (B, T, J, 3) | vectors (B, T, 300))``;
    ``compute() -> {"penetration": Tensor, "floating": Tensor}`` (mean over all frames of
    max(0, -(min_j y + 0.005)) and max(0, min_j y - 0.005), times `scale` = 1000).
    """

    higher_is_better = False

    def __init__(
        self, tolerance: float = 0.005, ground: float = 0.0, scale: float = 1000.0, **kwargs: Any
    ) -> None:
        super().__init__(**kwargs)
        self.tolerance, self.ground, self.scale = float(tolerance), float(ground), float(scale)
        self.add_state("pen_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("float_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("frames", torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, joints: Tensor) -> None:
        j = check_joints(joints, "joints", num_joints=None).detach().to(self.device)
        pen, flt = ground_distances(j, self.tolerance, self.ground)
        self.pen_sum = self.pen_sum + pen.sum()
        self.float_sum = self.float_sum + flt.sum()
        self.frames = self.frames + pen.numel()

    def compute(self) -> dict[str, Tensor]:
        if int(self.frames) == 0:
            raise RuntimeError("no samples: update the metric before compute")
        return {
            "penetration": self.scale * self.pen_sum / self.frames,
            "floating": self.scale * self.float_sum / self.frames,
        }


__all__ = [
    "MPJPE_MODES",
    "average_pairwise_distance",
    "APD",
    "procrustes_align",
    "joint_errors",
    "MPJPE",
    "horizontal_speeds",
    "centred_average",
    "skating_masks",
    "FootSkating",
    "pfc_per_clip",
    "PFC",
    "estimate_floor",
    "ground_distances",
    "PenetrationFloating",
]
