"""The ears of a listener in the world: its head pose from a motion vector, and binaural
audio rendered from a mono source at that head, a trailing buffer at a time.

One home, in the data wing, for what heard mode (:mod:`mospa.generation.heard`, ``mospa live --mono``) and
the held-ear training windows (:mod:`mospa.data.held_ears`) both render: the same renderer that
made the synthetic set's ears (:mod:`mospa.synth.binaural`), fed the source seen from the head
joint's world pose per frame (30 fps control rate, 1024 samples a frame at 30720 Hz).
"""

from __future__ import annotations

import numpy as np
import torch

from mospa.body.rotations import sixd_to_matrix
from mospa.body.skeleton import Skeleton
from mospa.data.motion import ROOT_POS, rot6d_from_vector
from mospa.data.streaming import MIN_SAMPLES, SAMPLE_RATE, SAMPLES_PER_FRAME  # noqa: F401  (re-exported)
from mospa.synth import binaural

FPS = 30


class EarsError(ValueError):
    """A renderer that cannot be used, phrased for the user."""


HEAD_JOINT = 15  # SMPL-X "head"
#: Head height (metres) of the held pose before the first hop: the synthetic generator's
#: standing head-joint height (``mospa.synth.generate.HEAD_HEIGHT``).
INITIAL_HEAD_HEIGHT = 1.61
#: A heard source closer than this to the character's start (the vertical x = z = 0 from the
#: ground to the initial head) is refused: it would sit inside the body.
MIN_SOURCE_DISTANCE = 0.2
RENDERERS = ("spherical", "kemar")


# ---------------------------------------------------------------------- the head
def head_pose(motion, skeleton=None):
    """(..., T, 300) motion in metres -> (head world position (..., T, 3), head global rotation
    (..., T, 3, 3), local to world). Numpy in (float64 out), tensors in (tensors out)."""
    skeleton = skeleton or Skeleton.default()
    as_numpy = not torch.is_tensor(motion)
    v = torch.from_numpy(np.asarray(motion, np.float64)) if as_numpy else motion
    rot = sixd_to_matrix(rot6d_from_vector(v))
    trans = v[..., ROOT_POS] - skeleton.rest_like(v)[0]
    joints, glob = skeleton.fk_matrices(rot, trans, return_global=True)
    pos, g = joints[..., HEAD_JOINT, :], glob[..., HEAD_JOINT, :, :]
    if as_numpy:
        return pos.numpy(), g.numpy()
    return pos, g


def initial_pose() -> tuple[np.ndarray, np.ndarray]:
    """The held pose before the first hop: identity at (0, INITIAL_HEAD_HEIGHT, 0)."""
    return np.array([0.0, INITIAL_HEAD_HEIGHT, 0.0]), np.eye(3)


def start_distance(point) -> float:
    """Metres from ``point`` (3,) to the character's start: the segment x = z = 0, y in [0, head]."""
    p = np.asarray(point, np.float64)
    y = min(max(p[1], 0.0), INITIAL_HEAD_HEIGHT)
    return float(np.linalg.norm(p - np.array([0.0, y, 0.0])))


# ---------------------------------------------------------------------- rendering
def renderer_fn(name: str):
    """The binaural renderer called ``name`` (:data:`RENDERERS`), checked."""
    if name == "spherical":
        return binaural.render_binaural
    if name == "kemar":
        try:
            binaural._import_slab()
        except ImportError:
            raise EarsError("--renderer kemar needs the MIT KEMAR HRTF of the optional extra: "
                             "pip install 'mospa[hrtf]' (or use --renderer spherical)") from None
        return binaural.render_binaural_hrtf
    raise EarsError(f"--renderer {name}: choose one of {', '.join(RENDERERS)}")


def _segment(mono: np.ndarray, lo: int, hi: int) -> np.ndarray:
    out = np.zeros(hi - lo, np.float32)
    a, b = max(lo, 0), min(hi, len(mono))
    if b > a:
        out[a - lo:b - lo] = mono[a:b]
    return out


def hop_span(done: int, end: int, buffer_frames: int, lookahead: int) -> tuple[int, int, int]:
    """(first buffer frame, first sample, end sample) of the hop making frames done..end-1."""
    first = max(0, end - buffer_frames)
    lo = first * SAMPLES_PER_FRAME
    return first, lo, max(end * SAMPLES_PER_FRAME + lookahead, lo + MIN_SAMPLES)


def render_hop(render, mono: np.ndarray, source: np.ndarray, track_pos: np.ndarray, track_rot: np.ndarray,
               first: int, lo: int, hi: int) -> np.ndarray:
    """(2, hi - lo) ears of samples lo..hi-1 of ``mono`` from a per-frame head track whose row 0
    is clip frame ``first`` (``source`` (frames, 3) world positions from clip frame 0)."""
    m = len(track_pos)
    local = binaural.to_local(source[first:first + m], track_pos, track_rot)
    return np.asarray(render(_segment(mono, lo, hi), SAMPLE_RATE, local, fps=FPS), np.float32)


def hop_track(head_pos: np.ndarray, head_rot: np.ndarray, held_pos: np.ndarray, held_rot: np.ndarray,
              first: int, done: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
    """The render pose track of one hop: frames first..(last sample's frame + 1); a frame before
    ``done`` its own head pose (``head_pos[f]``), a later one the held pose."""
    last = -(-hi // SAMPLES_PER_FRAME)
    m = last - first + 1
    pos = np.repeat(np.asarray(held_pos, np.float64)[None], m, axis=0)
    rot = np.repeat(np.asarray(held_rot, np.float64)[None], m, axis=0)
    k = max(0, done - first)
    if k:
        pos[:k], rot[:k] = head_pos[first:done], head_rot[first:done]
    return pos, rot


