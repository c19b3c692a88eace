"""Features of a stream, a trailing buffer at a time: how many samples past a frame its
features read (:func:`feature_lookahead`), how far back the causal recipe remembers, and the
buffer each hop's features are computed on (:func:`default_buffer_frames`). Shared by
``mospa live``, heard mode (:mod:`mospa.generation.heard`) and the held-ear training windows."""

from __future__ import annotations

import math
from typing import Iterable

SAMPLE_RATE = 30720
FPS = 30
SAMPLES_PER_FRAME = SAMPLE_RATE // FPS  # 1024
#: The shortest signal the recipe takes (one STFT frame).
MIN_SAMPLES = 2048


def feature_lookahead(parts: Iterable[str]) -> int:
    """Samples past a frame's end its features read: 768 with ``chroma_cqt`` (the causal
    recipe's CQT filters), otherwise none."""
    return 768 if "chroma_cqt" in list(parts) else 0


#: How far back the causal recipe's features remember, with a margin (a trailing buffer of a
#: hop plus this gives the whole clip's features to float32 rounding): the 1-s running maximum
#: of the dB references plus the HPSS median (0.26 s); with the tempogram its 8.9-s window of
#: onset values on top.
CAUSAL_REACH_S = 1.5
CAUSAL_REACH_TEMPOGRAM_S = 10.5


def default_buffer_frames(window: int, parts: Iterable[str] = (), causal: bool = False, fps: int = FPS,
                          hop: int | None = None) -> int:
    """The trailing buffer each hop's features are computed on: the hop plus as far back as the
    causal recipe remembers (:data:`CAUSAL_REACH_S`, 1.5 s; 10.5 s with the tempogram). With the
    causal recipe the live features are then the clip's own. The release's recipe (centred and
    clip-wide steps) is exact on no buffer; it gets the same 1.5 s: with it the demo-size model
    still turned after every onset of benchmarks/live.py's clip, and a 10-s buffer cost RTF 0.71
    at hops of 15 frames against 2.1 (``--buffer`` sets another)."""
    reach = CAUSAL_REACH_TEMPOGRAM_S if "tempogram" in list(parts) else CAUSAL_REACH_S
    return int(hop if hop is not None else window) + math.ceil(reach * fps)
