"""The ``mospa`` command line: ``mospa <command> [flags] [key=value ...]``.

Every command takes OmegaConf dotlist overrides (``data.root=/data/SAM``) and group choices
(``data=sam``, ``experiment=demo``) after its flags. Imports are done inside each command so
``mospa --help`` stays instant.
"""

from __future__ import annotations

import argparse
import re
import sys
from typing import Callable, Sequence

COMMANDS: dict[str, Callable[[argparse.Namespace], int | None]] = {}


class CLIError(Exception):
    """An error to print without a traceback (the message says what to fix)."""


def _at_least(flag: str, value: int | float | None, low: int | float, what: str = "a whole number") -> None:
    """Refuse ``--flag value`` below ``low`` (None: the flag was left out)."""
    if value is not None and not value >= low:  # (also refuses NaN)
        raise CLIError(f"{flag} must be {what} >= {low}, got {value}")


def _out(flag: str, path: str | None, folder: bool = False) -> None:
    """Refuse an output path that is a folder (a file where ``folder``), or cannot be written."""
    from mospa.utils.io import output_problem  # lazy: each command's imports wait for it, so mospa --help stays instant

    problem = output_problem(path, folder=folder) if path else None
    if problem:
        raise CLIError(f"{flag} {path} {problem}")


def _config(args: argparse.Namespace, extra: Sequence[str] = ()):
    from mospa.config import compose  # lazy: each command's imports wait for it, so mospa --help stays instant

    return compose(list(extra) + list(args.overrides))


def _check_config(args: argparse.Namespace) -> None:
    """Refuse config values out of range (mospa.config.validate) before the command does any work."""
    from mospa.config.validate import check_config  # lazy: each command's imports wait for it, so mospa --help stays instant

    check_config(_config(args))


# ---------------------------------------------------------------- config
def cmd_config_show(args):
    from mospa.config import to_yaml  # lazy: each command's imports wait for it, so mospa --help stays instant

    print(to_yaml(_config(args)), end="")


def cmd_config_groups(args):
    from mospa.config import groups  # lazy: each command's imports wait for it, so mospa --help stays instant

    for g, names in groups().items():
        print(f"{g}: {', '.join(names)}")


# ---------------------------------------------------------------- data
def cmd_data_features(args):
    from mospa.config import config_beside, save_config  # lazy: each command's imports wait for it, so mospa --help stays instant
    from mospa.data.audio import features_command, recipe_options  # lazy: each command's imports wait for it, so mospa --help stays instant

    _out("--out", args.out)
    cfg = _config(args)
    if bool(args.stereo) == bool(args.left or args.right):
        raise CLIError("give either --left L.wav --right R.wav, or --stereo S.wav")
    if not args.stereo and not (args.left and args.right):
        raise CLIError("--left and --right are both needed (one mono file per ear)")
    parts = args.parts.split(",") if args.parts else list(cfg.data.feature_parts)
    feats = features_command(left=args.left, right=args.right, stereo=args.stereo, out=args.out, parts=parts,
                             **recipe_options(cfg.data))
    save_config(cfg, config_beside(args.out))
    print(f"wrote {args.out}: {feats.shape[0]} frames x {feats.shape[1]} dims")


def cmd_data_check(args):
    from mospa.data.layout import check_command  # lazy: each command's imports wait for it, so mospa --help stays instant

    cfg = _config(args, [f"data.root={args.root}"])
    return check_command(cfg)


def cmd_data_synth(args):
    from mospa.synth.generate import synth_command  # lazy: each command's imports wait for it, so mospa --help stays instant

    _at_least("--sequences", args.sequences, 1)
    _at_least("--workers", args.workers, 1)
    _out("--out", args.out, folder=True)
    overrides = [f"data.synth.dir={args.out}"]
    if args.sequences is not None:
        overrides.append(f"data.synth.sequences={args.sequences}")
    if args.seed is not None:
        overrides.append(f"data.synth.seed={args.seed}")
    if args.workers is not None:
        overrides.append(f"data.synth.workers={args.workers}")
    if args.renderer is not None:
        overrides.append(f"data.synth.renderer={args.renderer}")
    return synth_command(_config(args, overrides))


