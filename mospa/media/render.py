"""``mospa render``: a video of a clip, its skeleton, its path and its sound source.

Picture: the 25 joints as a stick figure (bones from :data:`mospa.body.joints.PARENTS`, left
bones blue, right bones red, midline grey, as in :mod:`mospa.media.preview`), a floor grid with the
figure's shadow, the root path of the last 2 s as a fading trail on the floor, the sound source
as a star with a ring whose size follows the loudness of the two ears, a caption and the clock.
With a ground truth the two motions stand side by side in two panels of one camera.

How it is drawn (chosen for speed): every 3-D point is projected by a FIXED orthographic
camera (azimuth 35 deg, elevation 20 deg, Y up; :class:`View`) to 2-D once for the whole clip,
up front, with numpy. The figure is built once on a plain Agg canvas with 2-D artists only
(``LineCollection`` for bones, shadow, trail and grid; ``Line2D`` markers for joints and the
source). The static layer (grid, caption, titles) is drawn once and kept as a bitmap; each
frame restores it and draws only the moving artists (``draw_artist``, "blitting"), then the
RGBA buffer is read. mplot3d, re-creating figures and full redraws are all avoided; see
``benchmarks/render.py`` for what each costs. ``blit=False`` redraws the whole canvas with
``fig.canvas.draw()`` every frame instead (same pixels, slower).

The camera limits come from :func:`camera_limits` over every joint of every frame of both
motions, the source and the floor grid, so nothing leaves the picture during the clip.

Output: H.264 MP4 (yuv420p) through the ffmpeg binary bundled with ``imageio-ffmpeg``, with the
two ears as a stereo AAC track when audio is given; a GIF (Pillow) when the path ends in
``.gif`` or when ``imageio-ffmpeg`` is not installed (then ``out`` gets the ``.gif`` suffix
and the path actually written is returned). Files are written atomically: a temporary file in
the same folder, renamed at the end; nothing is left behind on error.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from mospa.body.joints import NUM_JOINTS, PARENTS
from mospa.media import MediaError

FPS = 30
TRAIL_SECONDS = 2.0
LOUDNESS_RANGE_DB = 40.0
GRID_STEP = 0.5  # metres between floor grid lines
_BONES = np.array([(p, j) for j, p in enumerate(PARENTS) if p >= 0], dtype=np.int64)  # (24, 2)
_LEFT = {1, 4, 7, 10, 13, 16, 18, 20, 23}
_RIGHT = {2, 5, 8, 11, 14, 17, 19, 21, 24}
_GENRES = ("dull", "neutral", "sensitive")


# ---------------------------------------------------------------------- camera
@dataclass(frozen=True)
class View:
    """A fixed orthographic camera looking at the scene from azimuth/elevation (degrees).

    Azimuth 0 looks from +z (the front of a body in the rest pose) toward -z; positive
    azimuths move the camera toward +x. Screen x = the camera's right, screen y = its up.
    """

    azimuth: float = 35.0
    elevation: float = 20.0

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward) unit vectors in world coordinates; forward points away."""
        a, e = math.radians(self.azimuth), math.radians(self.elevation)
        to_camera = np.array([math.sin(a) * math.cos(e), math.sin(e), math.cos(a) * math.cos(e)])
        forward = -to_camera
        right = np.cross(forward, (0.0, 1.0, 0.0))
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return right, up, forward

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) world points -> ((..., 2) screen coordinates, (..., ) depth; larger = farther)."""
        right, up, forward = self.basis()
        p = np.asarray(points, dtype=np.float64)
        m = np.stack([right, up], axis=1)  # (3, 2)
        return p @ m, p @ forward


def camera_limits(points: np.ndarray, view: View | None = None, aspect: float = 4 / 3,
                  margin: float = 0.06, min_extent: float = 1.0) -> tuple[float, float, float, float]:
    """Screen limits (x0, x1, y0, y1) that keep every point in view, with the given aspect.

    points: any (..., 3) array of world positions (every joint of every frame, the source,
    the floor grid corners); NaN rows are ignored. The box around their projections is grown
    by ``margin`` of its size on each side, to at least ``min_extent`` metres, then widened
    in one direction to width / height = ``aspect`` (the panel's pixel aspect, so metres
    are square on screen).
    """
    view = view or View()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        raise MediaError("camera_limits: no finite points to frame")
    xy, _ = view.project(pts)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre = (lo + hi) / 2
    w, h = (hi - lo) * (1 + 2 * margin)
    w, h = max(w, min_extent), max(h, min_extent)
    if w / h < aspect:
        w = h * aspect
    else:
        h = w / aspect
    return (float(centre[0] - w / 2), float(centre[0] + w / 2),
            float(centre[1] - h / 2), float(centre[1] + h / 2))


def floor_grid(points: np.ndarray, floor_y: float, step: float = GRID_STEP,
               pad: float = 0.5) -> np.ndarray:
    """Grid line segments (K, 2, 3) on the plane y = floor_y covering the points' x/z extent."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    x0, x1 = np.floor((pts[:, 0].min() - pad) / step) * step, np.ceil((pts[:, 0].max() + pad) / step) * step
    z0, z1 = np.floor((pts[:, 2].min() - pad) / step) * step, np.ceil((pts[:, 2].max() + pad) / step) * step
    segs = [((x, floor_y, z0), (x, floor_y, z1)) for x in np.arange(x0, x1 + step / 2, step)]
    segs += [((x0, floor_y, z), (x1, floor_y, z)) for z in np.arange(z0, z1 + step / 2, step)]
    return np.asarray(segs, dtype=np.float64)


