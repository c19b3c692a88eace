"""Spatial correctness: does the motion react to WHERE the sound is? (No peer measures it.)

Conventions: Y up, +x toward the body's left, the rest pose faces +z. The facing direction is
`mospa.data.motion.facing_direction`, the horizontal part of cross(hip_l - hip_r, up) (+z at
rest; REFERENCE section 7 writes the product in the other order, which points backward).
Yaw = atan2(f_x, f_z): 0 facing +z, positive turning toward +x (the body's left at rest),
matching `mospa.body.rotations.rotation_about_y`.

Source positions are WORLD positions, (N, T, 3) per frame or (N, 3) fixed. The model is
conditioned on the ground truth's local SSL, so the world source of a clip is
``ssl_to_world(ssl_local, gt_vectors)``, and predictions and ground truth are scored against
that same world source.

Returned keys:

- `FacingError`: ``facing_error_deg`` (all frames), ``facing_error_last_deg`` (last
  `last_seconds` of each clip, where the reaction has happened).
- `ApproachAgreement`: ``approach_accuracy``, ``approach_confusion`` (3 x 3 counts, rows the
  ground truth's class, columns the prediction's, order approach / neither / avoid).
- `SwapConsistency`: ``swap_yaw_error_deg``, ``swap_opposite_fraction``.

Condition mirroring for the swap test: `mirror_audio_features` (swap the ears),
`mirror_ssl` (x -> -x); `mirror_joints` mirrors a motion the same way.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from mospa.body.joints import MIRROR, NUM_JOINTS
from mospa.data.mirror import mirror_audio_features, mirror_ssl  # noqa: F401 (re-exported)
from mospa.data.motion import (
    MOTION_FPS,
    facing_direction,
    ssl_to_world,  # noqa: F401  (re-exported: defined beside its inverse)
)
from mospa.evaluation.metrics.common import EvalMetric, as_tensor, check_joints, check_same_shape

ROOT = 0
APPROACH, NEITHER, AVOID = -1, 0, 1
CLASS_NAMES = ("approach", "neither", "avoid")


# ---------------------------------------------------------------------- conditions
def mirror_joints(joints: Any) -> Any:
    """Mirror a motion left/right: x -> -x and each left_/right_ joint pair swapped
    (`mospa.body.joints.MIRROR`). (..., 25, 3); numpy or torch."""
    if tuple(joints.shape[-2:]) != (NUM_JOINTS, 3):
        raise ValueError(
            f"joints: expected shape (..., {NUM_JOINTS}, 3), got {tuple(joints.shape)}"
        )
    return mirror_ssl(joints[..., list(MIRROR), :])


# ---------------------------------------------------------------------- pure maths
def _source(source_world: Any, like: Tensor) -> Tensor:
    s = as_tensor(source_world, "source_world").to(device=like.device, dtype=torch.float64)
    n, t = like.shape[:2]
    if tuple(s.shape) == (n, 3):
        s = s[:, None, :].expand(n, t, 3)
    if tuple(s.shape) != (n, t, 3):
        raise ValueError(f"source_world: expected shape ({n}, {t}, 3) or ({n}, 3), "
                         f"got {tuple(s.shape)}")
    return s


def facing_yaw(joints: Tensor) -> Tensor:
    """(..., 25, 3) -> (...,) yaw of the facing direction in radians, atan2(f_x, f_z)."""
    f = facing_direction(joints.to(torch.float64))
    return torch.atan2(f[..., 0], f[..., 2])


def wrap_angle(a: Tensor) -> Tensor:
    """Wrap radians to [-pi, pi)."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def net_yaw_change(joints: Tensor) -> Tensor:
    """(N, T, 25, 3) -> (N,) total turn in radians: the sum of the per-frame yaw changes, each
    wrapped to [-pi, pi) (so turns beyond 180 degrees are kept)."""
    yaw = facing_yaw(joints)
    return wrap_angle(yaw[:, 1:] - yaw[:, :-1]).sum(dim=-1)


