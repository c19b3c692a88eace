"""``mospa export``: a motion as BVH, as an AMASS-style SMPL-X npz, or as JSON joint positions.

BVH (:func:`export_bvh`)
    The 25-joint tree of :mod:`mospa.body.joints` (names ``JOINT_NAMES``, parents ``PARENTS``),
    bone offsets ``rest_j - rest_parent`` of the skeleton in use (``Skeleton.default()``, or a
    real SMPL-X body with ``--smplx-model``), 30 fps (``Frame Time: 0.0333333``). The ROOT
    (pelvis) has OFFSET 0 0 0 and six channels ``Xposition Yposition Zposition Zrotation
    Xrotation Yrotation``: the positions are the pelvis' world position (rest pelvis +
    ``trans``), so readers that add the root OFFSET and readers that do not agree. The other
    joints have three rotation channels. Euler orders (:data:`EULER_ORDERS`): ZXY for the root
    and the arms, ZYX for legs, spine and head; channels "Zrotation Xrotation Yrotation" mean
    R = Rz(z) @ Rx(x) @ Ry(y) (intrinsic, scipy's ``Rotation.from_euler("ZXY", [z, x, y])``),
    in degrees. The middle angle of an order is limited to +-90 deg, so each joint keeps the
    axis it turns least about in the middle: a body turning round (yaw past 90 deg) or a deep
    knee bend then stays continuous instead of flipping by 180 deg. Each angle is also
    unwrapped over time (adding 360 deg never changes the rotation). The rotations are exact
    either way; readers must honour each joint's CHANNELS order (Blender and three.js do).
    Leaves end in an ``End Site`` half as long as their incoming bone. Units: metres by default
    (Y up, as everywhere in mospa); ``units="cm"`` multiplies offsets and positions by 100.

SMPL-X npz (:func:`export_smplx`)
    What the SMPL-X Blender add-on's "Add Animation" reads (it refuses a file without any of
    ``trans``, ``gender``, ``mocap_frame_rate`` or ``mocap_framerate``, ``betas``, ``poses``,
    and loads with ``allow_pickle=False``, so strings are stored as numpy unicode arrays):
    ``poses`` (T, 165) float64 axis-angle of all 55 SMPL-X joints (our 25: body, jaw and eyes;
    the 30 finger joints are zero unless the input had them), ``trans`` (T, 3), ``betas``
    (the input's, else 16 zeros), ``gender`` "neutral", ``mocap_frame_rate`` and
    ``mocap_framerate`` 30 (both spellings: AMASS SMPL-X and SMPL+H releases differ),
    ``surface_model_type`` "smplx", ``mocap_time_length``, and AMASS' split arrays
    ``root_orient`` (T, 3), ``pose_body`` (T, 63), ``pose_hand`` (T, 90), ``pose_jaw`` (T, 3),
    ``pose_eye`` (T, 6). The world is Y up (SMPL-X's own frame); in the add-on choose the
    "SMPL-X" format, since "AMASS" adds a rotation for AMASS' Z-up world.

JSON (:func:`export_json`)
    ``{"fps": 30, "units": "m", "up": "+y", "decimals": 5, "joints": JOINT_NAMES, "parents":
    PARENTS, "frames": [[[x, y, z] x 25] x T], "source": [[x, y, z] x T]}`` (``source`` only when
    the input has one); values rounded to 5 decimals (10 micrometres).

Every file is written atomically (a temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mospa.body.joints import JOINT_NAMES, NUM_JOINTS, NUM_SMPLX_JOINTS, PARENTS
from mospa.body.rotations import matrix_to_axis_angle
from mospa.body.skeleton import Skeleton
from mospa.media import FPS, MediaError
from mospa.media.encoding import atomic_output
from mospa.media.motion_file import load_motion_file

# Euler order per joint (intrinsic, as the CHANNELS line lists it). The middle angle is the one
# confined to [-90, 90] deg, so it is the axis each joint turns least about: the root turns
# freely about Y (heading) and the arms bend about Y and Z, so they keep X (twist along the
# T-pose arm) in the middle; legs, spine and head bend about X, so they keep Y (twist) there.
ARM_JOINTS = frozenset(JOINT_NAMES.index(n) for n in (
    "left_collar", "right_collar", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist"))
EULER_ORDERS: tuple[str, ...] = tuple("ZXY" if j == 0 or j in ARM_JOINTS else "ZYX" for j in range(NUM_JOINTS))
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
UNITS = {"m": 1.0, "cm": 100.0}
JSON_DECIMALS = 5
FORMATS = ("bvh", "smplx", "json")


# ---------------------------------------------------------------------- Euler angles
_AXIS = {"X": 0, "Y": 1, "Z": 2}


def _parse_order(order: str) -> tuple[int, int, int]:
    axes = tuple(_AXIS.get(c, -1) for c in str(order).upper())
    if len(axes) != 3 or sorted(axes) != [0, 1, 2]:
        raise ValueError(f"Euler order must be three different axes out of X, Y, Z (e.g. 'ZXY'), got {order!r}")
    return axes  # type: ignore[return-value]


def euler_from_matrix(m: np.ndarray, order: str) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 3) intrinsic Euler angles in radians.

    For order "IJK" (e.g. "ZXY") the angles (a, b, c) satisfy R = R_I(a) @ R_J(b) @ R_K(c),
    scipy's ``Rotation.from_euler("IJK", [a, b, c])`` (upper case = intrinsic), which is also
    how a BVH CHANNELS line "Irotation Jrotation Krotation" is read. With s = +1 for the
    cyclic orders (XYZ, YZX, ZXY) and -1 for the others, writing out the product gives
    R[i, k] = s sin b, R[j, k] / R[k, k] = -s tan a, R[i, j] / R[i, i] = -s tan c; b lies in
    [-90, 90] deg. At gimbal lock (cos b ~ 0) c is set to 0 and a is read from column j.
    """
    i, j, k = _parse_order(order)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    r = np.asarray(m, dtype=np.float64)
    if r.ndim < 2 or r.shape[-2:] != (3, 3):
        raise ValueError(f"euler_from_matrix: expected (..., 3, 3), got {r.shape}")
    cos_b = np.hypot(r[..., i, i], r[..., i, j])
    b = np.arctan2(sign * r[..., i, k], cos_b)
    locked = cos_b < 1e-9
    a = np.where(locked, np.arctan2(sign * r[..., k, j], r[..., j, j]),
                 np.arctan2(-sign * r[..., j, k], r[..., k, k]))
    c = np.where(locked, 0.0, np.arctan2(-sign * r[..., i, j], r[..., i, i]))
    return np.stack([a, b, c], axis=-1)


