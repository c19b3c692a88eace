"""``mospa render``: a video of a clip, its skeleton, its path and its sound source.

This module holds the job from end to end: :func:`render_clip` checks the arrays, works out
the loudness, picks MP4 or GIF and hands the frames of a :class:`FrameDrawer` to the encoder;
:func:`render_command` is the command line around it. The parts live beside it:

- :mod:`mospa.media.motion_file`: reading the inputs (:func:`load_motion_file`, :func:`retime`);
- :mod:`mospa.media.loudness`: the two ears' wav files and the per-frame loudness;
- :mod:`mospa.media.camera`: the fixed orthographic camera (:class:`View`) and the framing
  (:func:`camera_limits` over every joint of every frame of both motions, the source and the
  floor grid, so nothing leaves the picture during the clip);
- :mod:`mospa.media.drawing`: the picture (stick figure, floor grid and shadow, fading root
  trail, the source as a star with a ring sized by the loudness, caption, clock), drawn once
  and blitted frame by frame;
- :mod:`mospa.media.encoding`: the files (MP4, GIF, atomic output).

Every name of those modules that ``mospa.media.render`` had is still importable from here.

Output: H.264 MP4 (yuv420p) through the ffmpeg binary bundled with ``imageio-ffmpeg``, with the
two ears as a stereo AAC track when audio is given; a GIF (Pillow) when the path ends in
``.gif`` or when ``imageio-ffmpeg`` is not installed (then ``out`` gets the ``.gif`` suffix
and the path actually written is returned). Files are written atomically: a temporary file in
the same folder, renamed at the end; nothing is left behind on error.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mospa.body.joints import NUM_JOINTS
from mospa.media import FPS, MediaError
from mospa.media.camera import GRID_STEP, View, camera_limits, floor_grid
from mospa.media.drawing import TRAIL_SECONDS, FrameDrawer
from mospa.media.encoding import atomic_output, find_ffmpeg, write_gif, write_mp4
from mospa.media.loudness import LOUDNESS_RANGE_DB, loudness_from_audio, read_ears
from mospa.media.motion_file import load_motion_file, retime


def _check_joints(name: str, x: Any, out: Path) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (NUM_JOINTS, 3) or a.shape[0] < 1:
        raise MediaError(f"rendering {out}: {name} has shape {a.shape}; expected (T, {NUM_JOINTS}, 3)")
    if not np.isfinite(a).all():
        raise MediaError(f"rendering {out}: {name} contains NaN or infinite values")
    return a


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

    ffmpeg = None if out.suffix.lower() == ".gif" else find_ffmpeg()
    if ffmpeg is None and out.suffix.lower() != ".gif":
        warnings.warn(f"imageio-ffmpeg is not installed: writing a GIF without audio instead of {out}",
                      RuntimeWarning, stacklevel=2)
        out = out.with_suffix(".gif")
    drawer = FrameDrawer(panels, titles=titles or (), source_world=source_world, loudness=loudness,
                         caption=caption, fps=fps, size=(w, h), view=view, blit=blit)
    try:
        if ffmpeg is None:
            write_gif(drawer, out, fps)
        else:
            write_mp4(ffmpeg, drawer, out, fps, audio, sample_rate, crf)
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
    "GRID_STEP",
    "LOUDNESS_RANGE_DB",
    "TRAIL_SECONDS",
    "FrameDrawer",
    "View",
    "atomic_output",
    "camera_limits",
    "floor_grid",
    "load_motion_file",
    "loudness_from_audio",
    "read_ears",
    "render_clip",
    "render_command",
    "retime",
]
