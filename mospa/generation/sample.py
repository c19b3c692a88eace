"""``mospa sample``: motion for any binaural clip from a trained checkpoint.

The checkpoint's own saved config rebuilds the model and the feature recipe. Window policy:

- a clip of at most one window (240 frames, 8 s at 30 fps) is padded with silence to 8 s
  before feature extraction, generated in one pass, and cut back to its own length;
- a longer clip is generated window by window with half-window overlap: every window after
  the first is inpainted, its first 120 frames pinned to the last 120 frames already made
  (EDGE's long-form scheme), so the motion continues instead of restarting; the new frames
  are appended. The SSL and audio conditions of each window are the clip's own frames.

The source, in one of two frames of reference:

- ``--source x,y,z`` / ``--source-file F.npy``: the local track as given (the paper's input),
  held for the whole clip however the body turns, i.e. a source that turns with the body;
- ``--source-world x,y,z`` / ``--source-path P.npy``: the source placed in the world (the output
  motion's coordinates, the space of ``trans``; a path is resampled to the clip). Generation
  runs hop by hop with the local track computed from the generated root pose (`mospa.generation.world`;
  ``--hop``, ``--context``, ``--refresh`` or the checkpoint's ``sample.*``). The npz's
  ``sound_source`` is the world source seen from the output's OWN body, R_root(t)^T (s(t) -
  p_root(t)) of its ``poses``/``trans`` (as SAM's npz), ``ssl_fed`` the local track each frame
  was fed (one hop behind), ``source_world`` the world source per frame and ``hop`` the hop.
  These are WORLD mode with --left/--right/--stereo: the ears are fed as given.
- ``--mono S.wav`` with ``--source-world`` / ``--source-path``: HEARD mode (:mod:`mospa.generation.heard`):
  the ears are rendered hop by hop from the mono at the generated head (``--renderer``). The
  npz adds ``ears`` (2, T * 1024) float32 at 30720 Hz (what the model heard), ``ear_pos`` /
  ``ear_rot`` (the head pose each frame's ears were rendered from), ``hop_starts``,
  ``buffer_frames``, ``lookahead``, ``renderer``. ``--input-dir`` takes heard clips too:
  ``{id}.wav`` with ``{id}_source.npy`` (a world point (3,) or path (N, 3); else --source-world).
  Refused before the checkpoint loads: an empty, truncated or unreadable mono, a source that
  starts within 0.2 m of the body's start (x = z = 0, ground to head); a stereo --mono is mixed
  down with a notice.

Outputs a SAM-style npz at 30 fps: ``poses`` (T, 55, 3), ``trans`` (T, 3), ``betas`` (300,),
``sound_source`` (T, 3), plus ``motion`` (T, 300), ``joints`` (T, 25, 3), ``fps``, ``genre``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from mospa.body.rotations import axis_angle_to_matrix
from mospa.body.skeleton import Skeleton
from mospa.config import config_beside, save_config
from mospa.config.schema import GENRES
from mospa.data import audio as data_audio  # load_ears / load_stereo looked up on the module: tests replace them there
from mospa.data.audio import SAMPLE_RATE, extract_features, recipe_options
from mospa.data.motion import vector_to_sam, world_to_local_ssl
from mospa.data.streaming import SAMPLES_PER_FRAME
from mospa.diffusion.samplers import Inpaint
from mospa.generation.heard import check_heard_source, generate_heard, read_mono, renderer_fn
from mospa.generation.world import Hops, WorldSourceError, generate_world
from mospa.runs import CheckpointError, checkpoint_origin, read_checkpoint
from mospa.training.registry import build_module
from mospa.utils.errors import SamplingError  # noqa: F401  (re-exported: its old home)
from mospa.utils.io import atomic_path, output_problem
from mospa.utils.progress import track


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu", smplx_model: str | None = None):
    """A trained module rebuilt from the checkpoint's own config, in eval mode.

    The file is read as data (:func:`mospa.runs.read_checkpoint`). A missing, empty, truncated or
    foreign file, or one whose config or weights this mospa cannot rebuild (another mospa
    version), is one :class:`SamplingError` naming the file. The checkpoint's config never
    points mospa at a file: its ``body.smplx_model`` is replaced by ``smplx_model`` (the user's
    own flag or config; None: the built-in skeleton), said in one line when they differ."""
    path = Path(path)
    try:
        ck = read_checkpoint(path)
    except CheckpointError as e:
        raise SamplingError(str(e)) from None
    hp = ck.get("hyper_parameters")
    if (not isinstance(hp, dict) or not isinstance(hp.get("cfg"), dict) or "audio_dim" not in hp
            or "state_dict" not in ck):
        raise SamplingError(
            f"{path} has no saved mospa config (hyper_parameters.cfg); it was not written by "
            f"'mospa train', so the model cannot be rebuilt"
        )
    body = hp["cfg"].get("body") if isinstance(hp["cfg"].get("body"), dict) else {}
    named = body.get("smplx_model")
    if named and named != smplx_model:
        print(f"{path} was trained with body.smplx_model={named}; mospa never opens a file a checkpoint names: "
              f"using {smplx_model or 'the built-in skeleton'} (give body.smplx_model / --smplx-model to choose)",
              flush=True)
    hp["cfg"]["body"] = {**body, "smplx_model": smplx_model}
    try:
        module = build_module(hp["cfg"], audio_dim=hp["audio_dim"])
    except Exception as e:  # a config this mospa no longer reads: unknown keys, other shapes, ...
        raise SamplingError(
            f"{path}: cannot rebuild its model ({str(e).splitlines()[0] if str(e) else type(e).__name__}); "
            f"it comes from {checkpoint_origin(ck)}"
        ) from None
    try:
        missing, unexpected = module.load_state_dict(ck["state_dict"], strict=False)
    except RuntimeError as e:  # a tensor of another shape
        missing, unexpected = [str(e).splitlines()[-1].strip()], []
    if missing or unexpected:
        raise SamplingError(
            f"{path}: weights do not fit the model its config describes "
            f"(missing {list(missing)[:5]}, unexpected {list(unexpected)[:5]}); it comes from "
            f"{checkpoint_origin(ck)}"
        )
    return module.to(device).eval()


def parse_source(text: str, flag: str = "--source") -> np.ndarray:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    frame = "in the world, the output motion's coordinates" if flag == "--source-world" else "in the character's local frame"
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise SamplingError(f"{flag} must be three finite numbers x,y,z (metres, {frame}), got {text!r}")
    return np.asarray(vals, np.float32)


SOURCE_FLAGS = ("--source", "--source-file", "--source-world", "--source-path")


def source_flags(args) -> list[str]:
    """The source flags given (each of :data:`SOURCE_FLAGS` that is set)."""
    return [f for f in SOURCE_FLAGS if getattr(args, f[2:].replace("-", "_"), None)]


NPY_MAGIC = b"\x93NUMPY"


def check_positions_file(path: str | Path, flag: str) -> np.ndarray:
    """The (N, 3) finite positions of a .npy file given to ``flag`` (an (3,) array is one row),
    or one :class:`SamplingError` naming the flag and the file and saying what is wrong. Never
    unpickles: a file that is no .npy array, or one of Python objects, is refused as such."""
    path = Path(path)
    if path.is_dir():
        raise SamplingError(f"{flag} {path} is a folder; {flag} takes an (N, 3) .npy array of positions x,y,z")
    if not path.is_file():
        raise SamplingError(f"{flag} {path} does not exist")
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(NPY_MAGIC))
    except OSError as e:
        raise SamplingError(f"{flag} {path}: cannot be read ({e.strerror or e})") from None
    if head != NPY_MAGIC:
        what = "it is empty" if not head else "it does not start with numpy's .npy header"
        raise SamplingError(f"{flag} {path}: not a .npy array file ({what}); {flag} takes an (N, 3) array "
                            f"saved with numpy.save")
    try:
        arr = np.load(path, allow_pickle=False)
    except ValueError as e:
        if "allow_pickle" in str(e):
            raise SamplingError(f"{flag} {path}: holds Python objects (dtype object), not numbers; "
                                f"{flag} takes an (N, 3) array of numbers x,y,z") from None
        raise SamplingError(f"{flag} {path}: not a readable .npy array ({e}); {flag} takes an (N, 3) array") from None
    except Exception as e:  # truncated data, a corrupt header
        raise SamplingError(f"{flag} {path}: not a readable .npy array ({type(e).__name__}: {e}); "
                            f"{flag} takes an (N, 3) array") from None
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise SamplingError(f"{flag} {path}: holds {arr.dtype} values, not real numbers; "
                            f"{flag} takes an (N, 3) array of positions x,y,z")
    if arr.shape == (3,):
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise SamplingError(f"{flag} {path}: expected an (N, 3) array of positions x,y,z (metres), "
                            f"got shape {tuple(arr.shape)}")
    if len(arr) == 0:
        raise SamplingError(f"{flag} {path}: holds no positions (shape {tuple(arr.shape)}); "
                            f"give at least one row x,y,z")
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise SamplingError(f"{flag} {path}: holds non-finite values (NaN or inf) in {len(bad)} of its "
                            f"{len(arr)} rows (the first: row {bad[0]}); every position must be finite")
    return arr


def load_path(path: str | Path, frames: int, flag: str) -> np.ndarray:
    """(frames, 3) positions from an (N, 3) .npy, resampled to the clip (checked as
    :func:`check_positions_file` does)."""
    return resample_frames(check_positions_file(path, flag), frames)


def is_world_source(args) -> bool:
    """Whether the flags place the source in the world (--source-world / --source-path)."""
    return bool(getattr(args, "source_world", None) or getattr(args, "source_path", None))


def load_world_source(args, frames: int) -> np.ndarray | None:
    """(frames, 3) world positions for --source-world / --source-path; None for a local source."""
    if getattr(args, "source_world", None):
        return np.repeat(parse_source(args.source_world, "--source-world")[None], frames, axis=0)
    if getattr(args, "source_path", None):
        return load_path(args.source_path, frames, "--source-path")
    return None


def resample_frames(x: np.ndarray, frames: int) -> np.ndarray:
    """Linear resampling of an (N, C) per-frame array to ``frames`` rows."""
    x = np.asarray(x, np.float32)
    if len(x) == frames:
        return x
    if len(x) == 1:
        return np.repeat(x, frames, axis=0)
    src = np.linspace(0.0, 1.0, len(x))
    dst = np.linspace(0.0, 1.0, frames)
    return np.stack([np.interp(dst, src, x[:, c]) for c in range(x.shape[1])], axis=1).astype(np.float32)


def load_source(source: str | None, source_file: str | None, frames: int) -> np.ndarray:
    if bool(source) == bool(source_file):
        raise SamplingError("give exactly one of --source x,y,z or --source-file ssl.npy")
    if source:
        return np.repeat(parse_source(source)[None], frames, axis=0)
    return load_path(source_file, frames, "--source-file")


def genre_index(genre: str | int) -> int:
    if isinstance(genre, int) or str(genre).isdigit():
        g = int(genre)
        if 0 <= g < len(GENRES):
            return g
    elif genre in GENRES:
        return GENRES.index(genre)
    raise SamplingError(f"unknown genre {genre!r}; choose one of {', '.join(GENRES)}")


def clip_features(ears: np.ndarray, parts: Sequence[str], window: int, fps: int = 30,
                  recipe: dict | None = None) -> tuple[np.ndarray, int]:
    """Features of a (2, n) clip at 30720 Hz, padded with silence to at least one window.
    ``recipe``: the feature recipe options (``recipe_options(cfg.data)``); None = defaults."""
    n = ears.shape[1]
    frames = int(np.ceil(n * fps / SAMPLE_RATE))
    need = int(np.ceil(window * SAMPLE_RATE / fps)) + 1
    if n < need:
        ears = np.pad(ears, ((0, 0), (0, need - n)))
    feats = extract_features(ears[0], ears[1], SAMPLE_RATE, parts=list(parts), fps=fps, **(recipe or {}))
    return feats, min(frames, len(feats))


@torch.no_grad()
def generate_long(module, audio: np.ndarray, ssl: np.ndarray, genre: int, frames: int, *, steps=None,
                  guidance=None, sampler=None, seed: int = 0) -> np.ndarray:
    """(frames, 300) motion for one clip of any length (see the module docstring)."""
    dev = module.device
    window = module.seq_len
    if frames > window and not getattr(module, "SUPPORTS_LONG", True):
        raise SamplingError(
            f"model.name={module.cfg.model.name} generates one {window}-frame window; clips longer than "
            f"{window} frames ({frames} asked) need a model that continues by inpainting (mospa, edge, popdg); "
            f"cut the audio to {window / module.cfg.data.fps:.0f} s for this one"
        )
    overlap = window // 2
    gen = torch.Generator(device=dev).manual_seed(int(seed))

    def cond(a0: int):
        a = np.zeros((window, audio.shape[1]), np.float32)
        s = np.repeat(ssl[-1:], window, axis=0).astype(np.float32)
        seg_a, seg_s = audio[a0:a0 + window], ssl[a0:a0 + window]
        a[: len(seg_a)], s[: len(seg_s)] = seg_a, seg_s
        if len(seg_a) < window:  # past the clip: silence features, as padding gave them
            a[len(seg_a):] = audio[-1]
        return {
            "audio": torch.from_numpy(a)[None].to(dev),
            "ssl": torch.from_numpy(s)[None].to(dev),
            "genre": torch.tensor([genre], device=dev),
        }

    out = module.generate(cond(0), generator=gen, steps=steps, guidance=guidance, sampler=sampler)[0]
    motion = out.cpu()
    start = window - overlap
    while motion.shape[0] < frames:
        known = torch.zeros(1, window, 300)
        known[0, :overlap] = motion[-overlap:]
        mask = torch.zeros(1, window, 1, dtype=torch.bool)
        mask[0, :overlap] = True
        cb = Inpaint(module.diffusion, mask.to(dev), module.to_model_space(known.to(dev)), generator=gen)
        seg = module.generate(cond(start), generator=gen, steps=steps, guidance=guidance, sampler=sampler,
                              step_callback=cb)[0].cpu()
        motion = torch.cat([motion, seg[overlap:]], dim=0)
        start += window - overlap
    return motion[:frames].numpy()


def generate_world_clip(module, audio: np.ndarray, source_world: np.ndarray, genre: int, frames: int, *, hops=None,
                        steps=None, guidance=None, sampler=None, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(motion (frames, 300), fed local track (frames, 3)) for one clip whose source is placed in
    the world (``mospa.generation.world.generate_world``)."""
    gen = torch.Generator(device=module.device).manual_seed(int(seed))
    try:
        motion, fed = generate_world(
            module, torch.from_numpy(np.asarray(audio[:frames], np.float32))[None],
            torch.from_numpy(np.asarray(source_world[:frames], np.float32))[None], torch.tensor([genre]), frames,
            hops=hops, steps=steps, guidance=guidance, sampler=sampler, generator=gen, progress=True)
    except WorldSourceError as e:
        raise SamplingError(str(e)) from None
    return motion[0].cpu().numpy(), fed[0].cpu().numpy()


