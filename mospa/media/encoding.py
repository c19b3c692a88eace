"""Writing media files: videos (H.264 MP4 with the clip's two ears muxed in, or a GIF) and
the atomic, shareable output every video and export goes through.

:func:`atomic_output` is :func:`mospa.utils.io.atomic_path` with the usual permissions.
The MP4 goes through the ffmpeg binary bundled with ``imageio-ffmpeg`` (yuv420p, the audio as
a stereo AAC track from a temporary wav); the GIF through Pillow, with one palette for the
whole clip. Frames come from a :class:`mospa.media.drawing.FrameDrawer`. Files are written
atomically: a temporary file in the same folder, renamed at the end; nothing is left behind
on error.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np
import soundfile as sf

from mospa.media import MediaError
from mospa.media.drawing import FrameDrawer
from mospa.utils.io import atomic_path


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """:func:`mospa.utils.io.atomic_path`, and the file gets the usual permissions.

    The temporary file comes from ``mkstemp`` (mode 0600); a video or export is meant to be
    shared (reports, web viewers), so it is given 0666 minus the umask before the rename.
    """
    with atomic_path(path, suffix=suffix) as tmp:
        yield tmp
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)


def find_ffmpeg():
    """The imageio_ffmpeg module, or None when it is not installed."""
    try:
        import imageio_ffmpeg  # lazy: optional; without it render_clip writes a GIF
    except ImportError:
        return None
    return imageio_ffmpeg


def _write_wav(folder: Path, audio: np.ndarray, sample_rate: int, seconds: float) -> Path:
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


def write_mp4(ffmpeg, drawer: FrameDrawer, out: Path, fps: int, audio, sample_rate, crf: int) -> None:
    """Every frame of ``drawer`` as H.264 (``crf``) to ``out`` through ``ffmpeg`` (the module from
    :func:`find_ffmpeg`), with ``audio`` (2, N) at ``sample_rate`` as stereo AAC when given."""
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


def write_gif(drawer: FrameDrawer, out: Path, fps: int) -> None:
    """Every frame of ``drawer`` as a looping GIF (one palette for the whole clip) to ``out``."""
    from PIL import Image  # lazy: Pillow only for the GIF fallback

    # One palette for the whole clip (median cut over the first, middle and last frames), then
    # every frame is mapped onto it: a per-frame median cut costs ~40x more.
    picks = sorted({0, drawer.frames // 2, drawer.frames - 1})
    sample = Image.fromarray(np.concatenate([drawer.frame(t) for t in picks], axis=0))
    palette = sample.quantize(colors=255, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in drawer]
    with atomic_output(out, suffix=".gif") as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=int(round(1000 / fps)), loop=0, optimize=False, disposal=1)


__all__ = ["atomic_output", "find_ffmpeg", "write_gif", "write_mp4"]