# ---------------------------------------------------------------------- loudness
def loudness_from_audio(audio: np.ndarray, sample_rate: int, frames: int, fps: int = FPS,
                        range_db: float = LOUDNESS_RANGE_DB) -> np.ndarray:
    """Per-frame loudness (frames,) in [0, 1] of a two-ear clip (2, N) (or mono (N,)).

    Frame k gets the RMS of both ears over the samples shown during it,
    [k * sr / fps, (k + 1) * sr / fps). In dB relative to the clip's loudest frame, the top
    ``range_db`` (40 dB) maps linearly to [0, 1]; quieter frames, silence and frames past the
    end of the audio are 0. A silent clip gives all zeros.
    """
    x = np.asarray(audio, dtype=np.float64)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[0] not in (1, 2) or not sample_rate or sample_rate <= 0:
        raise MediaError(f"audio: expected (2, N) samples and a positive sample rate, got shape "
                         f"{tuple(np.shape(audio))} at {sample_rate!r} Hz")
    frames = int(frames)
    power = (x * x).mean(axis=0)
    csum = np.concatenate([[0.0], np.cumsum(power)])
    n = power.shape[0]
    edges = np.round(np.arange(frames + 1) * (sample_rate / fps)).astype(np.int64)
    start, end = np.minimum(edges[:-1], n), np.minimum(edges[1:], n)
    count = end - start
    ms = np.where(count > 0, (csum[end] - csum[start]) / np.maximum(count, 1), 0.0)
    rms = np.sqrt(np.maximum(ms, 0.0))
    if frames == 0 or rms.max() <= 0:
        return np.zeros(frames)
    with np.errstate(divide="ignore"):
        db = 20 * np.log10(rms / rms.max())
    return np.clip(1.0 + db / range_db, 0.0, 1.0)


def read_ears(left: str | os.PathLike, right: str | os.PathLike) -> tuple[np.ndarray, int]:
    """Two mono wav files (one per ear) -> (float32 (2, N), sample rate); lengths trimmed to the shorter."""
    import soundfile as sf

    ears, rates = [], []
    for p in (left, right):
        p = Path(p)
        if not p.is_file():
            raise MediaError(f"{p}: audio file not found")
        try:
            y, sr = sf.read(str(p), dtype="float32", always_2d=True)
        except Exception as e:  # soundfile raises its own error types
            raise MediaError(f"{p}: cannot read audio ({e})") from None
        if y.shape[0] == 0:
            raise MediaError(f"{p}: audio file is empty")
        ears.append(y.mean(axis=1))
        rates.append(int(sr))
    if rates[0] != rates[1]:
        raise MediaError(f"{left} / {right}: ears have different sample rates ({rates[0]} and {rates[1]} Hz)")
    n = min(len(ears[0]), len(ears[1]))
    return np.stack([ears[0][:n], ears[1][:n]]), rates[0]