def own_view(source_world: np.ndarray, poses: np.ndarray, trans: np.ndarray, skeleton) -> np.ndarray:
    """(T, 3) the world source seen from a SAM motion's own body, R_root(t)^T (s(t) - p_root(t)):
    R_root from ``poses[:, 0]`` (axis-angle), p_root = trans + the rest pelvis (float64)."""
    rot = axis_angle_to_matrix(torch.from_numpy(np.asarray(poses, np.float64)[:, 0]))
    pos = np.asarray(trans, np.float64) + skeleton.rest_joints.double().numpy()[0]
    sw = np.broadcast_to(np.asarray(source_world, np.float64), pos.shape)
    return world_to_local_ssl(torch.from_numpy(np.array(sw)), rot, torch.from_numpy(pos)).numpy()


def write_motion_npz(path: str | Path, motion: np.ndarray, ssl: np.ndarray, genre: int, skeleton=None,
                     extra: dict | None = None, source_world: np.ndarray | None = None) -> Path:
    """The SAM-style npz. With ``source_world`` (a world source, (T, 3) or (3,)), ``sound_source``
    is that source seen from the written motion's own body (:func:`own_view` of its ``poses`` and
    ``trans``, as SAM's npz) and ``ssl`` (what each frame was fed) goes to ``ssl_fed``; without
    it ``sound_source`` is ``ssl`` (a local source, fed as given)."""
    skeleton = skeleton or Skeleton.default()
    sam = vector_to_sam(motion.astype(np.float32), skeleton)
    extra = dict(extra or {})
    if source_world is not None:
        poses32, trans32 = np.asarray(sam["poses"], np.float32), np.asarray(sam["trans"], np.float32)
        extra["ssl_fed"] = np.asarray(ssl, np.float32)
        ssl = own_view(source_world, poses32, trans32, skeleton)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                poses=np.asarray(sam["poses"], np.float32),
                trans=np.asarray(sam["trans"], np.float32),
                betas=np.zeros(300, np.float32),
                sound_source=np.asarray(ssl, np.float32),
                motion=motion.astype(np.float32),
                joints=np.asarray(sam["joints"], np.float32),
                fps=np.int64(30),
                genre=np.int64(genre),
                **{k: np.asarray(v) for k, v in (extra or {}).items()},
            )
    return Path(path)