def _axis_matrix(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    p, q = (axis + 1) % 3, (axis + 2) % 3
    out[..., axis, axis] = 1.0
    out[..., p, p], out[..., p, q] = c, -s
    out[..., q, p], out[..., q, q] = s, c
    return out


def matrix_from_euler(angles: np.ndarray, order: str) -> np.ndarray:
    """(..., 3) intrinsic Euler angles in radians -> (..., 3, 3) R_I(a) @ R_J(b) @ R_K(c)."""
    i, j, k = _parse_order(order)
    a = np.asarray(angles, dtype=np.float64)
    return _axis_matrix(i, a[..., 0]) @ _axis_matrix(j, a[..., 1]) @ _axis_matrix(k, a[..., 2])


# ---------------------------------------------------------------------- helpers
def _children() -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(NUM_JOINTS)]
    for j, p in enumerate(PARENTS):
        if p >= 0:
            kids[p].append(j)
    return kids


def bvh_joint_order() -> list[int]:
    """Joint indices in the order their channels appear in a BVH frame (depth first)."""
    kids, order = _children(), []

    def visit(j: int) -> None:
        order.append(j)
        for c in kids[j]:
            visit(c)

    visit(0)
    return order


def _check_rotations(rotmats: Any, trans: Any, out: Path) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(rotmats, dtype=np.float64)
    t = np.asarray(trans, dtype=np.float64)
    if r.ndim != 4 or r.shape[1:] != (NUM_JOINTS, 3, 3) or r.shape[0] < 1:
        raise MediaError(f"exporting {out}: rotations have shape {r.shape}; expected (T, {NUM_JOINTS}, 3, 3)")
    if t.shape != (r.shape[0], 3):
        raise MediaError(f"exporting {out}: trans has shape {t.shape}; expected ({r.shape[0]}, 3)")
    if not (np.isfinite(r).all() and np.isfinite(t).all()):
        raise MediaError(f"exporting {out}: rotations or trans contain NaN or infinite values")
    return r, t


def _fmt(values: np.ndarray) -> str:
    return " ".join(f"{v:.6f}" for v in values)