# ---------------------------------------------------------------------- input files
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
        from mospa.data.layout import read_audio_labels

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
    import torch

    from mospa.body.rotations import axis_angle_to_matrix, sixd_to_matrix
    from mospa.body.skeleton import Skeleton
    from mospa.data.motion import positions_from_vector, rot6d_from_vector
    from mospa.media.preview import source_to_world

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


# ---------------------------------------------------------------------- drawing
def _bone_rgba() -> np.ndarray:
    from matplotlib.colors import to_rgba

    names = ["tab:blue" if j in _LEFT else "tab:red" if j in _RIGHT else "0.25" for _, j in _BONES]
    return np.array([to_rgba(c) for c in names])


class FrameDrawer:
    """Builds one figure for a clip and returns each frame as (H, W, 3) uint8 (see module doc)."""

    CAPTION_PX = 28

    def __init__(self, panels: Sequence[np.ndarray], *, titles: Sequence[str] = (),
                 source_world: np.ndarray | None = None, loudness: np.ndarray | None = None,
                 caption: str = "", fps: int = FPS, size: tuple[int, int] = (640, 480),
                 view: View | None = None, blit: bool = True) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D

        self.view = view or View()
        self.fps = int(fps)
        self.frames = len(panels[0]) if len(panels) else 0
        if any(len(p) != self.frames for p in panels) or self.frames < 1:
            raise MediaError(f"FrameDrawer: every panel needs the same number (>= 1) of frames, got "
                             f"{[len(p) for p in panels]}")
        self.blit = blit
        w, h = int(size[0]), int(size[1])
        n = len(panels)
        self.width, self.height = w * n, h
        dpi = 100
        # +1e-3 px: Agg truncates the figure's float size; this keeps it at exactly W x H.
        self.fig = fig = Figure(figsize=((self.width + 1e-3) / dpi, (h + 1e-3) / dpi), dpi=dpi,
                                facecolor="white")
        self.canvas = FigureCanvasAgg(fig)
        band = self.CAPTION_PX if (caption or titles) else 0
        top = 1.0 - band / h

        everything = [np.asarray(p, np.float64).reshape(-1, 3) for p in panels]
        if source_world is not None:
            everything.append(np.asarray(source_world, np.float64).reshape(-1, 3))
        # The floor: y = 0, or lower when a joint ever goes below it.
        floor_y = min(float(min(np.min(np.asarray(p)[..., 1]) for p in panels)), 0.0)
        grid = floor_grid(np.concatenate(everything), floor_y)
        limits = camera_limits(np.concatenate(everything + [grid.reshape(-1, 3)]), self.view,
                               aspect=w / (h - band))
        self.limits = limits
        self.floor_y = floor_y

        loud = None if loudness is None else np.clip(np.asarray(loudness, np.float64), 0, 1)
        src = None
        if source_world is not None:
            s = np.asarray(source_world, np.float64)
            s = np.broadcast_to(s, (self.frames, 3)) if s.shape == (3,) else s
            src_xy, _ = self.view.project(s)
            base = s.copy()
            base[:, 1] = floor_y
            base_xy, _ = self.view.project(base)
            src = (src_xy, base_xy)
        self._loud = loud
        self._src = src

        bone_rgba = _bone_rgba()
        self._bone_rgba = bone_rgba
        self._dynamic: list = []
        self._panels = []
        trail_n = max(int(round(TRAIL_SECONDS * self.fps)), 2)
        ramp = np.linspace(0.05, 0.9, trail_n - 1)
        self._trail_rgba = np.column_stack([np.full((trail_n - 1, 3), 0.35), ramp])
        self._trail_n = trail_n
        grid_xy, _ = self.view.project(grid)
        for k, joints in enumerate(panels):
            ax = fig.add_axes((k / n, 0.0, 1.0 / n, top))
            ax.set_axis_off()
            ax.set_xlim(limits[0], limits[1])
            ax.set_ylim(limits[2], limits[3])
            ax.add_collection(LineCollection(grid_xy, colors="0.86", linewidths=0.8, zorder=0))
            if k < len(titles) and titles[k]:
                ax.text(0.02, 0.98, titles[k], transform=ax.transAxes, ha="left", va="top",
                        fontsize=10, color="0.2")
            j = np.asarray(joints, np.float64)
            xy, depth = self.view.project(j)
            shadow = j.copy()
            shadow[..., 1] = floor_y
            shadow_xy, _ = self.view.project(shadow)
            root_floor = shadow_xy[:, 0]
            art = {
                "shadow": LineCollection([], colors=(0, 0, 0, 0.12), linewidths=2.5, zorder=1),
                "trail": LineCollection([], linewidths=2.0, zorder=2),
                "bones": LineCollection([], linewidths=2.6, zorder=4, capstyle="round"),
                "dots": Line2D([], [], ls="none", marker="o", ms=2.6, color="0.15", zorder=5),
            }
            for name in ("shadow", "trail", "bones"):
                ax.add_collection(art[name])
            ax.add_line(art["dots"])
            if src is not None:
                art["stem"] = Line2D([], [], ls=(0, (2, 2)), lw=1.0, color="0.55", zorder=3)
                art["ring"] = Line2D([], [], ls="none", marker="o", mfc="none", mec="darkorange",
                                     mew=1.5, alpha=0.7, zorder=6)
                art["star"] = Line2D([], [], ls="none", marker="*", mfc="gold", mec="k", mew=0.8, zorder=7)
                for name in ("stem", "ring", "star"):
                    ax.add_line(art[name])
            self._panels.append({"xy": xy, "depth": depth, "shadow": shadow_xy, "root": root_floor, "art": art})
            self._dynamic.extend(sorted(art.values(), key=lambda a: a.get_zorder()))  # blit in z order
        if caption:
            fig.text(0.5, 1.0 - 0.5 * band / h, caption, ha="center", va="center", fontsize=11, color="0.1")
        self._clock = fig.text(0.99, 0.012, "", ha="right", va="bottom", fontsize=9, color="0.35",
                               family="monospace")
        self._dynamic.append(self._clock)
        self._background = None
        self._clock_cache: dict[str, Any] = {}
        if blit:
            for a in self._dynamic:
                a.set_animated(True)
            self.canvas.draw()
            self._background = self.canvas.copy_from_bbox(fig.bbox)

    def _update(self, t: int) -> None:
        for p in self._panels:
            art, xy = p["art"], p["xy"][t]
            bone_depth = p["depth"][t][_BONES].mean(axis=1)
            order = np.argsort(-bone_depth, kind="stable")  # far bones first, near ones on top
            art["bones"].set_segments(xy[_BONES[order]])
            art["bones"].set_color(self._bone_rgba[order])
            art["shadow"].set_segments(p["shadow"][t][_BONES])
            art["dots"].set_data(xy[:, 0], xy[:, 1])
            lo = max(0, t - self._trail_n + 1)
            path = p["root"][lo:t + 1]
            if len(path) >= 2:
                segs = np.stack([path[:-1], path[1:]], axis=1)
                art["trail"].set_segments(segs)
                art["trail"].set_color(self._trail_rgba[-len(segs):])
            else:
                art["trail"].set_segments([])
            if self._src is not None:
                s_xy, b_xy = self._src[0][t], self._src[1][t]
                level = 0.5 if self._loud is None else float(self._loud[min(t, len(self._loud) - 1)])
                art["stem"].set_data([s_xy[0], b_xy[0]], [s_xy[1], b_xy[1]])
                art["star"].set_data([s_xy[0]], [s_xy[1]])
                art["star"].set_markersize(11 + 13 * level)
                art["ring"].set_data([s_xy[0]], [s_xy[1]])
                art["ring"].set_markersize(14 + 46 * level)
                art["ring"].set_alpha(0.25 + 0.6 * level)
        self._clock.set_text(f"{t / self.fps:5.1f} s")

    def _draw_clock(self) -> None:
        # Text is the dearest artist to draw; the clock shows 0.1 s steps, so each of its
        # strings is rasterized once and then pasted from a cache (drawn first, right after the
        # background, so the pasted box never covers a moving artist).
        key = self._clock.get_text()
        region = self._clock_cache.get(key)
        if region is not None:
            self.canvas.restore_region(region)
            return
        self.fig.draw_artist(self._clock)
        box = self._clock.get_window_extent(self.canvas.get_renderer()).expanded(1.1, 1.3)
        self._clock_cache[key] = self.canvas.copy_from_bbox(box)

    def frame_rgba(self, t: int) -> np.ndarray:
        """Frame ``t`` as an (H, W, 4) uint8 view of the canvas (valid until the next frame)."""
        self._update(t)
        if self.blit:
            self.canvas.restore_region(self._background)
            self._draw_clock()
            for a in self._dynamic:
                if a is not self._clock:
                    a.axes.draw_artist(a)
        else:
            self.canvas.draw()
        buf = np.asarray(self.canvas.buffer_rgba())
        if buf.shape[:2] != (self.height, self.width):  # pragma: no cover - guarded by the size fix
            raise MediaError(f"internal: canvas is {buf.shape[1]}x{buf.shape[0]}, expected "
                             f"{self.width}x{self.height}")
        return buf

    def frame(self, t: int) -> np.ndarray:
        """Frame ``t`` as a contiguous (H, W, 3) uint8 array (a fresh copy)."""
        return np.ascontiguousarray(self.frame_rgba(t)[:, :, :3])

    def __iter__(self) -> Iterator[np.ndarray]:
        for t in range(self.frames):
            yield self.frame(t)

    def close(self) -> None:
        self.fig.clear()