def cmd_train(args):
    from mospa.training.run import train  # lazy: each command's imports wait for it, so mospa --help stays instant

    run_dir = train(_config(args))
    print(f"run folder: {run_dir}")


def cmd_train_evaluator(args):
    from mospa.evaluation.evaluator.train import train_evaluator  # lazy: each command's imports wait for it, so mospa --help stays instant

    train_evaluator(_config(args))  # prints the evaluator's path


def cmd_sample(args):
    from mospa.generation.sample import sample_command  # lazy: each command's imports wait for it, so mospa --help stays instant

    return sample_command(args)


def cmd_live(args):
    from mospa.generation.live import live_command  # lazy: each command's imports wait for it, so mospa --help stays instant

    if args.overrides:
        raise CLIError(f"mospa live takes no config overrides (got {' '.join(args.overrides)}); "
                       f"the checkpoint's own config is used")
    return live_command(args)


def cmd_eval(args):
    from mospa.evaluation.protocol import eval_command  # lazy: each command's imports wait for it, so mospa --help stays instant

    _at_least("--repeats", args.repeats, 1)
    _out("--out", args.out, folder=True)
    _check_config(args)
    return eval_command(args.ckpt, args.evaluator, args.repeats, args.out, list(args.overrides))


def cmd_run(args):
    from mospa.evaluation.protocol import run_command  # lazy: each command's imports wait for it, so mospa --help stays instant

    _check_config(args)
    return run_command(list(args.overrides))


def cmd_sweep_run(args):
    from mospa.sweeps import sweep_run_command  # lazy: each command's imports wait for it, so mospa --help stays instant

    _at_least("--workers", args.workers, 1)
    _at_least("--retries", args.retries, 0)
    if args.replicates is not None:
        _at_least("--replicates", args.replicates, 1)
    return sweep_run_command(
        args.file, workers=args.workers, gpus=args.gpus, shard=args.shard, dry_run=args.dry_run,
        out=args.out, retries=args.retries, seed=args.seed, overrides=args.overrides, replicates=args.replicates,
    )


def cmd_sweep_report(args):
    from mospa.sweeps import sweep_report_command  # lazy: each command's imports wait for it, so mospa --help stays instant

    return sweep_report_command(args.dir, reference=args.reference)


def _media_command(name: str, args):
    """render / export: no config overrides; a MediaError becomes the CLI's error line."""
    import importlib  # lazy: each command's imports wait for it, so mospa --help stays instant

    from mospa.media import MediaError  # lazy: each command's imports wait for it, so mospa --help stays instant

    if args.overrides:
        raise CLIError(f"mospa {name} takes no config overrides (got {' '.join(args.overrides)})")
    run = getattr(importlib.import_module(f"mospa.media.{name}"), f"{name}_command")
    try:
        return run(args)
    except MediaError as e:
        raise CLIError(str(e)) from None


def cmd_render(args):
    return _media_command("render", args)


def cmd_export(args):
    return _media_command("export", args)


def cmd_ckpt_upgrade(args):
    from mospa.runs import upgrade_checkpoint  # lazy: each command's imports wait for it, so mospa --help stays instant

    out = upgrade_checkpoint(args.old, args.new)
    print(f"{args.old} -> {out}: plain data now (loads with weights_only=True)")
    return 0


def cmd_demo(args):
    from mospa.demo import demo_command  # lazy: each command's imports wait for it, so mospa --help stays instant

    _out("--out", args.out, folder=True)
    return demo_command(args.out, overrides=list(args.overrides))


def cmd_report(args):
    from mospa.media.report import ReportError, report_command  # lazy: each command's imports wait for it, so mospa --help stays instant

    if args.overrides:
        raise CLIError(f"mospa report takes no config overrides (got {' '.join(args.overrides)})")
    _at_least("--max-media", args.max_media, 0)
    _out("--out", args.out)
    try:
        return report_command(args.dir, args.out, media=args.media or (), evals=args.eval or (),
                              title=args.title, max_media=args.max_media)
    except ReportError as e:
        raise CLIError(str(e)) from None