# ---------------------------------------------------------------------- BVH
def bvh_text(rotmats: np.ndarray, trans: np.ndarray, skeleton=None, fps: int = FPS, units: str = "m") -> str:
    """The BVH file (see the module doc) of local rotations (T, 25, 3, 3) and trans (T, 3)."""
    if units not in UNITS:
        raise MediaError(f"BVH units must be one of {', '.join(UNITS)}, got {units!r}")
    scale = UNITS[units]
    skeleton = skeleton or Skeleton.default()
    r, t = np.asarray(rotmats, np.float64), np.asarray(trans, np.float64)
    ref = torch.zeros((), dtype=torch.float64)
    offsets = skeleton.offsets_like(ref).numpy() * scale
    rest0 = skeleton.rest_like(ref).numpy()[0]
    kids = _children()

    lines = ["HIERARCHY"]

    def write(j: int, depth: int) -> None:
        pad = "\t" * depth
        head = "ROOT" if j == 0 else "JOINT"
        lines.append(f"{pad}{head} {JOINT_NAMES[j]}")
        lines.append(f"{pad}{{")
        off = np.zeros(3) if j == 0 else offsets[j]
        lines.append(f"{pad}\tOFFSET {_fmt(off)}")
        rot = tuple(f"{axis}rotation" for axis in EULER_ORDERS[j])
        chans = (POSITION_CHANNELS + rot) if j == 0 else rot
        lines.append(f"{pad}\tCHANNELS {len(chans)} {' '.join(chans)}")
        for c in kids[j]:
            write(c, depth + 1)
        if not kids[j]:
            lines.append(f"{pad}\tEnd Site")
            lines.append(f"{pad}\t{{")
            lines.append(f"{pad}\t\tOFFSET {_fmt(0.5 * offsets[j])}")
            lines.append(f"{pad}\t}}")
        lines.append(f"{pad}}}")

    write(0, 0)
    order = bvh_joint_order()
    angles = np.stack([euler_from_matrix(r[:, j], EULER_ORDERS[j]) for j in order], axis=1)  # (T, 25, 3)
    angles = np.degrees(np.unwrap(angles, axis=0))
    root = (t + rest0) * scale
    lines += ["MOTION", f"Frames: {len(r)}", f"Frame Time: {1.0 / fps:.7f}"]
    for k in range(len(r)):
        lines.append(_fmt(np.concatenate([root[k], angles[k].reshape(-1)])))
    return "\n".join(lines) + "\n"


def export_bvh(rotmats: np.ndarray, trans: np.ndarray, out: str | os.PathLike, *, skeleton=None,
               fps: int = FPS, units: str = "m") -> Path:
    """Write local rotations (T, 25, 3, 3) + trans (T, 3) as a BVH file; returns ``out``."""
    out = Path(out)
    r, t = _check_rotations(rotmats, trans, out)
    text = bvh_text(r, t, skeleton, fps=fps, units=units)
    with atomic_output(out, suffix=".bvh") as tmp:
        tmp.write_text(text)
    return out