# ---------------------------------------------------------------------- writing
@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """:func:`mospa.utils.io.atomic_path`, and the file gets the usual permissions.

    The temporary file comes from ``mkstemp`` (mode 0600); a video or export is meant to be
    shared (reports, web viewers), so it is given 0666 minus the umask before the rename.
    """
    from mospa.utils.io import atomic_path

    with atomic_path(path, suffix=suffix) as tmp:
        yield tmp
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)


def _ffmpeg():
    """The imageio_ffmpeg module, or None when it is not installed."""
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    return imageio_ffmpeg


def _check_joints(name: str, x: Any, out: Path) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (NUM_JOINTS, 3) or a.shape[0] < 1:
        raise MediaError(f"rendering {out}: {name} has shape {a.shape}; expected (T, {NUM_JOINTS}, 3)")
    if not np.isfinite(a).all():
        raise MediaError(f"rendering {out}: {name} contains NaN or infinite values")
    return a


def _write_wav(folder: Path, audio: np.ndarray, sample_rate: int, seconds: float) -> Path:
    import soundfile as sf

    n = int(round(seconds * sample_rate))
    x = np.zeros((n, 2), np.float32)
    a = np.asarray(audio, np.float32)
    a = np.repeat(a, 2, axis=0) if a.shape[0] == 1 else a
    m = min(n, a.shape[1])
    x[:m] = np.clip(a[:, :m].T, -1.0, 1.0)
    fd, tmp = tempfile.mkstemp(prefix=".render-audio-", suffix=".wav", dir=folder)
    os.close(fd)
    try:
        sf.write(tmp, x, int(sample_rate), subtype="PCM_16")
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def _write_mp4(ffmpeg, drawer: FrameDrawer, out: Path, fps: int, audio, sample_rate, crf: int) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    wav = None
    try:
        if audio is not None:
            wav = _write_wav(out.parent, audio, sample_rate, drawer.frames / fps)
        params = ["-crf", str(int(crf)), "-preset", "veryfast", "-movflags", "+faststart"]
        if wav is not None:
            params += ["-ar", "48000", "-ac", "2", "-b:a", "160k"]
        with atomic_output(out, suffix=".mp4") as tmp:
            gen = ffmpeg.write_frames(
                str(tmp), (drawer.width, drawer.height), fps=fps, codec="libx264", pix_fmt_in="rgba",
                pix_fmt_out="yuv420p", quality=None, macro_block_size=2, ffmpeg_log_level="error",
                output_params=params, audio_path=str(wav) if wav else None,
                audio_codec="aac" if wav else None)
            try:
                gen.send(None)
                for t in range(drawer.frames):
                    gen.send(drawer.frame_rgba(t))  # ffmpeg converts RGBA itself: no copy here
            except (OSError, RuntimeError) as e:
                raise MediaError(f"{out}: ffmpeg failed while encoding ({e})") from None
            finally:
                gen.close()
    finally:
        if wav is not None:
            wav.unlink(missing_ok=True)