def facing_angles(joints: Tensor, source_world: Tensor) -> tuple[Tensor, Tensor]:
    """Angle (degrees, [0, 180]) between the facing direction and the horizontal direction
    from the root to the source, per frame, and a mask of the frames where both exist.

    joints (N, T, 25, 3); source_world (N, T, 3) -> (angles (N, T), valid (N, T) bool).
    """
    j = joints.to(torch.float64)
    f = facing_direction(j)
    d = source_world.to(torch.float64) - j[:, :, ROOT]
    fx, fz, dx, dz = f[..., 0], f[..., 2], d[..., 0], d[..., 2]
    cross = fz * dx - fx * dz
    dot = fx * dx + fz * dz
    angle = torch.rad2deg(torch.atan2(cross.abs(), dot))
    valid = (torch.hypot(dx, dz) > 1e-6) & (torch.hypot(fx, fz) > 0.5)
    return angle, valid


def source_distances(joints: Tensor, source_world: Tensor, horizontal: bool = True) -> Tensor:
    """(N, T) distance from the root to the source (horizontal by default)."""
    d = source_world.to(torch.float64) - joints[:, :, ROOT].to(torch.float64)
    if horizontal:
        d = d[..., [0, 2]]
    return d.norm(dim=-1)


def approach_class(
    joints: Tensor,
    source_world: Tensor,
    fps: float = MOTION_FPS,
    window_seconds: float = 1.0,
    dead_zone: float = 0.1,
    horizontal: bool = True,
) -> Tensor:
    """(N,) long: APPROACH (-1), NEITHER (0) or AVOID (+1).

    The change of the root-to-source distance between the first and the last
    `window_seconds` (mean distance over each window, the whole clip when shorter), against
    a dead zone of `dead_zone` metres. Horizontal distance by default: crouching moves the
    root but is no approach.
    """
    dist = source_distances(joints, source_world, horizontal)
    w = max(1, min(int(round(window_seconds * fps)), dist.shape[1]))
    change = dist[:, -w:].mean(dim=1) - dist[:, :w].mean(dim=1)
    cls = torch.zeros(dist.shape[0], dtype=torch.long, device=dist.device)
    cls[change < -dead_zone] = APPROACH
    cls[change > dead_zone] = AVOID
    return cls