# ---------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mospa",
        description="Spatial-audio-driven human motion generation (after MOSPA, NeurIPS 2025).",
        epilog="Every command takes key=value config overrides after its flags, e.g. data.root=/data/SAM.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    def add(parent, name, fn, help_):
        sp = parent.add_parser(name, help=help_, description=help_)
        sp.set_defaults(func=fn)
        return sp

    cfg = sub.add_parser("config", help="show the resolved configuration").add_subparsers(dest="sub", metavar="SUB")
    add(cfg, "show", cmd_config_show, "print the resolved config for the given overrides")
    add(cfg, "groups", cmd_config_groups, "list config groups and their files")

    data = sub.add_parser("data", help="datasets: check, features, synthetic data").add_subparsers(dest="sub", metavar="SUB")
    sp = add(data, "features", cmd_data_features, "extract the binaural audio features of one clip to a .npy (frames, dims)")
    sp.add_argument("--left", help="left-ear mono wav")
    sp.add_argument("--right", help="right-ear mono wav")
    sp.add_argument("--stereo", help="one stereo wav (channel 0 = left ear)")
    sp.add_argument("--parts", help="comma-separated feature parts (default: data.feature_parts)")
    sp.add_argument("--out", required=True, help="output .npy")
    sp = add(data, "check", cmd_data_check, "validate a folder in the SAM layout and print a summary")
    sp.add_argument("root", help="dataset folder (audio/, motion/, splits/ ...)")
    sp = add(data, "synth", cmd_data_synth, "generate the built-in synthetic SAM-like dataset")
    sp.add_argument("--out", required=True, help="output folder")
    sp.add_argument("--sequences", type=int, help="number of sequences (default data.synth.sequences)")
    sp.add_argument("--seed", type=int, help="random seed (default data.synth.seed)")
    sp.add_argument("--workers", type=int, help="parallel worker processes")
    sp.add_argument("--renderer", choices=("spherical", "kemar"),
                    help="the ears' renderer (default data.synth.renderer; kemar needs pip install 'mospa[hrtf]')")

    add(sub, "train", cmd_train, "train a model (e.g. mospa train experiment=demo run.dir=runs/demo)")
    add(sub, "train-evaluator", cmd_train_evaluator,
        "train the audio/motion evaluator for R-precision, FID and Diversity (e.g. mospa train-evaluator "
        "evaluator=demo run.dir=runs/evaluator); writes <run.dir>/evaluator.ckpt")

    sp = add(sub, "sample", cmd_sample, "generate motion for binaural audio from a trained checkpoint")
    sp.add_argument("--ckpt", required=True, help="checkpoint written by mospa train")
    sp.add_argument("--left", help="left-ear mono wav (fed as given; with --source-world: world mode, only the "
                    "SSL loop is closed)")
    sp.add_argument("--right", help="right-ear mono wav (as --left)")
    sp.add_argument("--stereo", help="one stereo wav (channel 0 = left ear), fed as given; with --source-world: "
                    "world mode (only the SSL loop is closed)")
    sp.add_argument("--mono", help="heard mode: one MONO wav placed at --source-world / --source-path; each hop "
                    "renders both ears from the generated head (mospa.generation.heard; a stereo file is mixed down)")
    sp.add_argument("--renderer", choices=["spherical", "kemar"],
                    help="heard mode's ear renderer: spherical (built-in, the training audio's; default) or kemar "
                    "(MIT KEMAR HRTF, pip install 'mospa[hrtf]')")
    sp.add_argument("--input-dir", help="folder of {clip}_l.wav/{clip}_r.wav pairs (optional {clip}_ssl.npy) "
                    "and/or heard clips {clip}.wav (mono) with {clip}_source.npy (a world point (3,) or path (N, 3))")
    sp.add_argument("--source", help="static source position x,y,z (metres, character's local frame)")
    sp.add_argument("--source-file", help="per-frame source positions (N, 3) .npy, resampled to the clip")
    sp.add_argument("--source-world", help="static source x,y,z in the world (metres, the output motion's "
                    "coordinates, as trans): the SSL loop is closed hop by hop (mospa.generation.world); with --stereo / "
                    "--left --right: world mode, with --mono: heard mode (the ears closed too)")
    sp.add_argument("--source-path", help="a moving source: per-frame world positions (N, 3) .npy, resampled "
                    "to the clip; closed-loop like --source-world")
    sp.add_argument("--hop", type=int, help="closed loop: new frames per pass (default the checkpoint's sample.hop)")
    sp.add_argument("--context", type=int, help="closed loop: frames kept pinned before each hop (default window - hop)")
    sp.add_argument("--refresh", action="store_true",
                    help="closed loop: refresh the new frames' SSL from the x0 estimate after every step")
    sp.add_argument("--genre", default="neutral", help="dull | neutral | sensitive")
    sp.add_argument("--steps", type=int, help="sampling steps (default: the checkpoint's diffusion.sample_steps)")
    sp.add_argument("--guidance", type=float, help="classifier-free guidance scale (1.0 = off)")
    sp.add_argument("--sampler", choices=["ddpm", "ddim"], help="sampler (default: the checkpoint's)")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--device", default="cpu")
    sp.add_argument("--smplx-model", help="SMPL-X model file for the body (default: the built-in skeleton; "
                    "never the file a checkpoint names)")
    sp.add_argument("--out", required=True, help="output .npz (a folder with --input-dir)")

    sp = add(sub, "live", cmd_live, "a character that reacts live to binaural audio, or to a mono sound heard "
             "through its moving head (--mono; a file at its own pace, or "
             "raw PCM on stdin), shown in the browser with a draggable sound source")
    sp.add_argument("--ckpt", required=True, help="checkpoint written by mospa train")
    sp.add_argument("--stereo", help="one stereo wav (channel 0 = left ear), played at its own pace")
    sp.add_argument("--left", help="left-ear mono wav")
    sp.add_argument("--right", help="right-ear mono wav")
    sp.add_argument("--mono", nargs="?", const="-", metavar="S.wav",
                    help="heard mode: one MONO wav (a stereo one is mixed down) placed at --source-world / "
                    "--source-path / the dragged sphere; each hop renders both ears from the generated head "
                    "(mospa.generation.heard). With --stdin and no file: the raw PCM is mono")
    sp.add_argument("--renderer", choices=["spherical", "kemar"],
                    help="heard mode's ear renderer: spherical (built-in, the training audio's; default) or kemar "
                    "(MIT KEMAR HRTF, pip install 'mospa[hrtf]')")
    sp.add_argument("--stdin", action="store_true",
                    help="read raw s16le interleaved stereo PCM (left, right) at --rate Hz from stdin as it arrives "
                    "(mono with --mono)")
    sp.add_argument("--rate", type=float, help="--stdin: the PCM's sample rate in Hz (default 30720; others are resampled)")
    sp.add_argument("--source-world", help="the sound source x,y,z in the world (metres, the output motion's "
                    "coordinates, as trans); drag it in the view to move it")
    sp.add_argument("--source-path", help="a moving source: per-frame world positions (N, 3) .npy (resampled to "
                    "a file's length; with --stdin one row a frame at 30 fps, the last held); a drag ends it")
    sp.add_argument("--genre", default="neutral", help="dull | neutral | sensitive")
    sp.add_argument("--hop", type=int, help="new frames per closed-loop pass (default 15, half a second)")
    sp.add_argument("--steps", type=int, help="sampling steps (default: the checkpoint's diffusion.sample_steps)")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--buffer", type=float,
                    help="seconds of trailing audio the features of each hop are computed on (default the hop + "
                         "1.5 s, + 10.5 s with the tempogram: what the causal recipe remembers)")
    sp.add_argument("--device", default="cpu")
    sp.add_argument("--smplx-model", help="SMPL-X model file for the body (default: the built-in skeleton; "
                    "never the file a checkpoint names)")
    sp.add_argument("--threads", type=int,
                    help="torch threads for sampling (default torch's; 1 is much faster on a busy machine)")
    sp.add_argument("--host", default="127.0.0.1", help="address the view is served on (0.0.0.0: every interface)")
    sp.add_argument("--port", type=int, default=8080,
                    help="port of the view (if taken, the next free one; the URL is printed)")
    sp.add_argument("--no-view", action="store_true", help="no browser view (motion to --out only)")
    sp.add_argument("--fast", action="store_true",
                    help="feed a file as fast as it computes instead of at its own pace (tests, benchmarks)")
    sp.add_argument("--out", help="write the motion as a SAM-style .npz at the end (as mospa sample)")
    sp.add_argument("--linger", type=float,
                    help="seconds the view stays up after the audio ends (default 30; Ctrl-C quits)")

    sp = add(sub, "eval", cmd_eval, "evaluate a checkpoint on the test split: every metric, mean and 95%% CI")
    sp.add_argument("--ckpt", required=True, help="checkpoint written by mospa train")
    sp.add_argument("--evaluator", help="evaluator checkpoint (mospa train-evaluator); default evaluator.path")
    sp.add_argument("--repeats", type=int, help="generations of the test split (default eval.repeats)")
    sp.add_argument("--out", required=True, help="output folder (eval.json, eval.md, eval.csv)")

    add(sub, "run", cmd_run, "train, then evaluate the best checkpoint (the entry sweeps call)")

    sp = add(sub, "render", cmd_render, "a video (MP4, or GIF) of a motion file: skeleton, path, sound source")
    sp.add_argument("input", help="SAM-style .npz (poses, trans, ...), mospa sample output, or 300-d motion .npz/.npy")
    sp.add_argument("--gt", help="ground-truth motion file, drawn beside the input with the same camera")
    sp.add_argument("--out", required=True, help="output .mp4 (or .gif)")
    sp.add_argument("--audio", help="the two ears to mux in and size the source marker: L.wav,R.wav")
    sp.add_argument("--audio-dir", help="folder holding {id}_l.wav and {id}_r.wav for the input's id")
    sp.add_argument("--caption", help="caption text (default: genre, scene class and clip id when known)")
    sp.add_argument("--fps", type=int, default=30, help="video frame rate (default 30; the motion is resampled)")
    sp.add_argument("--size", default="640x480", help="one panel's WIDTHxHEIGHT in pixels (default 640x480)")
    sp.add_argument("--smplx-model", help="SMPL-X model file for FK of poses (default: the built-in skeleton)")
    sp.add_argument("--src-fps", type=float, help="frame rate of the file's poses if it does not say (SAM: 120)")

    sp = add(sub, "export", cmd_export, "a motion file as BVH, SMPL-X npz (Blender add-on / AMASS) or JSON joints")
    sp.add_argument("input", help="SAM-style .npz (poses, trans, ...), mospa sample output, or 300-d motion .npz/.npy")
    sp.add_argument("--format", required=True, choices=["bvh", "smplx", "json"], help="output format")
    sp.add_argument("--out", required=True, help="output file (.bvh, .npz or .json)")
    sp.add_argument("--units", choices=["m", "cm"], default="m", help="BVH offsets and positions in m (default) or cm")
    sp.add_argument("--smplx-model", help="SMPL-X model file for the rest skeleton (default: the built-in skeleton)")
    sp.add_argument("--src-fps", type=float, help="frame rate of the file's poses if it does not say (SAM: 120)")

    ck = sub.add_parser("ckpt", help="checkpoint files: convert an older one to plain data").add_subparsers(
        dest="sub", metavar="SUB")
    sp = add(ck, "upgrade", cmd_ckpt_upgrade,
             "rewrite a checkpoint of an older mospa (configs as OmegaConf objects) as plain data, so it loads "
             "with weights_only=True; admits only the classes older mospa checkpoints held, runs nothing")
    sp.add_argument("old", help="the older checkpoint (.ckpt)")
    sp.add_argument("new", help="where to write the upgraded one (.ckpt)")

    sweep = sub.add_parser("sweep", help="run a wandb-format sweep offline, report its results").add_subparsers(
        dest="sub", metavar="SUB")
    sp = add(sweep, "run", cmd_sweep_run, "run every point of a sweep file (grid or random) here, resumably")
    sp.add_argument("file", help="sweep file in wandb's format (e.g. sweeps/ablation_paper.yaml)")
    sp.add_argument("--workers", type=int, help="runs at once (default: one per --gpus entry, else 1)")
    sp.add_argument("--gpus", help="comma-separated GPU ids; worker k runs with CUDA_VISIBLE_DEVICES=gpus[k %% len]")
    sp.add_argument("--shard", help="i/n: run only every n-th point starting at the i-th (split over n machines)")
    sp.add_argument("--dry-run", action="store_true", help="print each run's id, state and overrides; run nothing")
    sp.add_argument("--out", help="folder for sweeps (default runs/sweeps); runs go to OUT/<sweep name>/<run id>")
    sp.add_argument("--retries", type=int, help="re-launches of a crashed run per invocation, resuming it (default 1)")
    sp.add_argument("--seed", type=int, default=0, help="seed of a random sweep's draws (with the sweep name)")
    sp.add_argument("--replicates", type=int,
                    help="every row N times, over the seeds 0..N-1 of the replicate axis (run.seed unless the file's "
                         "replicates: names another); each run is named <row>/seed<k>")
    sp = add(sweep, "report", cmd_sweep_report, "gather a sweep's eval.json files into report.md, report.csv, plots")
    sp.add_argument("dir", help="the sweep folder (e.g. runs/sweeps/ablation_paper)")
    sp.add_argument("--reference", help="the row the others are compared with over seeds (Welch's t-test, Holm's "
                                         "correction; default: full)")

    sp = add(sub, "report", cmd_report,
             "one self-contained HTML page (config, curves, eval tables, clips) of a run or sweep folder")
    sp.add_argument("dir", help="a run folder (mospa train/run), a sweep folder (mospa sweep run) or an eval folder")
    sp.add_argument("--out", help="output .html (default DIR/report.html)")
    sp.add_argument("--media", action="append", metavar="PATH",
                    help="a video, GIF, picture or folder of them to add (repeatable)")
    sp.add_argument("--eval", action="append", metavar="DIR", help="an eval folder (eval.json) to add (repeatable)")
    sp.add_argument("--title", help="page title (default: the folder's kind and name)")
    sp.add_argument("--max-media", type=int, default=24,
                    help="at most this many clips, the latest epochs kept (default 24; 0 = all)")

    sp = add(sub, "demo", cmd_demo, "run the main job end to end on the built-in synthetic data")
    sp.add_argument("--out", default="outputs/demo", help="output folder")
    return p