def _write_gif(drawer: FrameDrawer, out: Path, fps: int) -> None:
    from PIL import Image

    # One palette for the whole clip (median cut over the first, middle and last frames), then
    # every frame is mapped onto it: a per-frame median cut costs ~40x more.
    picks = sorted({0, drawer.frames // 2, drawer.frames - 1})
    sample = Image.fromarray(np.concatenate([drawer.frame(t) for t in picks], axis=0))
    palette = sample.quantize(colors=255, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in drawer]
    with atomic_output(out, suffix=".gif") as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=int(round(1000 / fps)), loop=0, optimize=False, disposal=1)


def render_clip(joints: np.ndarray, out: str | os.PathLike, *, gt_joints: np.ndarray | None = None,
                source_world: np.ndarray | None = None, loudness: np.ndarray | None = None,
                audio: np.ndarray | None = None, sample_rate: int | None = None, caption: str = "",
                fps: int = FPS, size: tuple[int, int] = (640, 480), titles: Sequence[str] | None = None,
                view: View | None = None, blit: bool = True, crf: int = 20) -> Path:
    """Render a clip to ``out`` (MP4, or GIF for a .gif path / without imageio-ffmpeg).

    joints (T, 25, 3) world positions at ``fps``; gt_joints (T', 25, 3) puts the ground truth
    in a second panel of the same camera (both are cut to the shorter); source_world (T, 3) or
    (3,); loudness (T,) in [0, 1] sizes the source marker (computed from ``audio`` when None;
    constant without audio); audio (2, N) float in [-1, 1] at ``sample_rate`` is muxed into the
    MP4 as stereo AAC (cut or padded with silence to the video's length). ``size`` is
    (width, height) of ONE panel, so with ``gt_joints`` the video is twice as wide; both are
    rounded up to even numbers (H.264 yuv420p). ``titles`` names the panels (default
    "generated" / "ground truth" with a ground truth). Returns the path written.
    """
    out = Path(out)
    joints = _check_joints("joints", joints, out)
    panels = [joints]
    if gt_joints is not None:
        gt = _check_joints("gt_joints", gt_joints, out)
        t = min(len(joints), len(gt))
        panels = [joints[:t], gt[:t]]
        titles = list(titles) if titles is not None else ["generated", "ground truth"]
    frames = len(panels[0])
    if fps <= 0:
        raise MediaError(f"rendering {out}: fps must be positive, got {fps}")
    if source_world is not None:
        s = np.asarray(source_world, np.float64)
        if s.shape == (3,):
            s = np.broadcast_to(s, (frames, 3))
        elif s.ndim == 2 and s.shape[1] == 3 and len(s) >= frames:
            s = s[:frames]
        else:
            raise MediaError(f"rendering {out}: source_world has shape {s.shape}; expected (3,) or "
                             f"({frames}, 3)")
        if not np.isfinite(s).all():
            raise MediaError(f"rendering {out}: source_world contains NaN or infinite values")
        source_world = s
    if audio is not None:
        audio = np.asarray(audio, np.float64)
        if audio.ndim == 1:
            audio = audio[None]
        if audio.ndim != 2 or audio.shape[0] not in (1, 2) or not sample_rate or sample_rate <= 0:
            raise MediaError(f"rendering {out}: audio must be (2, N) with a positive sample_rate, got shape "
                             f"{audio.shape} at {sample_rate!r} Hz")
    if loudness is None and audio is not None:
        loudness = loudness_from_audio(audio, int(sample_rate), frames, fps)
    if loudness is not None:
        loudness = np.asarray(loudness, np.float64).reshape(-1)
        if len(loudness) < frames:
            loudness = np.concatenate([loudness, np.zeros(frames - len(loudness))])
    w, h = (int(size[0]) + int(size[0]) % 2, int(size[1]) + int(size[1]) % 2)
    if w < 16 or h < 16:
        raise MediaError(f"rendering {out}: size {tuple(size)} is too small")

    ffmpeg = None if out.suffix.lower() == ".gif" else _ffmpeg()
    if ffmpeg is None and out.suffix.lower() != ".gif":
        warnings.warn(f"imageio-ffmpeg is not installed: writing a GIF without audio instead of {out}",
                      RuntimeWarning, stacklevel=2)
        out = out.with_suffix(".gif")
    drawer = FrameDrawer(panels, titles=titles or (), source_world=source_world, loudness=loudness,
                         caption=caption, fps=fps, size=(w, h), view=view, blit=blit)
    try:
        if ffmpeg is None:
            _write_gif(drawer, out, fps)
        else:
            _write_mp4(ffmpeg, drawer, out, fps, audio, sample_rate, crf)
    finally:
        drawer.close()
    return out


# ---------------------------------------------------------------------- command
def _parse_size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX,]\s*(\d+)\s*", text or "")
    if not m:
        raise MediaError(f"--size must be WIDTHxHEIGHT (e.g. 640x480), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def render_command(args) -> int:
    """What ``mospa render`` does (see :func:`render_clip`)."""
    fps = int(args.fps)
    if fps <= 0:
        raise MediaError(f"--fps must be positive, got {args.fps}")
    kw = {"smplx_model": getattr(args, "smplx_model", None), "src_fps": getattr(args, "src_fps", None)}
    clip = load_motion_file(args.input, **kw)
    joints, source = clip["joints"], clip["source_world"]
    gt = None
    if args.gt:
        gclip = load_motion_file(args.gt, **kw)
        gt = gclip["joints"]
        if source is None:
            source = gclip["source_world"]
        if len(gt) != len(joints):
            print(f"note: {args.input} has {len(joints)} frames and {args.gt} {len(gt)}; rendering "
                  f"the first {min(len(gt), len(joints))}")
    if fps != clip["fps"]:
        joints = retime(joints, clip["fps"], fps)
        gt = retime(gt, clip["fps"], fps) if gt is not None else None
        source = retime(source, clip["fps"], fps) if source is not None else None

    audio = sr = None
    if args.audio and args.audio_dir:
        raise MediaError("give either --audio L.wav,R.wav or --audio-dir DIR, not both")
    if args.audio:
        parts = [p for p in args.audio.split(",") if p]
        if len(parts) != 2:
            raise MediaError(f"--audio must be two files, left and right ear: L.wav,R.wav; got {args.audio!r}")
        audio, sr = read_ears(parts[0], parts[1])
    elif args.audio_dir:
        name = clip["id"] or Path(args.input).stem
        folder = Path(args.audio_dir)
        left, right = folder / f"{name}_l.wav", folder / f"{name}_r.wav"
        if not (left.is_file() and right.is_file()):
            raise MediaError(f"--audio-dir {folder}: expected {left.name} and {right.name} for {args.input}")
        audio, sr = read_ears(left, right)
    caption = args.caption if args.caption is not None else clip["caption"]
    size = _parse_size(args.size) if getattr(args, "size", None) else (640, 480)
    written = render_clip(joints, args.out, gt_joints=gt, source_world=source, audio=audio, sample_rate=sr,
                          caption=caption, fps=fps, size=size)
    n = min(len(joints), len(gt)) if gt is not None else len(joints)
    with_audio = " with audio" if audio is not None and written.suffix != ".gif" else ""
    print(f"wrote {written}: {n} frames at {fps} fps{with_audio}")
    return 0


__all__ = [
    "FPS",
    "FrameDrawer",
    "View",
    "camera_limits",
    "floor_grid",
    "load_motion_file",
    "loudness_from_audio",
    "read_ears",
    "render_clip",
    "render_command",
    "retime",
]
