"""``mospa live``: a character that reacts to binaural audio as it arrives.

Audio comes in at real time: a file played at its own pace or raw PCM from stdin as it arrives
(``--mono``: heard mode, one mono sound whose ears are rendered from the generated head). Every
time the audio of the next ``hop`` frames has arrived, one step of the closed SSL loop
(:class:`mospa.generation.world.ClosedLoop`) generates those frames, with the world source as it
is now, and the frames go to the browser view. The parts, one job each:

- :mod:`~mospa.generation.live.session` -- the loop: audio in, one hop at a time, frames out
  (:class:`LiveSession`, :class:`HopRecord`); the frame/sample arithmetic, the feature buffer,
  heard mode, the timing and the npz are explained there;
- :mod:`~mospa.generation.live.chunks` -- the audio sources: a file at its own pace
  (:func:`file_chunks`), raw PCM from stdin (:func:`pcm_chunks`, stereo or mono);
- :mod:`~mospa.generation.live.view` -- the browser view (viser's server and scene:
  :class:`LiveView`) and the ``--host`` check (:func:`check_host`);
- :mod:`~mospa.generation.live.command` -- the command: flags (:func:`check_live_args`),
  the hop (:func:`live_hops`), :func:`live_command`.

Every name is importable from here as before the split; viser is imported only when a view is
made.
"""

from mospa.data.streaming import (
    CAUSAL_REACH_S, CAUSAL_REACH_TEMPOGRAM_S, FPS, MIN_SAMPLES, SAMPLE_RATE, SAMPLES_PER_FRAME,
    default_buffer_frames, feature_lookahead,
)
from mospa.generation.live.chunks import FILE_CHUNK, STDIN_READ, file_chunks, pcm_chunks
from mospa.generation.live.command import LIVE_HOP, MONO_STDIN, PCM_RATES, check_live_args, live_command, live_hops
from mospa.generation.live.session import HopRecord, LiveSession
from mospa.generation.live.view import HOST_RESOLVE_S, VISER_MISSING, LiveView, check_host, import_viser
from mospa.utils.errors import SamplingError

__all__ = [
    "FPS", "HopRecord", "LiveSession", "LiveView", "SAMPLES_PER_FRAME", "SAMPLE_RATE", "check_host", "check_live_args",
    "MONO_STDIN", "default_buffer_frames", "feature_lookahead", "file_chunks", "live_command", "live_hops",
    "pcm_chunks",
    # the single module's other public names, importable from here as before
    "CAUSAL_REACH_S", "CAUSAL_REACH_TEMPOGRAM_S", "FILE_CHUNK", "HOST_RESOLVE_S", "LIVE_HOP", "MIN_SAMPLES",
    "PCM_RATES", "STDIN_READ", "SamplingError", "VISER_MISSING", "import_viser",
]
