"""The 300-d motion vector: the single source of truth for its layout.

Per frame, at 30 fps (`MOTION_FPS`):

    [0:3]     ROOT_POS   root (pelvis) world position = rest pelvis + SMPL-X `trans`
    [3:75]    JOINT_POS  world positions of joints 1..24 (so [0:75] = POS, all 25 joints)
    [75:81]   ROOT_ROT   root global rotation, 6D
    [81:225]  LOCAL_ROT  local rotations of joints 1..24, 6D (so [75:225] = ROT, all 25)
    [225:300] VEL        joint velocities of all 25 joints

6D = the first two rows of the rotation matrix, row-major (see `mospa.body.rotations`).

Velocity convention: VEL[t] = position[t + 1] - position[t] of the 30-fps frames, in metres
per 30-fps frame; the last frame's velocity is zero. The original release took velocities at
120 fps before dropping to 30 fps, while its evaluator recomputed them at 30 fps; mospa uses
per-30-fps-frame velocities everywhere (data, losses, evaluator).

Canonical frame: Y up, the body faces +z at frame 0 and its root starts at x = z = 0 (y is
kept). The facing direction of a pose is the horizontal part of cross(hip_l - hip_r, up); with
+x toward the body's left that is +z for the rest pose (the other order, up x (hip_l - hip_r),
points backward, -z).

Sound-source location (SSL) in the character's local frame, every frame:
s_local(t) = R_root(t)^T (s_world - p_root(t)). It does not change when the whole scene
(body and source) is rotated about Y or shifted, so canonicalization leaves it as it is.

All maths is torch; functions taking numpy arrays return numpy arrays (computed in float64,
returned in the input's float dtype), functions taking tensors return tensors (same dtype and
device, differentiable).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from typing import Any, Iterable, NamedTuple

import numpy as np
import torch
from torch import Tensor

from mospa.body.joints import JOINT_NAMES, MIRROR, NUM_JOINTS
from mospa.body.rotations import (
    axis_angle_to_matrix,
    matrix_to_6d,
    matrix_to_axis_angle,
    rotation_about_y,
    sixd_to_matrix,
)
from mospa.body.skeleton import Skeleton
from mospa.body import source_frame

MOTION_FPS = 30
MOTION_DIM = 300

ROOT_POS = slice(0, 3)
JOINT_POS = slice(3, 75)
POS = slice(0, 75)
ROOT_ROT = slice(75, 81)
LOCAL_ROT = slice(81, 225)
ROT = slice(75, 225)
VEL = slice(225, 300)

LAYOUT: dict[str, slice] = {
    "root_pos": ROOT_POS,
    "joint_pos": JOINT_POS,
    "root_rot": ROOT_ROT,
    "local_rot": LOCAL_ROT,
    "vel": VEL,
}

UP = (0.0, 1.0, 0.0)
_LEFT_HIP = JOINT_NAMES.index("left_hip")
_RIGHT_HIP = JOINT_NAMES.index("right_hip")


# ---------------------------------------------------------------------- numpy/torch bridge
class _IO:
    """Remembers whether the caller gave numpy, to hand numpy back."""

    def __init__(self, *refs: Any) -> None:
        self.numpy = not any(torch.is_tensor(r) for r in refs if r is not None)
        self.np_dtype = np.float32
        for r in refs:
            if r is not None and not torch.is_tensor(r):
                dt = np.asarray(r).dtype
                if np.issubdtype(dt, np.floating):
                    self.np_dtype = np.result_type(dt, np.float32)
                    break
        self.ref = next((r for r in refs if torch.is_tensor(r)), None)

    def tensor(self, x: Any) -> Tensor | None:
        if x is None:
            return None
        if torch.is_tensor(x):
            t = x
        else:
            t = torch.from_numpy(np.ascontiguousarray(np.asarray(x, dtype=np.float64)))
        if self.ref is not None:
            dtype = self.ref.dtype if self.ref.is_floating_point() else torch.float32
            t = t.to(device=self.ref.device, dtype=dtype)
        elif not t.is_floating_point():
            t = t.double()
        return t

    def out(self, t: Tensor | None) -> Any:
        if t is None or not self.numpy:
            return t
        return t.detach().cpu().numpy().astype(self.np_dtype)


def _body_poses(poses: Tensor) -> Tensor:
    """(..., N, 25|55, 3) or (..., N, 75|165) -> (..., N, 25, 3)."""
    shape = tuple(poses.shape)
    if poses.dim() >= 3 and shape[-1] == 3 and shape[-2] in (NUM_JOINTS, 55):
        return poses[..., :NUM_JOINTS, :]
    if poses.dim() >= 2 and shape[-1] in (NUM_JOINTS * 3, 165):
        return poses.reshape(*shape[:-1], shape[-1] // 3, 3)[..., :NUM_JOINTS, :]
    raise ValueError(
        "poses: expected axis-angle of shape (N, 55, 3), (N, 165), (N, 25, 3) or (N, 75) "
        f"(optionally with leading batch dims), got {shape}"
    )


def _check_frames(name: str, x: Tensor, lead: tuple[int, ...], last: int = 3) -> None:
    if tuple(x.shape) != lead + (last,):
        raise ValueError(f"{name}: expected shape {lead + (last,)}, got {tuple(x.shape)}")


# ---------------------------------------------------------------------- vector accessors
def _check_vector(vec: Any) -> None:
    if vec.ndim < 1 or vec.shape[-1] != MOTION_DIM:
        raise ValueError(
            f"expected motion vectors of shape (..., T, {MOTION_DIM}), got {tuple(vec.shape)}"
        )


def positions_from_vector(vec: Any) -> Any:
    """(..., T, 300) -> world joint positions (..., T, 25, 3) (numpy or torch, a view)."""
    _check_vector(vec)
    return vec[..., POS].reshape(*vec.shape[:-1], NUM_JOINTS, 3)


def rot6d_from_vector(vec: Any) -> Any:
    """(..., T, 300) -> 6D rotations (..., T, 25, 6): root global, then joints 1..24 local."""
    _check_vector(vec)
    return vec[..., ROT].reshape(*vec.shape[:-1], NUM_JOINTS, 6)


def velocities_from_vector(vec: Any) -> Any:
    """(..., T, 300) -> joint velocities (..., T, 25, 3), metres per 30-fps frame."""
    _check_vector(vec)
    return vec[..., VEL].reshape(*vec.shape[:-1], NUM_JOINTS, 3)


def joint_velocities(positions: Tensor) -> Tensor:
    """Forward difference over frames (axis -3) of (..., T, J, 3); the last frame is zero."""
    if positions.dim() < 3 or positions.shape[-1] != 3:
        raise ValueError(
            f"joint_velocities: expected positions of shape (..., T, J, 3), "
            f"got {tuple(positions.shape)}"
        )
    vel = positions[..., 1:, :, :] - positions[..., :-1, :, :]
    return torch.cat((vel, torch.zeros_like(positions[..., :1, :, :])), dim=-3)


# ---------------------------------------------------------------------- mirroring
# 6D of M R M with M = diag(-1, 1, 1): entry (i, j) of the first two rows times m_i m_j.
_MIRROR_6D = (1.0, -1.0, -1.0, -1.0, 1.0, 1.0)


def mirror_vector(vec: Any) -> Any:
    """Mirror motion vectors left/right (x -> -x), (..., T, 300) -> (..., T, 300).

    Positions and velocities: x negated and each left_/right_ joint pair swapped
    (`mospa.body.joints.MIRROR`); rotations (root global and local): R -> M R M, M = diag(-1, 1,
    1), on the swapped joints. FK of the mirrored rotations is the mirrored FK (for a skeleton
    whose rest pose is mirror-symmetric, as the built-in one is).
    """
    _check_vector(vec)
    io = _IO(vec)
    v = io.tensor(vec)
    lead = v.shape[:-1]
    perm = list(MIRROR)
    sx = v.new_tensor((-1.0, 1.0, 1.0))
    pos = v[..., POS].reshape(*lead, NUM_JOINTS, 3)[..., perm, :] * sx
    rot = v[..., ROT].reshape(*lead, NUM_JOINTS, 6)[..., perm, :] * v.new_tensor(_MIRROR_6D)
    vel = v[..., VEL].reshape(*lead, NUM_JOINTS, 3)[..., perm, :] * sx
    out = torch.cat((pos.reshape(*lead, -1), rot.reshape(*lead, -1), vel.reshape(*lead, -1)), dim=-1)
    return io.out(out)


# ---------------------------------------------------------------------- building vectors
def vector_from_rotations(rotmats: Tensor, trans: Tensor, skeleton: Skeleton) -> Tensor:
    """Local rotation matrices (..., T, 25, 3, 3) + trans (..., T, 3) -> vectors (..., T, 300).

    The one place where the vector is assembled (torch, differentiable).
    """
    if rotmats.dim() < 4 or tuple(rotmats.shape[-3:]) != (NUM_JOINTS, 3, 3):
        raise ValueError(
            f"rotmats: expected shape (..., T, {NUM_JOINTS}, 3, 3), got {tuple(rotmats.shape)}"
        )
    _check_frames("trans", trans, tuple(rotmats.shape[:-3]))
    joints = skeleton.fk_matrices(rotmats, trans)
    lead = rotmats.shape[:-3]
    return torch.cat(
        (
            joints.reshape(*lead, NUM_JOINTS * 3),
            matrix_to_6d(rotmats).reshape(*lead, NUM_JOINTS * 6),
            joint_velocities(joints).reshape(*lead, NUM_JOINTS * 3),
        ),
        dim=-1,
    )


def vector_from_rot6d(rot6d: Any, root_pos: Any, skeleton: Skeleton) -> Any:
    """6D rotations (..., T, 25, 6) + root (pelvis) world positions (..., T, 3) -> (..., T, 300).

    For networks that output rotations and a root trajectory: positions and velocities come
    from FK, the 6D channels are re-orthonormalized.
    """
    io = _IO(rot6d, root_pos)
    r6, root = io.tensor(rot6d), io.tensor(root_pos)
    if r6.dim() < 3 or tuple(r6.shape[-2:]) != (NUM_JOINTS, 6):
        raise ValueError(f"rot6d: expected shape (..., T, {NUM_JOINTS}, 6), got {tuple(r6.shape)}")
    _check_frames("root_pos", root, tuple(r6.shape[:-2]))
    trans = root - skeleton.rest_like(root)[0]
    return io.out(vector_from_rotations(sixd_to_matrix(r6), trans, skeleton))


def _downsample_ratio(src_fps: float, fps: float) -> int:
    ratio = src_fps / fps
    if fps <= 0 or src_fps <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(
            f"src_fps / fps must be a positive integer; got src_fps={src_fps}, fps={fps}"
        )
    return int(round(ratio))


def sam_to_vector(
    poses: Any,
    trans: Any,
    skeleton: Skeleton,
    src_fps: float = 120,
    fps: float = MOTION_FPS,
    canonicalize: bool = False,
    sound_source: Any = None,
    ssl_frame: str = "local",
):
    """SAM-style SMPL-X parameters -> motion vectors (T, 300) at `fps`.

    poses: axis-angle (N, 55, 3), (N, 165) or (N, 25, 3) (also (N, 75)); trans (N, 3); both
    at `src_fps`. Every (src_fps // fps)-th frame is kept, starting at frame 0 (the ratio must
    be an integer). With canonicalize=True the sequence is rotated about Y to face +z at
    frame 0 and shifted to start at x = z = 0 (see `canonicalize`).

    sound_source: optional SSL at src_fps, (N, 3) or a fixed (3,). With ssl_frame="local"
    (the SAM npz convention) it is already in the character's frame and is only downsampled;
    with ssl_frame="world" it is a world position, converted to the local frame (of the
    original, not canonicalized, world). Returns the vectors, or (vectors, ssl (T, 3)) when a
    sound source is given. Numpy in, numpy out; tensors in, tensors out.
    """
    if ssl_frame not in ("local", "world"):
        raise ValueError(f"ssl_frame: expected 'local' or 'world', got {ssl_frame!r}")
    io = _IO(poses, trans, sound_source)
    p = _body_poses(io.tensor(poses))
    t = io.tensor(trans)
    n = p.shape[-3]
    _check_frames("trans", t, tuple(p.shape[:-2]))
    ratio = _downsample_ratio(src_fps, fps)
    p, t = p[..., ::ratio, :, :], t[..., ::ratio, :]

    s = io.tensor(sound_source)
    if s is not None:
        if s.shape == (3,):
            s = s.expand(*t.shape)
        else:
            _check_frames("sound_source", s, tuple(p.shape[:-3]) + (n,))
            s = s[..., ::ratio, :]

    rotmats = axis_angle_to_matrix(p)
    if s is not None and ssl_frame == "world":
        root_pos = t + skeleton.rest_like(t)[0]
        s = world_to_local_ssl(s, rotmats[..., 0, :, :], root_pos)
    if canonicalize:
        rot_y, offset = _canonical_transform(rotmats, t, skeleton)
        rotmats, t = _apply_transform(rotmats, t, skeleton, rot_y, offset)
    vec = vector_from_rotations(rotmats, t, skeleton)
    if s is None:
        return io.out(vec)
    return io.out(vec), io.out(s)


def vector_to_sam(vec: Any, skeleton: Skeleton) -> dict[str, Any]:
    """Motion vectors (..., T, 300) -> SMPL-X parameters.

    Returns dict(poses (..., T, 55, 3) axis-angle with hands/face zero, trans (..., T, 3),
    joints (..., T, 25, 3)). trans = root position - rest pelvis; `joints` is the FK of the
    returned poses and trans (equal to the vector's positions when the vector is consistent,
    e.g. made by `sam_to_vector`). The 6D channels are orthonormalized first.
    """
    io = _IO(vec)
    v = io.tensor(vec)
    _check_vector(v)
    if v.dim() < 2:
        raise ValueError(
            f"expected motion vectors of shape (..., T, {MOTION_DIM}), got {tuple(v.shape)}"
        )
    rotmats = sixd_to_matrix(rot6d_from_vector(v))
    trans = v[..., ROOT_POS] - skeleton.rest_like(v)[0]
    body = matrix_to_axis_angle(rotmats)
    poses = torch.cat((body, body.new_zeros(*body.shape[:-2], 55 - NUM_JOINTS, 3)), dim=-2)
    joints = skeleton.fk_matrices(rotmats, trans)
    return {"poses": io.out(poses), "trans": io.out(trans), "joints": io.out(joints)}


# ---------------------------------------------------------------------- canonical frame
def facing_direction(joints: Any) -> Any:
    """(..., 25, 3) joint positions -> (..., 3) unit horizontal facing direction.

    forward = horizontal part of cross(hip_l - hip_r, up); +z for the rest pose (Y up, +x to
    the body's left). Zero when the hip axis is vertical.
    """
    io = _IO(joints)
    j = io.tensor(joints)
    if j.dim() < 2 or tuple(j.shape[-2:]) != (NUM_JOINTS, 3):
        raise ValueError(f"joints: expected shape (..., {NUM_JOINTS}, 3), got {tuple(j.shape)}")
    return io.out(_facing(j))


def _facing(joints: Tensor) -> Tensor:
    across = joints[..., _LEFT_HIP, :] - joints[..., _RIGHT_HIP, :]
    up = torch.tensor(UP, dtype=joints.dtype, device=joints.device).expand_as(across)
    fwd = torch.linalg.cross(across, up, dim=-1)
    fwd = fwd * fwd.new_tensor((1.0, 0.0, 1.0))
    return fwd / fwd.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _canonical_transform(
    rotmats: Tensor, trans: Tensor, skeleton: Skeleton
) -> tuple[Tensor, Tensor]:
    """(R_y (..., 3, 3), offset (..., 3)) with x' = R_y x + offset the canonicalizing map."""
    joints0 = skeleton.fk_matrices(rotmats[..., 0, :, :, :], trans[..., 0, :])
    fwd = _facing(joints0)
    yaw = torch.atan2(fwd[..., 0], fwd[..., 2])
    rot_y = rotation_about_y(-yaw)
    root0 = (rot_y @ joints0[..., 0, :].unsqueeze(-1)).squeeze(-1)
    offset = -root0 * root0.new_tensor((1.0, 0.0, 1.0))
    return rot_y, offset


def _apply_transform(
    rotmats: Tensor, trans: Tensor, skeleton: Skeleton, rot_y: Tensor, offset: Tensor
) -> tuple[Tensor, Tensor]:
    """Move a whole sequence by x' = R_y x + offset (root rotation composed as matrices)."""
    rest0 = skeleton.rest_like(trans)[0]
    root_rot = rot_y[..., None, :, :] @ rotmats[..., :, 0, :, :]
    rotmats = torch.cat((root_rot.unsqueeze(-3), rotmats[..., :, 1:, :, :]), dim=-3)
    root_pos = (rot_y[..., None, :, :] @ (trans + rest0).unsqueeze(-1)).squeeze(-1)
    trans = root_pos + offset[..., None, :] - rest0
    return rotmats, trans


class Canonicalized(NamedTuple):
    poses: Any  # axis-angle, same shape as the input poses (only the root changes)
    trans: Any  # (..., N, 3)
    ssl: Any  # (..., N, 3) local SSL, or None when no world source was given
    rotation: Any  # (..., 3, 3) R_y applied to the world: x' = rotation @ x + offset
    offset: Any  # (..., 3)


def canonicalize(
    poses: Any, trans: Any, skeleton: Skeleton, sound_source_world: Any = None
) -> Canonicalized:
    """Rotate a sequence about Y so frame 0 faces +z, and shift its frame-0 root to x = z = 0.

    poses: axis-angle (..., N, 55|25, 3) or flattened (..., N, 165|75); trans (..., N, 3).
    The root rotation becomes R_y @ R_root (composed as matrices); trans is moved so every
    world joint becomes R_y p + offset (offset has y = 0). If `sound_source_world` ((N, 3) or
    (3,)) is given, `ssl` is it in the character's local frame at every frame,
    R_root(t)^T (s - p_root(t)) (the same before and after the move). Returns a
    `Canonicalized` (poses, trans, ssl, rotation, offset); read its fields by name.
    """
    io = _IO(poses, trans, sound_source_world)
    p_in = io.tensor(poses)
    body = _body_poses(p_in)
    t = io.tensor(trans)
    _check_frames("trans", t, tuple(body.shape[:-2]))
    rotmats = axis_angle_to_matrix(body)
    rot_y, offset = _canonical_transform(rotmats, t, skeleton)
    new_rot, new_t = _apply_transform(rotmats, t, skeleton, rot_y, offset)

    root_aa = matrix_to_axis_angle(new_rot[..., 0, :, :])
    if p_in.shape[-1] == 3:
        new_poses = torch.cat((root_aa.unsqueeze(-2), p_in[..., 1:, :]), dim=-2)
    else:
        new_poses = torch.cat((root_aa, p_in[..., 3:]), dim=-1)

    ssl = None
    s = io.tensor(sound_source_world)
    if s is not None:
        if s.shape != (3,):
            _check_frames("sound_source_world", s, tuple(t.shape[:-1]))
        ssl = world_to_local_ssl(s, rotmats[..., 0, :, :], t + skeleton.rest_like(t)[0])
    return Canonicalized(
        io.out(new_poses), io.out(new_t), io.out(ssl), io.out(rot_y), io.out(offset)
    )


def world_to_local_ssl(source_world: Any, root_rot_matrices: Any, root_pos: Any) -> Any:
    """s_local(t) = R_root(t)^T (s_world(t) - p_root(t)).

    source_world (..., N, 3) or (3,), root_rot_matrices (..., N, 3, 3) global root rotations,
    root_pos (..., N, 3) pelvis world positions -> (..., N, 3).
    """
    io = _IO(source_world, root_rot_matrices, root_pos)
    s, rot, pos = io.tensor(source_world), io.tensor(root_rot_matrices), io.tensor(root_pos)
    if rot.dim() < 2 or tuple(rot.shape[-2:]) != (3, 3):
        raise ValueError(
            f"root_rot_matrices: expected shape (..., N, 3, 3), got {tuple(rot.shape)}"
        )
    _check_frames("root_pos", pos, tuple(rot.shape[:-2]))
    if s.shape != (3,):
        _check_frames("source_world", s, tuple(rot.shape[:-2]))
    return io.out(source_frame.to_body(s, rot, pos))


def ssl_to_world(ssl_local: Any, vectors: Any) -> Tensor:
    """s_world(t) = R_root(t) s_local(t) + p_root(t), the inverse of
    :func:`world_to_local_ssl`.

    ssl_local (..., T, 3) in the character's frame; vectors (..., T, 300), whose [75:81] is the
    root's global rotation (6D) and [0:3] the root (pelvis) world position. -> (..., T, 3)
    tensor (float64 unless the inputs are a float tensor of another precision).
    """
    s = ssl_local if torch.is_tensor(ssl_local) else torch.as_tensor(np.asarray(ssl_local))
    v = vectors if torch.is_tensor(vectors) else torch.as_tensor(np.asarray(vectors))
    if v.dim() < 2 or v.shape[-1] != MOTION_DIM:
        raise ValueError(f"vectors: expected shape (..., T, {MOTION_DIM}), got {tuple(v.shape)}")
    if tuple(s.shape) != tuple(v.shape[:-1]) + (3,):
        raise ValueError(
            f"ssl_local: expected shape {tuple(v.shape[:-1]) + (3,)}, got {tuple(s.shape)}"
        )
    dtype = torch.promote_types(s.dtype, v.dtype)
    if not dtype.is_floating_point:
        dtype = torch.float64
    s, v = s.to(dtype), v.to(device=s.device, dtype=dtype)
    return source_frame.to_world(s, sixd_to_matrix(v[..., ROOT_ROT]), v[..., ROOT_POS])


# ---------------------------------------------------------------------- normalization
@dataclass
class MotionStats:
    """Per-dimension mean and (population) std of motion vectors over all their frames."""

    mean: np.ndarray
    std: np.ndarray
    count: int
    eps: float = 1e-5

    @classmethod
    def from_vectors(cls, vectors: Iterable[Any], eps: float = 1e-5) -> "MotionStats":
        """Streaming over an iterable of (..., 300) arrays/tensors, float64 (Chan's merge)."""
        n = 0
        mean = m2 = None
        for v in vectors:
            x = (v.detach().cpu().double().numpy() if torch.is_tensor(v)
                 else np.asarray(v, dtype=np.float64))
            x = x.reshape(-1, x.shape[-1])
            if mean is not None and x.shape[1] != mean.shape[0]:
                raise ValueError(f"vectors of width {x.shape[1]} after width {mean.shape[0]}")
            k = x.shape[0]
            if k == 0:
                continue
            m_b = x.mean(axis=0)
            m2_b = ((x - m_b) ** 2).sum(axis=0)
            if mean is None:
                n, mean, m2 = k, m_b, m2_b
                continue
            delta = m_b - mean
            total = n + k
            mean = mean + delta * (k / total)
            m2 = m2 + m2_b + delta**2 * (n * k / total)
            n = total
        if mean is None:
            raise ValueError("MotionStats.from_vectors: no frames given")
        return cls(mean=mean, std=np.sqrt(m2 / n), count=int(n), eps=float(eps))

    @property
    def std_floored(self) -> np.ndarray:
        return np.maximum(self.std, self.eps)

    def grouped(self) -> "MotionStats":
        """The same means with one std per part of the layout (`LAYOUT`: root position, joint
        positions, root rotation, local rotations, velocities), the root mean square of that
        part's per-dimension stds. Per-dimension standardisation blows the ~170 nearly still
        dimensions of a motion set (sub-degree twists, velocities) up to unit variance, so the
        loss weighs their noise like the turn of the root; per part, they stay small."""
        std = self.std.astype(np.float64).copy()
        for sl in LAYOUT.values():
            std[sl] = np.sqrt(np.mean(self.std[sl].astype(np.float64) ** 2))
        return MotionStats(mean=self.mean.copy(), std=std, count=self.count, eps=self.eps)

    def _like(self, x: Any) -> tuple[Any, Any]:
        if torch.is_tensor(x):
            kw = {"dtype": x.dtype if x.is_floating_point() else torch.float32,
                  "device": x.device}
            return torch.as_tensor(self.mean, **kw), torch.as_tensor(self.std_floored, **kw)
        dt = np.asarray(x).dtype
        dt = dt if np.issubdtype(dt, np.floating) else np.float32
        return self.mean.astype(dt), self.std_floored.astype(dt)

    def normalize(self, x: Any) -> Any:
        mean, std = self._like(x)
        return (x - mean) / std

    def denormalize(self, x: Any) -> Any:
        mean, std = self._like(x)
        return x * std + mean

    def save(self, path: str | os.PathLike) -> None:
        """Write an .npz atomically (a temp file in the same folder, then os.replace)."""
        path = os.fspath(path)
        folder = os.path.dirname(os.path.abspath(path))
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".stats-", suffix=".npz.tmp", dir=folder)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, mean=self.mean, std=self.std, count=np.int64(self.count),
                         eps=np.float64(self.eps))
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def load(cls, path: str | os.PathLike) -> "MotionStats":
        with np.load(os.fspath(path)) as data:
            missing = [k for k in ("mean", "std", "count") if k not in data.files]
            if missing:
                raise KeyError(f"motion stats file {os.fspath(path)!r} lacks keys {missing}")
            eps = float(data["eps"]) if "eps" in data.files else 1e-5
            return cls(mean=np.asarray(data["mean"], dtype=np.float64),
                       std=np.asarray(data["std"], dtype=np.float64),
                       count=int(data["count"]), eps=eps)


__all__ = [
    "MOTION_FPS",
    "MOTION_DIM",
    "ROOT_POS",
    "JOINT_POS",
    "POS",
    "ROOT_ROT",
    "LOCAL_ROT",
    "ROT",
    "VEL",
    "LAYOUT",
    "positions_from_vector",
    "rot6d_from_vector",
    "velocities_from_vector",
    "joint_velocities",
    "vector_from_rotations",
    "mirror_vector",
    "vector_from_rot6d",
    "sam_to_vector",
    "vector_to_sam",
    "facing_direction",
    "canonicalize",
    "Canonicalized",
    "world_to_local_ssl",
    "MotionStats",
]
