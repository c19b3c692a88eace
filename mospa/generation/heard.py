"""Heard mode: the ears rendered from the generated head, hop by hop (issue 23).

Two conditioning inputs of a SAM clip carry its ground-truth reaction: the SSL track (the
source in the ground-truth body's frame) and the binaural audio (rendered from the
ground-truth moving head). World mode (:mod:`mospa.generation.world`) closes the first loop; heard mode
closes both. The sound is a MONO signal placed in the world (a static point or a path), and
for every hop the two ears are rendered from it at the GENERATED head, with the renderer
that made the training audio (:func:`mospa.synth.binaural.render_binaural`, or the KEMAR HRTF
of ``mospa[hrtf]``, with :func:`mospa.synth.binaural.to_local` of the head joint's world
position and global rotation, as :func:`mospa.synth.generate.render_sequence` does).

The head pose (:func:`head_pose`): FK of the motion vector's 6D rotations and root position
(``vector_to_sam``'s convention: the pose the output npz's ``poses``/``trans`` describe), joint
15 (``head``): its world position and its GLOBAL rotation (root @ spine1 @ spine2 @ spine3 @
neck @ head, local to world), exactly the ``head_pos``/``head_rot`` of
:func:`mospa.synth.choreography.generate_motion` (there: ``joints[:, 15]`` and
``fk_matrices(..., return_global=True)[1][:, 15]``).

One hop, new frames ``done .. e - 1`` (``e = done + h``), for every clip:

1. the RENDER POSE TRACK over the trailing buffer ``first = max(0, e - buffer_frames) ..``:
   a frame ``f < done`` gets its generated head pose, a frame ``f >= done`` the head pose of
   the last generated frame ``done - 1`` (the HELD pose; the future is not known yet). Before
   the first hop there is no generated frame: the held pose is the identity rotation at
   ``x = z = 0`` and the standing head height :data:`INITIAL_HEAD_HEIGHT` (1.61 m, where the
   synthetic generator's heads start: the canonical start of the motion a model emits). No
   preliminary pass is spent on it (the SSL side keeps ClosedLoop's own preliminary pass);
2. the ears of the buffer, samples ``first * 1024 .. e * 1024 + lookahead`` (the recipe's
   lookahead, :func:`mospa.data.streaming.feature_lookahead`, as ``mospa live``), rendered from the mono
   with that track (frame ``f`` of the track at ``(f - first) / 30`` s of the segment,
   linearly interpolated per sample by the renderer; silence past the clip's end);
3. the features of that buffer (``extract_features`` with the checkpoint's recipe); the new
   frames' rows go to the per-clip history (earlier frames keep the rows first computed);
4. one :class:`mospa.generation.world.ClosedLoop` step over the B clips at once with that history and
   the world source (its SSL is the world source seen from the generated root, world mode).

Recorded (:class:`HeardResult`): the ear samples of the new frames of every hop exactly as
they went into the features (``ears``: their concatenation is what the model heard; the
lookahead samples past a hop are heard again, re-rendered, by the next hop), and for every
frame the pose its ears were rendered from (``render_pos``/``render_rot``: the held pose of its
hop, the head of frame ``hop start - 1``, so at most one hop behind the frame's own head; the
initial pose for the first hop). :func:`rerender_ears` replays every hop's render from those
records and the output's own motion (for the frames before each hop), and so proves them.

The buffer: ``default_buffer_frames`` of the recipe (the hop plus 1.5 s; plus 10.5 s with the
tempogram), as ``mospa live``. Only a buffer's worth of audio is rendered and analysed per hop.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mospa.data.audio import check_samples, extract_features, read_audio_file, recipe_options
from mospa.data.streaming import default_buffer_frames, feature_lookahead
from mospa.generation.world import ClosedLoop, Hops, WorldSourceError
from mospa.synth.ears import (  # noqa: F401  (re-exported: mospa.generation.heard's own names)
    FPS,
    HEAD_JOINT,
    INITIAL_HEAD_HEIGHT,
    MIN_SAMPLES,
    MIN_SOURCE_DISTANCE,
    RENDERERS,
    SAMPLE_RATE,
    SAMPLES_PER_FRAME,
    EarsError,
    _segment,
    head_pose,
    hop_span,
    hop_track,
    initial_pose,
    render_hop,
    start_distance,
)
from mospa.synth.ears import renderer_fn as _renderer_fn
from mospa.utils.errors import SamplingError
from mospa.utils.progress import track


class HeardError(SamplingError):
    """A heard-mode input that cannot be used, phrased for the user."""


def renderer_fn(name: str):
    """:func:`mospa.synth.ears.renderer_fn`, its refusal as a :class:`HeardError` (one CLI line)."""
    try:
        return _renderer_fn(name)
    except EarsError as e:
        raise HeardError(str(e)) from None


def _sources(source_world, b: int, frames: int) -> np.ndarray:
    """(B, frames, 3) float64 world positions from (B, 3) or (B, N, 3) (last one held)."""
    sw = np.asarray(source_world, np.float64)
    if sw.ndim == 2:
        sw = sw[:, None]
    if sw.ndim != 3 or sw.shape[0] != b or sw.shape[-1] != 3 or sw.shape[1] == 0:
        raise HeardError(f"source_world: expected ({b}, 3) or ({b}, frames, 3), got {np.shape(source_world)}")
    if not np.isfinite(sw).all():
        raise HeardError("source_world holds non-finite values")
    if sw.shape[1] >= frames:
        return sw[:, :frames].copy()
    return np.concatenate([sw, np.repeat(sw[:, -1:], frames - sw.shape[1], axis=1)], axis=1)


# ---------------------------------------------------------------------- the loop
@dataclass
class HeardResult:
    """What :func:`generate_heard` made and what the model heard (B clips, T frames)."""

    motion: np.ndarray  # (B, T, 300) metres
    ssl_fed: np.ndarray  # (B, T, 3) the local SSL each frame was fed
    ears: np.ndarray  # (B, 2, T * 1024) float32: the new frames' ear samples of every hop, as fed
    render_pos: np.ndarray  # (B, T, 3) the head position frame t's ears were rendered from
    render_rot: np.ndarray  # (B, T, 3, 3) ... and the head rotation
    head_pos: np.ndarray  # (B, T, 3) the generated motion's own head
    head_rot: np.ndarray  # (B, T, 3, 3)
    source_world: np.ndarray  # (B, T, 3) the world source per frame
    features: np.ndarray  # (B, T, F) the features fed, as first computed
    hop_starts: list[int]  # the first frame of every hop
    buffer_frames: int
    lookahead: int
    renderer: str
    timings: list[dict] = field(default_factory=list)  # per hop: render_s, features_s, model_s


class HeardLoop:
    """The heard loop for B clips (see the module docstring); ``step()`` makes one hop,
    ``run()`` all of them and returns the :class:`HeardResult`."""

    def __init__(self, module, mono, source_world, genre, frames: int | None = None, *, hops=None,
                 steps: int | None = None, guidance: float | None = None, sampler: str | None = None,
                 generator: torch.Generator | None = None, renderer: str = "spherical",
                 buffer_frames: int | None = None) -> None:

        cfg = module.cfg
        if int(getattr(cfg.data, "fps", FPS)) != FPS:
            raise HeardError(f"heard mode runs at {FPS} fps (1024 samples a frame); this checkpoint has "
                             f"data.fps={cfg.data.fps}")
        self.render = renderer_fn(renderer)
        self.renderer = renderer
        mono = np.asarray(mono, np.float32)
        if mono.ndim == 1:
            mono = mono[None]
        if mono.ndim != 2 or mono.shape[1] == 0:
            raise HeardError(f"mono: expected (B, n) samples at {SAMPLE_RATE} Hz, got shape {mono.shape}")
        if not np.isfinite(mono).all():
            raise HeardError("mono: holds NaN or inf samples")
        self.mono = mono
        self.b = mono.shape[0]
        self.frames = int(frames if frames is not None else -(-mono.shape[1] // SAMPLES_PER_FRAME))
        self.parts = list(cfg.data.feature_parts)
        self.recipe = recipe_options(cfg.data)
        self.lookahead = feature_lookahead(self.parts)
        try:
            self.loop = ClosedLoop(module, torch.as_tensor(genre).long().reshape(-1), hops=hops or Hops.from_cfg(cfg),
                                   steps=steps, guidance=guidance, sampler=sampler, generator=generator)
        except WorldSourceError as e:
            raise HeardError(str(e)) from None
        if self.loop.b != self.b:
            raise HeardError(f"genre: {self.loop.b} values for {self.b} clips")
        self.hop = self.loop.hop
        self.buffer_frames = int(buffer_frames or default_buffer_frames(
            module.seq_len, self.parts, bool(self.recipe.get("causal")), FPS, hop=self.hop))
        if self.buffer_frames < max(self.hop, 2):
            raise HeardError(f"buffer_frames={self.buffer_frames}: must hold at least one hop ({self.hop} frames)")
        self.skeleton = getattr(module, "skeleton", None)
        t = self.frames
        pad = t + self.buffer_frames + math.ceil((self.lookahead + MIN_SAMPLES) / SAMPLES_PER_FRAME) + 2
        self.source = _sources(source_world, self.b, pad)
        self._source_t = torch.from_numpy(self.source[:, :t].copy())
        self.ears = np.zeros((self.b, 2, t * SAMPLES_PER_FRAME), np.float32)
        self.render_pos = np.zeros((self.b, t, 3))
        self.render_rot = np.zeros((self.b, t, 3, 3))
        self.head_pos = np.zeros((self.b, t, 3))
        self.head_rot = np.zeros((self.b, t, 3, 3))
        self.features: np.ndarray | None = None
        pos0, rot0 = initial_pose()
        self.held = (np.repeat(pos0[None], self.b, 0), np.repeat(rot0[None], self.b, 0))
        self.hop_starts: list[int] = []
        self.timings: list[dict] = []

    @property
    def done(self) -> int:
        return self.loop.done

    def step(self) -> int:
        """One hop; returns the frames it made (0 when the clip is complete)."""

        done = self.done
        if done >= self.frames:
            return 0
        n_new = min(self.hop, self.frames - done)
        end = done + n_new
        first, lo, hi = hop_span(done, end, self.buffer_frames, self.lookahead)
        a, z = (done - first) * SAMPLES_PER_FRAME, (end - first) * SAMPLES_PER_FRAME
        t_render = t_feat = 0.0
        new_feats = []
        for i in range(self.b):
            t0 = time.perf_counter()
            pos, rot = hop_track(self.head_pos[i], self.head_rot[i], self.held[0][i], self.held[1][i], first, done, hi)
            seg = render_hop(self.render, self.mono[i], self.source[i], pos, rot, first, lo, hi)
            t1 = time.perf_counter()
            feats = extract_features(seg[0], seg[1], SAMPLE_RATE, parts=self.parts, fps=FPS, **self.recipe)
            t_feat += time.perf_counter() - t1
            t_render += t1 - t0
            if len(feats) < end - first:  # pragma: no cover - the recipe's frame count is fixed
                raise RuntimeError(f"features of a {end - first}-frame buffer gave {len(feats)} frames")
            new_feats.append(feats[done - first:end - first])
            self.ears[i, :, done * SAMPLES_PER_FRAME:end * SAMPLES_PER_FRAME] = seg[:, a:z]
            self.render_pos[i, done:end] = self.held[0][i]
            self.render_rot[i, done:end] = self.held[1][i]
        new = np.stack(new_feats)
        if self.features is None:
            self.features = np.zeros((self.b, self.frames, new.shape[-1]), np.float32)
        self.features[:, done:end] = new
        t2 = time.perf_counter()
        motion, _ = self.loop.step(torch.from_numpy(self.features[:, :end]), self._source_t, frames=n_new)
        hp, hr = head_pose(motion.detach().double().cpu(), self.skeleton)
        self.head_pos[:, done:end], self.head_rot[:, done:end] = hp.numpy(), hr.numpy()
        self.held = (self.head_pos[:, end - 1].copy(), self.head_rot[:, end - 1].copy())
        self.hop_starts.append(done)
        self.timings.append({"start": done, "frames": n_new, "render_s": t_render, "features_s": t_feat,
                             "model_s": time.perf_counter() - t2})
        return n_new

    def run(self, progress: bool = False) -> HeardResult:
        starts = range(self.done, self.frames, self.hop)
        if progress:

            starts = track(starts, description=f"heard hops of {self.hop} frames")
        for _ in starts:
            self.step()
        return self.result()

    def result(self) -> HeardResult:
        t = self.done
        return HeardResult(
            motion=self.loop.motion.float().cpu().numpy(), ssl_fed=self.loop.fed.float().cpu().numpy(),
            ears=self.ears[:, :, :t * SAMPLES_PER_FRAME], render_pos=self.render_pos[:, :t],
            render_rot=self.render_rot[:, :t], head_pos=self.head_pos[:, :t], head_rot=self.head_rot[:, :t],
            source_world=self.source[:, :t].copy(),
            features=(self.features[:, :t] if self.features is not None else np.zeros((self.b, 0, 0), np.float32)),
            hop_starts=list(self.hop_starts), buffer_frames=self.buffer_frames, lookahead=self.lookahead,
            renderer=self.renderer, timings=list(self.timings))


def generate_heard(module, mono, source_world, genre, frames: int | None = None, *, hops=None,
                   steps: int | None = None, guidance: float | None = None, sampler: str | None = None,
                   generator: torch.Generator | None = None, renderer: str = "spherical",
                   buffer_frames: int | None = None, progress: bool = False) -> HeardResult:
    """Motion for B clips whose MONO sound (B, n) at 30720 Hz sits at ``source_world`` ((B, 3) or
    (B, N, 3), the output motion's coordinates), the ears rendered hop by hop from the generated
    head (module docstring); genre (B,). ``frames`` defaults to ceil(n / 1024)."""
    return HeardLoop(module, mono, source_world, genre, frames, hops=hops, steps=steps, guidance=guidance,
                     sampler=sampler, generator=generator, renderer=renderer,
                     buffer_frames=buffer_frames).run(progress=progress)


def rerender_ears(mono, source_world, render_pos, render_rot, hop_starts, *, motion=None, head_pos=None,
                  head_rot=None, skeleton=None, buffer_frames: int, lookahead: int,
                  renderer: str = "spherical") -> np.ndarray:
    """Replay every hop's render from the records: (B, 2, T * 1024) ears of the new frames.

    Hop k (frames ``hop_starts[k]`` .. the next start) is rendered with the track of
    :func:`hop_track`: its held pose is ``render_pos/render_rot[hop start]`` and the frames
    before the hop take their own head pose, from ``head_pos``/``head_rot`` or from ``motion``
    (B, T, 300) through :func:`head_pose`."""
    render = renderer_fn(renderer)
    mono = np.asarray(mono, np.float32)
    mono = mono[None] if mono.ndim == 1 else mono
    rp, rr = np.asarray(render_pos, np.float64), np.asarray(render_rot, np.float64)
    b, t = rp.shape[:2]
    if head_pos is None:
        head_pos, head_rot = head_pose(np.asarray(motion, np.float64), skeleton)
    pad = t + int(buffer_frames) + math.ceil((lookahead + MIN_SAMPLES) / SAMPLES_PER_FRAME) + 2
    src = _sources(source_world, b, pad)
    out = np.zeros((b, 2, t * SAMPLES_PER_FRAME), np.float32)
    bounds = list(hop_starts) + [t]
    for done, end in zip(bounds[:-1], bounds[1:]):
        first, lo, hi = hop_span(done, end, int(buffer_frames), int(lookahead))
        for i in range(b):
            pos, rot = hop_track(head_pos[i], head_rot[i], rp[i, done], rr[i, done], first, done, hi)
            seg = render_hop(render, mono[i], src[i], pos, rot, first, lo, hi)
            out[i, :, done * SAMPLES_PER_FRAME:end * SAMPLES_PER_FRAME] = \
                seg[:, (done - first) * SAMPLES_PER_FRAME:(end - first) * SAMPLES_PER_FRAME]
    return out


# ---------------------------------------------------------------------- inputs
def read_mono(path, flag: str = "--mono", notice=print) -> np.ndarray:
    """(n,) float32 at 30720 Hz from an audio file; a file of 2+ channels is mixed down (their
    mean) with a one-line notice; empty, truncated, unreadable or non-finite files are one
    :class:`HeardError` naming the flag and the file."""

    path = Path(path)
    if path.is_dir():
        raise HeardError(f"{flag} {path} is a folder; {flag} takes a mono audio file (.wav)")

    def fail(kind: str, detail) -> HeardError:
        if kind == "unreadable":  # libsndfile's own errors: their first line
            detail = str(detail).splitlines()[0] if str(detail) else type(detail).__name__
        return HeardError(f"{flag} {path}" + _READ_ERRORS[kind].format(detail))

    data, sr = read_audio_file(path, fail, chain=False)
    check_samples(data, fail)
    if data.shape[1] > 1:
        notice(f"mospa: {flag} {path} has {data.shape[1]} channels: mixed down to mono (their mean); heard "
               f"mode renders both ears itself (give the ears with --stereo for world mode)")
    y = data.mean(axis=1).astype(np.float32)
    if sr != SAMPLE_RATE:
        import librosa  # lazy: slow to import, and only a clip at another sample rate needs it

        y = librosa.resample(y, orig_sr=sr, target_sr=SAMPLE_RATE).astype(np.float32)
    return y


#: :func:`read_mono`'s messages, after "{flag} {path}" (kinds of :func:`mospa.data.audio.read_audio_file`).
_READ_ERRORS = {
    "missing": ": audio file not found",
    "truncated": " {}; give the whole file",
    "unreadable": ": cannot read audio ({}); give a mono .wav",
    "empty": ": audio file is empty (0 samples); give a clip with sound",
    "nonfinite": ": holds {} NaN or inf sample(s)",
}


def check_heard_source(points: np.ndarray, what: str) -> None:
    """Refuse a source whose first position sits inside the body at its start
    (closer than :data:`MIN_SOURCE_DISTANCE` to the segment x = z = 0, y in [0, 1.61 m])."""
    p = np.asarray(points, np.float64).reshape(-1, 3)[0]
    d = start_distance(p)
    if d < MIN_SOURCE_DISTANCE:
        raise HeardError(f"{what}: the source starts {d:.2f} m from the character's body (which starts "
                         f"standing at x = z = 0, head at {INITIAL_HEAD_HEIGHT} m); place it at least "
                         f"{MIN_SOURCE_DISTANCE} m away, e.g. 1.5,1.6,1")


__all__ = [
    "HeardError", "HeardLoop", "HeardResult", "INITIAL_HEAD_HEIGHT", "MIN_SOURCE_DISTANCE", "RENDERERS",
    "check_heard_source", "generate_heard", "head_pose", "initial_pose", "read_mono", "renderer_fn",
    "rerender_ears",
]