# ---------------------------------------------------------------------- SMPL-X npz
def export_smplx(rotmats: np.ndarray, trans: np.ndarray, out: str | os.PathLike, *,
                 betas: np.ndarray | None = None, hand_poses: np.ndarray | None = None,
                 fps: int = FPS, gender: str = "neutral") -> Path:
    """Write an AMASS-style SMPL-X npz (see the module doc) loadable by the SMPL-X Blender add-on.

    rotmats (T, 25, 3, 3) local rotations, trans (T, 3); hand_poses (T, 30, 3) axis-angle of
    SMPL-X joints 25..54 (zero when None).
    """
    out = Path(out)
    r, t = _check_rotations(rotmats, trans, out)
    frames = len(r)
    body = matrix_to_axis_angle(torch.from_numpy(r)).numpy()  # (T, 25, 3)
    poses = np.zeros((frames, NUM_SMPLX_JOINTS, 3))
    poses[:, :NUM_JOINTS] = body
    if hand_poses is not None:
        hp = np.asarray(hand_poses, np.float64)
        if hp.shape != (frames, NUM_SMPLX_JOINTS - NUM_JOINTS, 3):
            raise MediaError(f"exporting {out}: hand_poses has shape {hp.shape}; expected "
                             f"({frames}, {NUM_SMPLX_JOINTS - NUM_JOINTS}, 3)")
        poses[:, NUM_JOINTS:] = hp
    flat = poses.reshape(frames, NUM_SMPLX_JOINTS * 3)
    b = np.zeros(16) if betas is None else np.asarray(betas, np.float64).reshape(-1)
    arrays = {
        "poses": flat,
        "trans": t.copy(),
        "betas": b,
        "num_betas": np.int64(len(b)),
        "gender": np.array(gender),
        "surface_model_type": np.array("smplx"),
        "mocap_frame_rate": np.float64(fps),
        "mocap_framerate": np.float64(fps),
        "mocap_time_length": np.float64(frames / fps),
        "root_orient": flat[:, 0:3].copy(),
        "pose_body": flat[:, 3:66].copy(),
        "pose_jaw": flat[:, 66:69].copy(),
        "pose_eye": flat[:, 69:75].copy(),
        "pose_hand": flat[:, 75:165].copy(),
    }
    with atomic_output(out, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    return out


# ---------------------------------------------------------------------- JSON
def json_document(joints: np.ndarray, fps: int = FPS, source_world: np.ndarray | None = None,
                  decimals: int = JSON_DECIMALS) -> dict[str, Any]:
    """The JSON export as a dict (see the module doc)."""
    j = np.asarray(joints, np.float64)
    if j.ndim != 3 or j.shape[1:] != (NUM_JOINTS, 3):
        raise MediaError(f"joints have shape {j.shape}; expected (T, {NUM_JOINTS}, 3)")
    doc: dict[str, Any] = {
        "fps": int(fps),
        "units": "m",
        "up": "+y",
        "decimals": int(decimals),
        "joints": list(JOINT_NAMES),
        "parents": list(PARENTS),
        "frames": np.round(j, decimals).tolist(),
    }
    if source_world is not None:
        s = np.asarray(source_world, np.float64)
        s = np.broadcast_to(s, (len(j), 3)) if s.shape == (3,) else s
        if s.shape != (len(j), 3):
            raise MediaError(f"source has shape {s.shape}; expected ({len(j)}, 3) or (3,)")
        doc["source"] = np.round(s, decimals).tolist()
    return doc


def export_json(joints: np.ndarray, out: str | os.PathLike, *, fps: int = FPS,
                source_world: np.ndarray | None = None, decimals: int = JSON_DECIMALS) -> Path:
    """Write joint positions (T, 25, 3) (and the source) as JSON for web viewers."""
    out = Path(out)
    try:
        doc = json_document(joints, fps=fps, source_world=source_world, decimals=decimals)
    except MediaError as e:
        raise MediaError(f"exporting {out}: {e}") from None
    with atomic_output(out, suffix=".json") as tmp:
        tmp.write_text(json.dumps(doc, separators=(",", ":")))
    return out


# ---------------------------------------------------------------------- files
def export_motion(input: str | os.PathLike, out: str | os.PathLike, fmt: str, *,
                  smplx_model: str | os.PathLike | None = None, src_fps: float | None = None,
                  units: str = "m", decimals: int = JSON_DECIMALS) -> Path:
    """Read any motion file (:func:`mospa.media.load_motion_file`) and export it as ``fmt``."""
    if fmt not in FORMATS:
        raise MediaError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if fmt == "bvh" and units not in UNITS:
        raise MediaError(f"--units must be one of {', '.join(UNITS)}, got {units!r}")
    clip = load_motion_file(input, smplx_model=smplx_model, src_fps=src_fps, fps=FPS)
    if fmt == "json":
        return export_json(clip["joints"], out, fps=clip["fps"], source_world=clip["source_world"],
                           decimals=decimals)
    if clip["rotmats"] is None:
        raise MediaError(f"{input}: holds joint positions only; {fmt} export needs rotations "
                         f"('poses' + 'trans', or a 300-d 'motion')")
    if fmt == "bvh":
        return export_bvh(clip["rotmats"], clip["trans"], out, skeleton=clip["skeleton"], fps=clip["fps"],
                          units=units)
    return export_smplx(clip["rotmats"], clip["trans"], out, betas=clip["betas"],
                        hand_poses=clip.get("hand_poses"), fps=clip["fps"])


def export_command(args) -> int:
    """What ``mospa export`` does."""
    written = export_motion(args.input, args.out, args.format, smplx_model=getattr(args, "smplx_model", None),
                            src_fps=getattr(args, "src_fps", None), units=getattr(args, "units", "m") or "m")
    print(f"wrote {written} ({args.format})")
    return 0


__all__ = [
    "EULER_ORDERS",
    "FORMATS",
    "JSON_DECIMALS",
    "bvh_joint_order",
    "bvh_text",
    "euler_from_matrix",
    "export_bvh",
    "export_command",
    "export_json",
    "export_motion",
    "export_smplx",
    "json_document",
    "matrix_from_euler",
]
