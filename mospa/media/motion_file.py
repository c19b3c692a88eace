"""Reading motion inputs: any motion file mospa knows, as joint positions at the video rate.

Owns :func:`load_motion_file`, which reads a SAM-style npz, a file written by ``mospa sample``,
a 300-d motion (npz or .npy) or bare joint positions, brings it to the wanted frame rate, puts
the sound source in world coordinates and names the clip (genre, scene, id) for its caption;
and :func:`retime`, the linear resampling along time that ``mospa render --fps`` uses. Both
``mospa render`` and ``mospa export`` read their inputs here.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mospa.body.joints import NUM_JOINTS
from mospa.body.rotations import axis_angle_to_matrix, sixd_to_matrix
from mospa.body.skeleton import Skeleton
from mospa.data.layout import read_audio_labels
from mospa.data.motion import positions_from_vector, rot6d_from_vector
from mospa.media import FPS, MediaError
from mospa.media.preview import source_to_world

_GENRES = ("dull", "neutral", "sensitive")


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise MediaError(f"{path}: no such file")
    ext = path.suffix.lower()
    try:
        if ext == ".npy":
            arr = np.load(path, allow_pickle=False)
            if arr.ndim == 2 and arr.shape[1] == 300:
                return {"motion": arr}
            if arr.ndim == 3 and arr.shape[1:] == (NUM_JOINTS, 3):
                return {"joints": arr}
            raise MediaError(f"{path}: array of shape {arr.shape}; expected a 300-d motion (T, 300) "
                             f"or joint positions (T, {NUM_JOINTS}, 3)")
        if ext == ".npz":
            with np.load(path, allow_pickle=False) as z:
                return {k: np.asarray(z[k]) for k in z.files}
    except MediaError:
        raise
    except Exception as e:
        raise MediaError(f"{path}: cannot read ({e})") from None
    raise MediaError(f"{path}: unsupported file type {ext!r}; expected a SAM-style .npz or a 300-d "
                     f"motion (.npz with 'motion', or .npy)")


def _scalar(data: dict, *keys: str) -> Any:
    for k in keys:
        if k in data and np.ndim(data[k]) == 0:
            return data[k].item()
    return None


def _body_poses(path: Path, poses: np.ndarray) -> np.ndarray:
    shape = poses.shape
    if poses.ndim == 2 and shape[1] in (75, 165):
        poses = poses.reshape(shape[0], -1, 3)
    if poses.ndim != 3 or poses.shape[2] != 3 or poses.shape[1] not in (NUM_JOINTS, 55):
        raise MediaError(f"{path}: 'poses' has shape {shape}; expected axis-angle (T, 55, 3), (T, 165), "
                         f"(T, 25, 3) or (T, 75)")
    return poses.astype(np.float64)


def _stride(path: Path, src_fps: float, fps: int) -> int:
    ratio = src_fps / fps
    if src_fps <= 0 or abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise MediaError(f"{path}: motion at {src_fps:g} fps cannot be brought to {fps} fps by keeping every "
                         f"n-th frame; give the right source rate (--src-fps)")
    return int(round(ratio))


def _metadata(path: Path, data: dict) -> dict[str, str | None]:
    genre = data.get("genre")
    name: str | None = None
    if genre is not None and np.ndim(genre) == 0:
        g = genre.item()
        if isinstance(g, str):
            name = g
        elif isinstance(g, (int, np.integer)) and 0 <= int(g) < len(_GENRES):
            name = _GENRES[int(g)]
    seq_id = _scalar(data, "id")
    seq_id = str(seq_id) if seq_id is not None else None
    stem = path.stem
    if seq_id is None and re.fullmatch(r"\d{3}\d*\d", stem) and len(stem) >= 4:
        seq_id = stem  # the SAM id convention: three audio digits ... one genre digit
    if name is None and seq_id and seq_id[-1] in "012" and re.fullmatch(r"\d{4,}", seq_id):
        name = _GENRES[int(seq_id[-1])]  # the default data.genre_map
    scene = _scalar(data, "scene", "class", "label")
    scene = str(scene) if scene is not None else None
    if scene is None and seq_id and re.fullmatch(r"\d{4,}", seq_id):
        for folder in (path.parent, path.parent.parent):
            labels = read_audio_labels(folder / "audio.txt")
            if seq_id[:3] in labels:
                scene = labels[seq_id[:3]] or None
                break
    return {"genre": name, "scene": scene, "id": seq_id}


def load_motion_file(path: str | os.PathLike, *, skeleton=None, smplx_model: str | os.PathLike | None = None,
                     src_fps: float | None = None, fps: int = FPS) -> dict[str, Any]:
    """Read any motion file mospa knows into joints at ``fps`` plus what goes with them.

    Accepted: a SAM-style npz (``poses`` (T, 55, 3) / (T, 165) axis-angle, ``trans`` (T, 3),
    optional ``betas``, ``sound_source`` (T, 3) or (3,) in the character's local frame, ``fps``
    or ``mocap_frame_rate``; without a rate, poses are taken to be at SAM's 120 fps), an npz
    from ``mospa sample`` (the same plus ``motion``, ``genre``), a 300-d motion (npz key
    ``motion`` or an .npy (T, 300), 30 fps), or bare positions (``joints`` (T, 25, 3)).
    Frames are brought to ``fps`` by keeping every n-th one; ``src_fps`` overrides the file's rate.

    Positions: the 300-d vector's own positions when there is one, else FK of poses + trans on
    ``skeleton`` (default :meth:`Skeleton.default`, or ``Skeleton.from_smplx(smplx_model, betas)``).
    The source is put in world coordinates with :func:`mospa.media.preview.source_to_world`.

    Returns dict(joints (T, 25, 3), source_world (T, 3) or None, caption, genre, scene, id, fps,
    rotmats (T, 25, 3, 3) local rotations or None, trans (T, 3) or None, hand_poses (T, 30, 3)
    axis-angle of SMPL-X joints 25..54 or None, skeleton, betas, path).
    Problems raise :class:`MediaError` naming the file.
    """
    path = Path(path)
    data = _read_arrays(path)
    motion = data.get("motion")
    if motion is not None and (motion.ndim != 2 or motion.shape[1] != 300):
        raise MediaError(f"{path}: 'motion' has shape {motion.shape}; expected (T, 300)")
    has_poses = "poses" in data or "trans" in data
    if has_poses:
        missing = [k for k in ("poses", "trans") if k not in data]
        if missing:
            raise MediaError(f"{path}: has {'poses' if 'poses' in data else 'trans'} but is missing key(s) "
                             f"{', '.join(missing)}; has {', '.join(sorted(data))}")
    joints_key = data.get("joints")
    if motion is None and not has_poses and joints_key is None:
        raise MediaError(f"{path}: no motion found: expected 'poses' and 'trans' (SAM layout), 'motion' "
                         f"(T, 300) or 'joints' (T, {NUM_JOINTS}, 3); has keys {', '.join(sorted(data)) or 'none'}")

    betas = np.asarray(data["betas"], np.float64).reshape(-1) if "betas" in data else None
    if smplx_model is not None:
        try:
            skeleton = Skeleton.from_smplx(smplx_model, betas)
        except (OSError, ValueError, KeyError) as e:
            raise MediaError(f"{smplx_model}: cannot build the SMPL-X skeleton ({e})") from None
    skeleton = skeleton or Skeleton.default()

    file_fps = src_fps or _scalar(data, "fps", "mocap_frame_rate", "mocap_framerate")
    if file_fps is None:
        file_fps = FPS if motion is not None or not has_poses else 120  # SAM stores 120 fps
    step = _stride(path, float(file_fps), fps)

    rotmats = trans = hand_poses = None
    if has_poses:
        full = _body_poses(path, data["poses"])
        poses = full[:, :NUM_JOINTS]
        if full.shape[1] > NUM_JOINTS:
            hand_poses = full[::step, NUM_JOINTS:]
        trans_np = np.asarray(data["trans"], np.float64)
        if trans_np.shape != (poses.shape[0], 3):
            raise MediaError(f"{path}: 'trans' has shape {trans_np.shape}; expected ({poses.shape[0]}, 3) "
                             f"to match 'poses'")
        n = poses.shape[0]
        rotmats = axis_angle_to_matrix(torch.from_numpy(poses[::step]))
        trans = torch.from_numpy(trans_np[::step])
    elif motion is not None:
        n = motion.shape[0]
        m = torch.from_numpy(np.asarray(motion, np.float64)[::step])
        rotmats = sixd_to_matrix(rot6d_from_vector(m))
        trans = m[:, :3] - skeleton.rest_like(m)[0]
    else:
        if joints_key.ndim != 3 or joints_key.shape[1:] != (NUM_JOINTS, 3):
            raise MediaError(f"{path}: 'joints' has shape {joints_key.shape}; expected (T, {NUM_JOINTS}, 3)")
        n = joints_key.shape[0]

    if motion is not None:
        if has_poses and motion.shape[0] != n:
            raise MediaError(f"{path}: 'motion' has {motion.shape[0]} frames but 'poses' has {n}")
        joints = np.asarray(positions_from_vector(np.asarray(motion, np.float64)[::step]))
    elif rotmats is not None:
        joints = skeleton.fk_matrices(rotmats, trans).numpy()
    else:
        joints = np.asarray(joints_key, np.float64)[::step]
    if len(joints) == 0:
        raise MediaError(f"{path}: the motion has no frames")

    source_world = None
    if "source_world" in data:
        sw = np.asarray(data["source_world"], np.float64)
        sw = np.broadcast_to(sw, (n, 3)) if sw.shape == (3,) else sw
        if sw.shape != (n, 3):
            raise MediaError(f"{path}: 'source_world' has shape {sw.shape}; expected ({n}, 3) or (3,)")
        source_world = np.array(sw[::step])
    else:
        key = "sound_source" if "sound_source" in data else "ssl" if "ssl" in data else None
        if key is not None:
            ssl = np.asarray(data[key], np.float64)
            ssl = np.broadcast_to(ssl, (n, 3)) if ssl.shape == (3,) else ssl
            if ssl.shape != (n, 3):
                raise MediaError(f"{path}: '{key}' has shape {ssl.shape}; expected ({n}, 3) or (3,)")
            if rotmats is not None:
                source_world = source_to_world(ssl[::step], rotmats[:, 0].numpy(), joints[:, 0])
    arrays = [joints] + ([source_world] if source_world is not None else [])
    if not all(np.isfinite(a).all() for a in arrays):
        raise MediaError(f"{path}: motion or source contains NaN or infinite values")

    meta = _metadata(path, data)
    caption = " · ".join(v for v in (meta["genre"], meta["scene"], meta["id"]) if v)
    return {
        "joints": joints,
        "source_world": source_world,
        "caption": caption,
        **meta,
        "fps": fps,
        "rotmats": rotmats.numpy() if rotmats is not None else None,
        "trans": trans.numpy() if trans is not None else None,
        "hand_poses": hand_poses,
        "skeleton": skeleton,
        "betas": betas,
        "path": path,
    }


def retime(x: np.ndarray, src_fps: float, fps: float) -> np.ndarray:
    """Linear resampling along axis 0 from ``src_fps`` to ``fps`` keeping the duration.

    T frames last T / src_fps seconds; the result has round(T * fps / src_fps) frames, frame k
    taken at time k / fps (clamped to the last input frame).
    """
    x = np.asarray(x, dtype=np.float64)
    if src_fps == fps or len(x) < 2:
        return x
    n_out = max(1, int(round(len(x) * fps / src_fps)))
    t_out = np.minimum(np.arange(n_out) * (src_fps / fps), len(x) - 1)
    flat = x.reshape(len(x), -1)
    t_in = np.arange(len(x))
    out = np.stack([np.interp(t_out, t_in, flat[:, c]) for c in range(flat.shape[1])], axis=1)
    return out.reshape((n_out,) + x.shape[1:])


__all__ = ["load_motion_file", "retime"]
