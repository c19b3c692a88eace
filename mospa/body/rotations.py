"""Batched, differentiable rotation conversions (torch), over any leading dimensions.

Representations:
- axis-angle: (..., 3), the rotation vector angle * unit_axis (SMPL-X `poses`);
- matrix: (..., 3, 3), acting on column vectors (x' = R @ x);
- 6D: (..., 6), the first two ROWS of the matrix flattened row-major
  (r00 r01 r02 r10 r11 r12); `sixd_to_matrix` recovers a proper rotation by Gram-Schmidt.

All functions keep the input's dtype and device.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Below this angle (radians) the axis-angle <-> matrix maps use Taylor series.
_SMALL_ANGLE = 1e-3


def _check_last(x: Tensor, shape: tuple[int, ...], name: str, what: str) -> None:
    if not torch.is_tensor(x):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() < len(shape) or tuple(x.shape[-len(shape):]) != shape:
        raise ValueError(f"{name}: expected {what}, got shape {tuple(x.shape)}")


def skew(v: Tensor) -> Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrix K with K @ u == cross(v, u)."""
    _check_last(v, (3,), "skew", "a vector of shape (..., 3)")
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack(
        (zero, -z, y, z, zero, -x, -y, x, zero), dim=-1
    ).reshape(*v.shape[:-1], 3, 3)


def axis_angle_to_matrix(aa: Tensor) -> Tensor:
    """(..., 3) axis-angle -> (..., 3, 3) rotation matrix (Rodrigues).

    R = I + a K + b K^2 with K = skew(aa), a = sin(t)/t, b = (1 - cos t)/t^2; a and b use
    their Taylor series near t = 0, so values and gradients are finite at aa = 0.
    """
    _check_last(aa, (3,), "axis_angle_to_matrix", "axis-angle of shape (..., 3)")
    t2 = (aa * aa).sum(-1)
    small = t2 < _SMALL_ANGLE**2
    # A safe angle for the exact branch (never 0, so no NaN gradient leaks through where).
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    a_exact = torch.sin(t) / t
    b_exact = (1.0 - torch.cos(t)) / (t * t)
    a_series = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
    b_series = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    a = torch.where(small, a_series, a_exact)[..., None, None]
    b = torch.where(small, b_series, b_exact)[..., None, None]
    k = skew(aa)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device)
    return eye + a * k + b * (k @ k)


def matrix_to_quaternion(m: Tensor) -> Tensor:
    """(..., 3, 3) rotation matrix -> (..., 4) unit quaternion (w, x, y, z) with w >= 0.

    Each of the four standard formulas divides by one quaternion component; the one with the
    largest component is used, so the result is accurate for every angle including pi.
    """
    _check_last(m, (3, 3), "matrix_to_quaternion", "matrices of shape (..., 3, 3)")
    r00, r01, r02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    r10, r11, r12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    r20, r21, r22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 * component^2 for w, x, y, z.
    sq = torch.stack(
        (
            1.0 + r00 + r11 + r22,
            1.0 + r00 - r11 - r22,
            1.0 - r00 + r11 - r22,
            1.0 - r00 - r11 + r22,
        ),
        dim=-1,
    )
    # 2 * |component|; clamped away from 0 so unused candidates stay finite (and so do grads).
    two = torch.sqrt(sq.clamp_min(1e-12))
    wx, wy, wz = r21 - r12, r02 - r20, r10 - r01
    xy, xz, yz = r01 + r10, r02 + r20, r12 + r21
    # Row k: the quaternion computed from the formula that divides by component k
    # (each entry times 4 * q_k, then divided by 2 * (2 q_k)).
    cand = torch.stack(
        (
            torch.stack((sq[..., 0], wx, wy, wz), dim=-1),
            torch.stack((wx, sq[..., 1], xy, xz), dim=-1),
            torch.stack((wy, xy, sq[..., 2], yz), dim=-1),
            torch.stack((wz, xz, yz, sq[..., 3]), dim=-1),
        ),
        dim=-2,
    ) / (2.0 * two[..., :, None])
    best = sq.argmax(dim=-1)
    idx = best[..., None, None].expand(*best.shape, 1, 4)
    q = torch.gather(cand, -2, idx).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_to_axis_angle(q: Tensor) -> Tensor:
    """(..., 4) quaternion (w, x, y, z) -> (..., 3) axis-angle with angle in [0, pi]."""
    _check_last(q, (4,), "quaternion_to_axis_angle", "quaternions of shape (..., 4)")
    q = torch.where(q[..., :1] < 0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    n2 = (v * v).sum(-1)
    small = n2 < _SMALL_ANGLE**2
    n = torch.sqrt(torch.where(small, torch.ones_like(n2), n2))
    angle = 2.0 * torch.atan2(n, w)
    # angle / n, and its series 2/w - (2/3) n^2 / w^3 for small n (w is ~1 there).
    w_safe = torch.where(small, w, torch.ones_like(w))
    ratio_series = 2.0 / w_safe - (2.0 / 3.0) * n2 / w_safe**3
    ratio = torch.where(small, ratio_series, angle / n)
    return v * ratio[..., None]


def matrix_to_axis_angle(m: Tensor) -> Tensor:
    """(..., 3, 3) rotation matrix -> (..., 3) axis-angle, angle in [0, pi].

    Goes through the quaternion, so it is accurate at angle 0 and at (and near) pi, where the
    axis is recovered from the symmetric part of the matrix (sign of the axis arbitrary at
    exactly pi, since both signs give the same rotation).
    """
    return quaternion_to_axis_angle(matrix_to_quaternion(m))


def matrix_to_6d(m: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 6): the first two rows, row-major (r00 r01 r02 r10 r11 r12)."""
    _check_last(m, (3, 3), "matrix_to_6d", "matrices of shape (..., 3, 3)")
    return m[..., :2, :].reshape(*m.shape[:-2], 6)


def sixd_to_matrix(d6: Tensor, eps: float = 1e-8) -> Tensor:
    """(..., 6) -> (..., 3, 3) proper rotation (det +1).

    Rows: b1 = normalize(a1); b2 = normalize(a2 - (b1 . a2) b1); b3 = b1 x b2, where a1, a2
    are the two 3-vectors of the 6D input. Exact inverse of `matrix_to_6d` on rotations.
    """
    _check_last(d6, (6,), "sixd_to_matrix", "6D rotations of shape (..., 6)")
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(eps)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(eps)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-2)


def axis_angle_to_6d(aa: Tensor) -> Tensor:
    """(..., 3) axis-angle -> (..., 6)."""
    return matrix_to_6d(axis_angle_to_matrix(aa))


def sixd_to_axis_angle(d6: Tensor) -> Tensor:
    """(..., 6) -> (..., 3) axis-angle."""
    return matrix_to_axis_angle(sixd_to_matrix(d6))


def rotation_about_y(angle: Tensor | float) -> Tensor:
    """Rotation by `angle` radians about +Y: (...,) -> (..., 3, 3).

    [[c, 0, s], [0, 1, 0], [-s, 0, c]]: takes +z toward +x for a positive angle.
    """
    angle = torch.as_tensor(angle)
    if not angle.is_floating_point():
        angle = angle.to(torch.get_default_dtype())
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack((c, zero, s, zero, one, zero, -s, zero, c), dim=-1).reshape(
        *angle.shape, 3, 3
    )


__all__ = [
    "skew",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "matrix_to_quaternion",
    "quaternion_to_axis_angle",
    "matrix_to_6d",
    "sixd_to_matrix",
    "axis_angle_to_6d",
    "sixd_to_axis_angle",
    "rotation_about_y",
]
