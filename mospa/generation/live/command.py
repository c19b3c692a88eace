"""The command ``mospa live``: its flags judged, the checkpoint loaded, the session run.

:func:`check_live_args` refuses every flag that can be judged before the checkpoint loads
(the audio given once: ``--stereo`` / ``--left --right``, ``--stdin`` raw PCM at ``--rate``, or
heard mode's ``--mono``; the source; the hop, buffer, threads, port, linger, device and output).
:func:`live_hops` is the checkpoint's closed loop with ``--hop`` (default :data:`LIVE_HOP`).
:func:`live_command` wires the parts: the audio source (:mod:`mospa.generation.live.chunks`), the
view (:mod:`mospa.generation.live.view`, unless ``--no-view``) and the session
(:mod:`mospa.generation.live.session`), then prints the summary, writes ``--out`` with its config
beside it and keeps the view up ``--linger`` seconds. Ctrl-C keeps what was generated (exit 130).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import torch

from mospa.config import config_beside, save_config
from mospa.data import audio as data_audio  # load_ears / load_stereo looked up on the module: tests replace them there
from mospa.data.streaming import FPS, SAMPLE_RATE, SAMPLES_PER_FRAME
from mospa.generation.heard import check_heard_source, read_mono, renderer_fn
from mospa.generation.live.chunks import file_chunks, pcm_chunks
from mospa.generation.live.session import LiveSession
from mospa.generation.live.view import LiveView, check_host, import_viser
from mospa.generation.sample import (
    check_device, check_positions_file, check_steps, genre_index, load_checkpoint, parse_source, resample_frames,
)
from mospa.generation.world import Hops, WorldSourceError
from mospa.utils.errors import SamplingError
from mospa.utils.io import output_problem


def check_live_args(args) -> None:
    """Every flag of ``mospa live`` that can be judged before loading the checkpoint."""
    if not args.ckpt:
        raise SamplingError("--ckpt is required")
    if not Path(args.ckpt).is_file():
        raise SamplingError(f"--ckpt {args.ckpt}: checkpoint file not found")
    mono = getattr(args, "mono", None)
    ears = [f for f, v in (("--stereo", args.stereo), ("--left", args.left), ("--right", args.right)) if v]
    if mono and ears:
        raise SamplingError(f"--mono gives the sound for heard mode (the ears are rendered from the generated "
                            f"head); leave out {' '.join(ears)} (or leave out --mono to feed the ears as given)")
    files = ears + (["--mono"] if mono and mono != MONO_STDIN else [])
    if args.stdin and files:
        raise SamplingError(f"give either --stdin (raw PCM) or audio files, not both ({' '.join(files)})")
    if mono == MONO_STDIN and not args.stdin:
        raise SamplingError("--mono without a file reads raw s16le MONO PCM from stdin: add --stdin, or give "
                            "--mono S.wav")
    if args.stereo and (args.left or args.right):
        raise SamplingError("give either --left L.wav --right R.wav or --stereo S.wav, not both")
    if not args.stdin:
        if mono:  # the file itself is read (and judged) by live_command, before the checkpoint loads
            if not Path(mono).is_file():
                raise SamplingError(f"--mono {mono}: audio file not found")
        elif not args.stereo and not (args.left and args.right):
            if args.left or args.right:
                raise SamplingError("--left and --right are both needed (one mono file per ear)")
            raise SamplingError("give the audio: --stereo S.wav, --left L.wav --right R.wav, or --stdin "
                                "(raw s16le stereo PCM at --rate Hz); or heard mode: --mono S.wav (--stdin --mono: "
                                "mono PCM)")
        for flag, wav in (("--stereo", args.stereo), ("--left", args.left), ("--right", args.right)):
            if wav and not Path(wav).is_file():
                raise SamplingError(f"{flag} {wav}: audio file not found")
        if args.rate is not None:
            raise SamplingError("--rate sets the sample rate of --stdin's raw PCM; an audio file carries its own")
    elif args.rate is not None and (not PCM_RATES[0] <= args.rate <= PCM_RATES[1] or args.rate != int(args.rate)):
        shown = int(args.rate) if args.rate == int(args.rate) else args.rate
        raise SamplingError(f"--rate {shown}: the PCM's sample rate must be a whole number {PCM_RATES[0]}..{PCM_RATES[1]} Hz "
                            f"(e.g. 16000, 44100, 48000; default {SAMPLE_RATE})")
    source_path = getattr(args, "source_path", None)
    if args.source_world and source_path:
        raise SamplingError("give either --source-world x,y,z or --source-path P.npy, not both")
    if not args.source_world and not source_path:
        raise SamplingError("give the source: --source-world x,y,z (metres, in the world: the output motion's "
                            "coordinates; drag it in the view to move it) or --source-path P.npy")
    if args.source_world:
        first = parse_source(args.source_world, "--source-world")
    else:
        first = check_positions_file(source_path, "--source-path")[0]
    renderer = getattr(args, "renderer", None)
    if mono:
        check_heard_source(first, "--source-world" if args.source_world else f"--source-path {source_path}")
        renderer_fn(renderer or "spherical")
    elif renderer is not None:
        raise SamplingError("--renderer sets how heard mode renders the ears; give --mono S.wav (or --stdin --mono)")
    genre_index(args.genre)
    if args.steps is not None and args.steps < 1:
        raise SamplingError(f"--steps must be a whole number >= 1, got {args.steps}; leave it out for the "
                            f"checkpoint's diffusion.sample_steps")
    if args.hop is not None and args.hop < 1:
        raise SamplingError(f"--hop must be a whole number of frames >= 1, got {args.hop}")
    if args.buffer is not None and not (math.isfinite(args.buffer) and args.buffer > 0):
        raise SamplingError(f"--buffer must be a number of seconds > 0, got {args.buffer}")
    if args.threads is not None and args.threads < 1:
        raise SamplingError(f"--threads must be a whole number >= 1, got {args.threads}")
    if not 0 <= args.port <= 65535:
        raise SamplingError(f"--port must be 0..65535 (0: any free port), got {args.port}")
    if args.linger is not None and not (math.isfinite(args.linger) and args.linger >= 0):
        raise SamplingError(f"--linger must be a number of seconds >= 0, got {args.linger}")
    check_device(args.device)
    if args.out:
        problem = output_problem(args.out)
        if problem:
            raise SamplingError(f"--out {args.out} {problem}")
    if not args.no_view:
        import_viser()
        check_host(args.host)


#: ``--mono`` given without a file (``--stdin --mono``: the raw PCM on stdin is mono).
MONO_STDIN = "-"

#: The sample rates ``--stdin --rate`` accepts (Hz): telephone 8 kHz to 384 kHz studio PCM.
PCM_RATES = (8000, 384000)


#: Frames per hop of ``mospa live`` unless ``--hop`` says otherwise (0.5 s): the view lags by up
#: to one hop plus its compute, and at 15 frames the demo-size model meets the 1-s latency goal
#: on 2 cores (benchmarks/live.py); ``mospa sample``'s clips keep the checkpoint's sample.hop.
LIVE_HOP = 15


def live_hops(module, hop: int | None):
    """The checkpoint's ``sample.*`` closed loop with ``--hop`` (default :data:`LIVE_HOP`),
    checked against its window."""
    base = Hops.from_cfg(module.cfg)
    hops = Hops(hop=hop if hop is not None else min(LIVE_HOP, module.seq_len), context=None,
                refresh=base.refresh)
    try:
        hops.resolved(module.seq_len)
    except WorldSourceError as e:
        raise SamplingError(str(e).replace("sample.hop", "--hop")) from None
    return hops


def live_command(args) -> int:
    check_live_args(args)
    mono = getattr(args, "mono", None)
    heard = bool(mono)
    ears = None
    if heard and mono != MONO_STDIN:  # read (and refused: empty, truncated, unreadable) before the model loads
        ears = read_mono(mono, "--mono")[None]
    if args.threads:
        torch.set_num_threads(int(args.threads))
    module = load_checkpoint(args.ckpt, device=args.device, smplx_model=getattr(args, "smplx_model", None))
    check_steps(args.steps, module)
    hops = live_hops(module, args.hop)
    if ears is None and not args.stdin:
        ears = data_audio.load_stereo(args.stereo) if args.stereo else data_audio.load_ears(args.left, args.right)
    elif args.stdin and (sys.stdin is None or sys.stdin.isatty()):
        kind, c = ("mono", 1) if heard else ("stereo", 2)
        raise SamplingError(f"--stdin reads raw s16le {kind} PCM from a pipe, e.g. "
                            f"arecord -f S16_LE -c {c} -r 30720 -t raw | mospa live --stdin ...")
    path = None
    if args.source_world:
        source = parse_source(args.source_world, "--source-world")
    else:  # a file's path is resampled to the clip (as mospa sample); --stdin's is per frame at 30 fps
        path = check_positions_file(args.source_path, "--source-path")
        if ears is not None:
            path = resample_frames(path, -(-ears.shape[1] // SAMPLES_PER_FRAME))
        source = path[0]
    view = None
    if not args.no_view:
        view = LiveView(source, host=args.host, port=args.port)
        print(f"mospa live: open {view.url} (drag the sphere to move the source)", flush=True)
    err = sys.stderr
    try:
        session = LiveSession(module, source, genre=genre_index(args.genre), hops=hops, steps=args.steps,
                              seed=args.seed, view=view,
                              buffer_frames=None if args.buffer is None else math.ceil(args.buffer * FPS),
                              log=lambda line: print(line, file=err, flush=True), mono=heard,
                              renderer=getattr(args, "renderer", None) or "spherical", source_path=path)
        session.warm_up()
        session.t0 = session.clock()
        if ears is not None:
            chunks = file_chunks(ears, realtime=not args.fast)
        else:
            chunks = pcm_chunks(sys.stdin.buffer, int(args.rate or SAMPLE_RATE), channels=1 if heard else 2)
        interrupted = False
        try:
            session.run(chunks, threaded=not args.fast or ears is None)
        except KeyboardInterrupt:
            interrupted = True
            print("mospa live: interrupted; keeping what was generated", file=err)
            if session.n and not session.finished:
                session.finish()
        s = session.summary()
        rendered = (f" (rendering the ears {1000 * s['render_s'] / max(1, s['hops']):.0f})"
                    if heard else "")
        print(f"mospa live: {s['frames']} frames ({s['frames'] / FPS:.1f} s) in {s['hops']} hops of {s['hop']}; "
              f"compute {1000 * s['compute_s'] / max(1, s['hops']):.0f} ms a hop{rendered} "
              f"(max {s['hop_compute_ms_max']:.0f}), "
              f"real-time factor {s['rtf']:.2f}, latency {s['latency_s_mean']:.2f} s (max {s['latency_s_max']:.2f})")
        if args.out and session.frames:
            session.write(args.out)
            save_config(module.cfg, config_beside(args.out))
            mode = f" (heard mode, {session.renderer} ears)" if heard else ""
            print(f"wrote {args.out}: {session.frames} frames at 30 fps{mode}")
        if view is not None and not interrupted:
            view.drain(timeout=view.queued / view.fps + 5)
            linger = 30.0 if args.linger is None else float(args.linger)
            if linger > 0:
                print(f"mospa live: the audio has ended; the view stays up {linger:.0f} s (--linger; Ctrl-C to quit)",
                      flush=True)
                try:
                    time.sleep(linger)
                except KeyboardInterrupt:
                    pass
    finally:
        if view is not None:
            view.close()
    return 130 if interrupted else 0