def check_device(device: str) -> None:
    """``--device``: cpu, or a CUDA device that this machine has."""
    if device == "cpu":
        return
    try:
        dev = torch.device(device)
    except RuntimeError:
        raise SamplingError(f"--device must be cpu, cuda or cuda:N, got {device!r}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise SamplingError(f"--device {device}: no CUDA device is available here; use --device cpu")


def check_sample_args(args) -> None:
    """Every flag of ``mospa sample`` that can be judged without the checkpoint or the audio
    (the step count's upper bound is the checkpoint's; see :func:`check_steps`)."""
    if not args.ckpt:
        raise SamplingError("--ckpt is required")
    if args.guidance is not None and not (math.isfinite(args.guidance) and args.guidance >= 0):
        raise SamplingError(f"--guidance must be a finite number >= 0 (1.0 = no guidance), got {args.guidance}")
    if args.steps is not None and args.steps < 1:
        raise SamplingError(
            f"--steps must be a whole number >= 1 (at most the checkpoint's diffusion.steps), got {args.steps}; "
            f"leave it out for the checkpoint's diffusion.sample_steps"
        )
    given = source_flags(args)
    if len(given) > 1:
        raise SamplingError(f"give one source, not {' and '.join(given)}: --source x,y,z or --source-file F.npy "
                            f"(local, held as given), or --source-world x,y,z or --source-path P.npy (world, closed loop)")
    if args.source:
        parse_source(args.source)
    if getattr(args, "source_world", None):
        parse_source(args.source_world, "--source-world")
    if getattr(args, "source_path", None):
        check_positions_file(args.source_path, "--source-path")
    world = is_world_source(args)
    mono = getattr(args, "mono", None)
    if mono and (args.left or args.right or args.stereo):
        raise SamplingError("--mono gives the sound for heard mode (the ears are rendered from the generated head); "
                            "leave out --left, --right and --stereo (those ears are fed as given: world mode)")
    if mono and args.input_dir:
        raise SamplingError("--input-dir takes its heard clips from the folder ({id}.wav with {id}_source.npy); "
                            "leave out --mono")
    if mono and not world:
        raise SamplingError("--mono (heard mode) places the sound in the world: give --source-world x,y,z or "
                            "--source-path P.npy, not a local --source / --source-file")
    renderer = getattr(args, "renderer", None)
    if renderer is not None:
        if not mono and not args.input_dir:
            raise SamplingError("--renderer sets how heard mode renders the ears; give --mono S.wav "
                                "(or an --input-dir of heard clips)")
        renderer_fn(renderer)
    looped = world or bool(mono) or bool(args.input_dir and Path(args.input_dir).is_dir()
                                         and heard_clips(Path(args.input_dir)))
    for flag in ("hop", "context"):
        v = getattr(args, flag, None)
        if v is not None and not looped:
            raise SamplingError(f"--{flag} sets the closed loop of --source-world / --source-path; give one of those")
    if getattr(args, "refresh", False) and not looped:
        raise SamplingError("--refresh sets the closed loop of --source-world / --source-path; give one of those")
    genre_index(args.genre)
    check_device(args.device)
    if args.input_dir:
        folder = Path(args.input_dir)
        if not folder.is_dir():
            raise SamplingError(f"--input-dir {folder} is not a folder")
        if args.left or args.right or args.stereo or args.source_file or getattr(args, "source_path", None):
            raise SamplingError("--input-dir takes its ears (and *_ssl.npy sources) from the folder; "
                                "leave out --left, --right, --stereo, --source-file and --source-path")
        lefts = sorted(folder.glob("*_l.wav"))
        if not lefts and not heard_clips(folder):
            raise SamplingError(f"{folder}: no *_l.wav / *_r.wav ear pairs and no heard clips ({{id}}.wav with "
                                f"{{id}}_source.npy) found")
        for left in lefts:
            clip = left.name[: -len("_l.wav")]
            if not left.with_name(f"{clip}_r.wav").is_file():
                raise SamplingError(f"{left}: its right ear {clip}_r.wav is missing in {folder}")
            if not (args.source or world) and not (folder / f"{clip}_ssl.npy").is_file():
                raise SamplingError(f"{folder}: clip {clip} has no {clip}_ssl.npy; give --source x,y,z "
                                    f"(or --source-world x,y,z) for all clips")
            if not (args.source or world):
                check_positions_file(folder / f"{clip}_ssl.npy", "--input-dir")
        problem = output_problem(args.out, folder=True)
    elif mono:
        problem = output_problem(args.out)
    else:
        if args.stereo and (args.left or args.right):
            raise SamplingError("give either --left L.wav --right R.wav or --stereo S.wav, not both")
        if not args.stereo and not (args.left and args.right):
            raise SamplingError("give --left L.wav --right R.wav, --stereo S.wav, or --input-dir DIR")
        for flag, wav in (("--stereo", args.stereo), ("--left", args.left), ("--right", args.right)):
            if wav and not Path(wav).is_file():
                raise SamplingError(f"{flag} {wav}: audio file not found")
        if not given:
            raise SamplingError("give a source: --source x,y,z or --source-file ssl.npy (local), or "
                                "--source-world x,y,z or --source-path path.npy (world, closed loop)")
        if args.source_file:
            check_positions_file(args.source_file, "--source-file")
        problem = output_problem(args.out)
    if problem:
        raise SamplingError(f"--out {args.out} {problem}")


def heard_clips(folder: Path) -> list[Path]:
    """The heard clips of an --input-dir: every ``{id}.wav`` that is not an ``*_l.wav`` /
    ``*_r.wav`` ear (its world source in ``{id}_source.npy``, or --source-world)."""
    return sorted(p for p in Path(folder).glob("*.wav") if not p.name.endswith(("_l.wav", "_r.wav")))


def heard_inputs(args) -> list[tuple[str, np.ndarray, np.ndarray, Path]]:
    """(clip, mono (n,), world source (frames, 3), out) of every heard clip, read and checked
    before the checkpoint loads: an empty, truncated or unreadable mono file, a source file that
    is no (N, 3) array, a source that starts inside the body (:func:`mospa.generation.heard.check_heard_source`)
    are refused naming the flag or file. A stereo --mono is mixed down with a notice."""
    def world(points_or_none, flag: str, mono: np.ndarray) -> np.ndarray:
        frames = -(-len(mono) // SAMPLES_PER_FRAME)
        if points_or_none is not None:
            path = resample_frames(points_or_none, frames)
        elif getattr(args, "source_world", None):
            path = np.repeat(parse_source(args.source_world, "--source-world")[None], frames, axis=0)
        else:
            path = load_path(args.source_path, frames, "--source-path")
            flag = f"--source-path {args.source_path}"
        check_heard_source(path, flag)
        return path

    jobs = []
    if getattr(args, "mono", None):
        mono = read_mono(args.mono, "--mono")
        flag = "--source-world" if getattr(args, "source_world", None) else "--source-path"
        jobs.append(("clip", mono, world(None, flag, mono), Path(args.out)))
    elif args.input_dir:
        folder = Path(args.input_dir)
        for wav in heard_clips(folder):
            clip = wav.stem
            src = folder / f"{clip}_source.npy"
            if not src.is_file() and not getattr(args, "source_world", None):
                raise SamplingError(f"{folder}: heard clip {wav.name} has no {clip}_source.npy (a world point (3,) or "
                                    f"path (N, 3)); add one or give --source-world x,y,z for all clips")
            points = check_positions_file(src, "--input-dir") if src.is_file() else None
            mono = read_mono(wav, "--input-dir")
            jobs.append((clip, mono, world(points, f"--input-dir {src if src.is_file() else ''}".strip(), mono),
                         Path(args.out) / f"{clip}.npz"))
    return jobs


def check_steps(steps: int | None, module) -> None:
    """``--steps`` within 1 .. the diffusion steps the checkpoint was trained with."""
    total = int(module.cfg.diffusion.steps)
    if steps is not None and not 1 <= steps <= total:
        raise SamplingError(
            f"--steps {steps}: this checkpoint was trained with diffusion.steps={total}; choose 1..{total} "
            f"(or leave it out for its diffusion.sample_steps={module.cfg.diffusion.sample_steps})"
        )


def sample_command(args) -> int:
    check_sample_args(args)
    heard = heard_inputs(args)  # read and checked before the checkpoint loads
    module = load_checkpoint(args.ckpt, device=args.device, smplx_model=getattr(args, "smplx_model", None))
    check_steps(args.steps, module)
    cfg = module.cfg
    g = genre_index(args.genre)
    world = is_world_source(args)
    hops = None
    if world or heard:
        base = Hops.from_cfg(cfg)
        hops = Hops(hop=args.hop if args.hop is not None else base.hop,
                    context=args.context if args.context is not None else base.context,
                    refresh=bool(args.refresh or base.refresh))
        try:
            hops.resolved(module.seq_len)
        except WorldSourceError as e:
            raise SamplingError(str(e).replace("sample.hop", "--hop").replace("sample.context", "--context")) from None
    jobs: list[tuple[str, np.ndarray, Path, str | None]] = []
    if getattr(args, "mono", None):
        pass
    elif args.input_dir:
        folder = Path(args.input_dir)
        out_dir = Path(args.out)
        for left in sorted(folder.glob("*_l.wav")):
            clip = left.name[: -len("_l.wav")]
            right = left.with_name(f"{clip}_r.wav")
            ssl_file = folder / f"{clip}_ssl.npy"
            jobs.append((clip, data_audio.load_ears(left, right), out_dir / f"{clip}.npz",
                         str(ssl_file) if ssl_file.is_file() and not (args.source or world) else None))
    else:
        ears = data_audio.load_stereo(args.stereo) if args.stereo else data_audio.load_ears(args.left, args.right)
        jobs.append(("clip", ears, Path(args.out), args.source_file))

    for clip, ears, out, ssl_file in track(jobs, description="sampling clips"):
        feats, frames = clip_features(ears, list(cfg.data.feature_parts), module.seq_len,
                                      recipe=recipe_options(cfg.data))
        if world:
            source_world = load_world_source(args, frames)
            motion, ssl = generate_world_clip(module, feats, source_world, g, frames, hops=hops, steps=args.steps,
                                              guidance=args.guidance, sampler=args.sampler, seed=args.seed)
            write_motion_npz(out, motion, ssl, g, module.skeleton, source_world=source_world,
                             extra={"source_world": source_world, "hop": np.int64(hops.resolved(module.seq_len)[0])})
        else:
            ssl = load_source(args.source if not ssl_file else None, ssl_file, len(feats))
            motion = generate_long(module, feats, ssl, g, frames, steps=args.steps, guidance=args.guidance,
                                   sampler=args.sampler, seed=args.seed)
            write_motion_npz(out, motion, ssl[:frames], g, module.skeleton)
        save_config(cfg, config_beside(out) if not args.input_dir else Path(args.out) / "config.yaml")
        print(f"wrote {out}: {frames} frames at 30 fps")
    for clip, mono, source_world, out in (track(heard, description="heard clips") if heard else []):
        res = sample_heard_clip(module, mono, source_world, g, hops=hops, steps=args.steps, guidance=args.guidance,
                                sampler=args.sampler, seed=args.seed, renderer=getattr(args, "renderer", None) or "spherical")
        write_heard_npz(out, res, g, module.skeleton)
        save_config(cfg, config_beside(out) if not args.input_dir else Path(args.out) / "config.yaml")
        print(f"wrote {out}: {res.motion.shape[1]} frames at 30 fps (heard mode, {res.renderer} ears)")
    return 0


def sample_heard_clip(module, mono: np.ndarray, source_world: np.ndarray, genre: int, *, hops=None, steps=None,
                      guidance=None, sampler=None, seed: int = 0, renderer: str = "spherical"):
    """:func:`mospa.generation.heard.generate_heard` for one clip (its own seeded generator)."""
    gen = torch.Generator(device=module.device).manual_seed(int(seed))
    return generate_heard(module, mono[None], source_world[None], torch.tensor([genre]), hops=hops, steps=steps,
                          guidance=guidance, sampler=sampler, generator=gen, renderer=renderer, progress=True)


def write_heard_npz(out: str | Path, res, genre: int, skeleton=None) -> Path:
    """A heard clip's npz (clip 0 of ``res``): the SAM keys (``sound_source``: the source seen from
    its own body), ``ssl_fed``, ``source_world``, ``hop``, and what was heard: ``ears`` (2, T * 1024)
    float32 at 30720 Hz, ``ear_pos`` (T, 3) / ``ear_rot`` (T, 3, 3) the head pose each frame's ears
    were rendered from, ``hop_starts``, ``buffer_frames``, ``lookahead``, ``renderer``."""
    hop = res.hop_starts[1] - res.hop_starts[0] if len(res.hop_starts) > 1 else res.motion.shape[1]
    return write_motion_npz(out, res.motion[0], res.ssl_fed[0], genre, skeleton, source_world=res.source_world[0],
                            extra={"source_world": res.source_world[0].astype(np.float32), "hop": np.int64(hop),
                                   "ears": res.ears[0].astype(np.float32),
                                   "ear_pos": res.render_pos[0].astype(np.float32),
                                   "ear_rot": res.render_rot[0].astype(np.float32),
                                   "hop_starts": np.asarray(res.hop_starts, np.int64),
                                   "buffer_frames": np.int64(res.buffer_frames), "lookahead": np.int64(res.lookahead),
                                   "renderer": np.str_(res.renderer)})