#: Flags whose value is a position x,y,z: "-1.5,1.2,1" (a source on the right) is their value,
#: not a flag (argparse takes it for one: it is no plain negative number).
POSITION_FLAGS = ("--source", "--source-world")


def _join_positions(argv: list[str]) -> list[str]:
    out, i = [], 0
    while i < len(argv):
        if argv[i] in POSITION_FLAGS and i + 1 < len(argv) and re.match(r"-[\d.]", argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    argv = _join_positions(list(sys.argv[1:] if argv is None else argv))
    args, extra = parser.parse_known_args(argv)
    bad = [t for t in extra if "=" not in t or t.startswith("-")]
    if bad:
        parser.error(f"unrecognised arguments: {' '.join(bad)} (config overrides look like key=value)")
    args.overrides = extra
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from mospa.config import ConfigError  # lazy: each command's imports wait for it, so mospa --help stays instant

    try:
        rc = args.func(args)
    except (CLIError, ConfigError) as e:
        print(f"mospa: error: {e}", file=sys.stderr)
        return 2
    except _user_errors() as e:
        print(f"mospa: error: {e}", file=sys.stderr)
        return 1
    return int(rc or 0)


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exceptions whose message is written for the user (file named, fix said)."""
    errs: list[type[BaseException]] = [FileNotFoundError]
    try:
        from mospa.runs import CheckpointError, TrainingError  # lazy: each command's imports wait for it, so mospa --help stays instant

        errs += [TrainingError, CheckpointError]
        from mospa.generation.sample import SamplingError  # lazy: each command's imports wait for it, so mospa --help stays instant

        errs.append(SamplingError)
        from mospa.evaluation.protocol import EvaluationError  # lazy: each command's imports wait for it, so mospa --help stays instant

        errs.append(EvaluationError)
    except ImportError:  # pragma: no cover
        pass
    try:
        from mospa.data.audio import AudioError  # lazy: each command's imports wait for it, so mospa --help stays instant

        errs.append(AudioError)
    except ImportError:  # pragma: no cover
        pass
    try:
        from mospa.data.layout import DatasetError  # lazy: each command's imports wait for it, so mospa --help stays instant

        errs.append(DatasetError)
    except ImportError:  # pragma: no cover
        pass
    return tuple(errs)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