# ---------------------------------------------------------------------- metrics
class FacingError(EvalMetric):
    """Angle between where the body faces and where the source is, in degrees.

    ``update(joints (B, T, 25, 3) | vectors (B, T, 300), source_world (B, T, 3) | (B, 3))``.
    Frames where the source is straight above the root, or the hip axis vertical, are left
    out. ``compute() -> {"facing_error_deg": mean over all frames, "facing_error_last_deg":
    mean over the last `last_seconds` (1 s) of each clip}``. 0 when facing the source, 90 when
    it is to the side, 180 behind.
    """

    higher_is_better = False

    def __init__(self, fps: float = MOTION_FPS, last_seconds: float = 1.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.fps, self.last_seconds = float(fps), float(last_seconds)
        self.add_state("sum_all", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count_all", torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("sum_last", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count_last", torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, joints: Tensor, source_world: Tensor) -> None:
        j = check_joints(joints, "joints").detach().to(self.device)
        angle, valid = facing_angles(j, _source(source_world, j))
        w = max(1, min(int(round(self.last_seconds * self.fps)), j.shape[1]))
        angle = torch.where(valid, angle, torch.zeros_like(angle))
        self.sum_all = self.sum_all + angle.sum()
        self.count_all = self.count_all + valid.sum()
        self.sum_last = self.sum_last + angle[:, -w:].sum()
        self.count_last = self.count_last + valid[:, -w:].sum()

    def compute(self) -> dict[str, Tensor]:
        if int(self.count_all) == 0:
            raise RuntimeError("no valid frames: update the metric before compute")
        return {
            "facing_error_deg": self.sum_all / self.count_all,
            "facing_error_last_deg": self.sum_last / self.count_last,
        }


class ApproachAgreement(EvalMetric):
    """Does the prediction approach / avoid the source when the ground truth does?

    ``update(pred (B, T, 25, 3) | (B, T, 300), target (same), source_world (B, T, 3) | (B, 3))``;
    each clip is classed by `approach_class` (distance change between the first and the last
    `window_seconds`, dead zone `dead_zone` m).
    ``compute() -> {"approach_accuracy": fraction of clips with the same class,
    "approach_confusion": (3, 3) counts, rows target, columns prediction, order
    approach / neither / avoid}``.
    """

    higher_is_better = True

    def __init__(
        self,
        fps: float = MOTION_FPS,
        window_seconds: float = 1.0,
        dead_zone: float = 0.1,
        horizontal: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.fps, self.window_seconds = float(fps), float(window_seconds)
        self.dead_zone, self.horizontal = float(dead_zone), bool(horizontal)
        self.add_state("confusion", torch.zeros(3, 3, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, pred: Tensor, target: Tensor, source_world: Tensor) -> None:
        p = check_joints(pred, "pred").detach().to(self.device)
        q = check_joints(target, "target").detach().to(self.device)
        check_same_shape(p, q, "pred, target")
        s = _source(source_world, q)
        kw = dict(fps=self.fps, window_seconds=self.window_seconds, dead_zone=self.dead_zone,
                  horizontal=self.horizontal)
        cp, cq = approach_class(p, s, **kw) + 1, approach_class(q, s, **kw) + 1
        counts = torch.bincount(cq * 3 + cp, minlength=9).reshape(3, 3)
        self.confusion = self.confusion + counts

    def compute(self) -> dict[str, Tensor]:
        total = int(self.confusion.sum())
        if total == 0:
            raise RuntimeError("no samples: update the metric before compute")
        c = self.confusion.to(torch.float64)
        return {"approach_accuracy": c.trace() / total, "approach_confusion": c}


class SwapConsistency(EvalMetric):
    """Left/right swap test: with the ears swapped and the SSL mirrored, the turn must mirror.

    ``update(original (B, T, 25, 3) | (B, T, 300), mirrored (same))``: the predictions for
    the original conditions and for the mirrored ones (`mirror_audio_features`,
    `mirror_ssl`). With dy = `net_yaw_change`:
    ``compute() -> {"swap_yaw_error_deg": mean |dy_orig + dy_mirrored| (degrees; 0 when the
    turn mirrors exactly), "swap_opposite_fraction": fraction of clips with
    dy_orig * dy_mirrored < 0}``.
    """

    higher_is_better = None

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("error_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("opposite", torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("clips", torch.zeros((), dtype=torch.long), dist_reduce_fx="sum")

    def update(self, original: Tensor, mirrored: Tensor) -> None:
        a = check_joints(original, "original").detach().to(self.device)
        b = check_joints(mirrored, "mirrored").detach().to(self.device)
        check_same_shape(a, b, "original, mirrored")
        ya, yb = net_yaw_change(a), net_yaw_change(b)
        self.error_sum = self.error_sum + torch.rad2deg((ya + yb).abs()).sum()
        self.opposite = self.opposite + (ya * yb < 0).sum()
        self.clips = self.clips + ya.numel()

    def compute(self) -> dict[str, Tensor]:
        if int(self.clips) == 0:
            raise RuntimeError("no samples: update the metric before compute")
        n = self.clips.to(torch.float64)
        return {
            "swap_yaw_error_deg": self.error_sum / n,
            "swap_opposite_fraction": self.opposite / n,
        }


__all__ = [
    "APPROACH",
    "NEITHER",
    "AVOID",
    "CLASS_NAMES",
    "ssl_to_world",
    "mirror_audio_features",
    "mirror_ssl",
    "mirror_joints",
    "facing_yaw",
    "wrap_angle",
    "net_yaw_change",
    "facing_angles",
    "source_distances",
    "approach_class",
    "FacingError",
    "ApproachAgreement",
    "SwapConsistency",
]
