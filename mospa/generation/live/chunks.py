"""Where the audio of ``mospa live`` comes from, as ``(samples, arrival time)`` chunks.

:func:`file_chunks`: a file's samples played at its own pace (read in chunks, sleeping to the
wall clock; ``realtime=False``, ``mospa live --fast``, feeds it as fast as it can, for tests and
benchmarks). :func:`pcm_chunks`: raw s16le PCM from a stream (``--stdin``) as it arrives,
stereo (left first) or, for heard mode (``--stdin --mono``), mono, resampled to 30720 Hz as a
stream when ``--rate`` is another. Either one is what :meth:`LiveSession.run
<mospa.generation.live.session.LiveSession.run>` takes.
"""

from __future__ import annotations

import time
from typing import BinaryIO, Callable, Iterator

import numpy as np

from mospa.data.streaming import SAMPLE_RATE

#: Samples of a file fed per read when it is played at real time (1/60 s).
FILE_CHUNK = 512
#: Bytes read from stdin per read (at most; whatever is there is taken).
STDIN_READ = 8192


def file_chunks(ears: np.ndarray, *, realtime: bool = True, chunk: int = FILE_CHUNK,
                clock: Callable[[], float] = time.perf_counter,
                sleep: Callable[[float], None] = time.sleep) -> Iterator[tuple[np.ndarray, float | None]]:
    """(2, n) samples at 30720 Hz as ``(chunk, arrival)``: at the file's own pace (each chunk
    when the wall clock reaches its last sample) or, ``realtime=False``, at once (arrival None:
    when fed)."""
    ears = np.asarray(ears, np.float32)
    t0 = clock()
    for a in range(0, ears.shape[1], chunk):
        b = min(a + chunk, ears.shape[1])
        if realtime:
            wait = t0 + b / SAMPLE_RATE - clock()
            if wait > 0:
                sleep(wait)
            yield ears[:, a:b], clock()
        else:
            yield ears[:, a:b], None


def pcm_chunks(stream: BinaryIO, rate: int = SAMPLE_RATE, *, read: int = STDIN_READ,
               clock: Callable[[], float] = time.perf_counter, channels: int = 2) -> Iterator[tuple[np.ndarray, float]]:
    """Raw s16le interleaved PCM of ``channels`` channels (2: stereo, left first; 1: mono) from
    ``stream`` at ``rate`` Hz as ``(chunk (channels, n), arrival)`` at 30720 Hz, each chunk as soon
    as its bytes are there (resampled as a stream when ``rate`` is another)."""
    ch = int(channels)
    width = 2 * ch
    read1 = getattr(stream, "read1", None) or stream.read
    rs = None
    if int(rate) != SAMPLE_RATE:
        import soxr  # lazy: librosa's resampler (not a direct dependency), loaded only for --rate other than 30720

        rs = soxr.ResampleStream(int(rate), SAMPLE_RATE, ch, dtype="float32", quality="HQ")
    rest = b""
    while True:
        data = read1(read)
        t = clock()
        if not data:
            break
        data = rest + data
        n = len(data) // width * width
        rest = data[n:]
        if not n:
            continue
        x = np.frombuffer(data[:n], "<i2").reshape(-1, ch).astype(np.float32) / 32768.0
        if rs is not None:
            x = rs.resample_chunk(x)
        if len(x):
            yield np.ascontiguousarray(x.T), t
    if rs is not None:
        x = rs.resample_chunk(np.zeros((0, ch), np.float32), last=True)
        if len(x):
            yield np.ascontiguousarray(x.T), clock()
