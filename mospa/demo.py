"""``mospa demo``: the main job end to end on the built-in synthetic data.

1. generate a small synthetic SAM-like set (skipped if it is already there);
2. extract and cache the audio features, then validate the folder (``mospa data check``);
3. write a preview image per genre: skeleton frames of one clip with its source marked;
4. train the demo-size model (``experiment=heard_demo``: the demo recipe trained for heard mode,
   the best heard-mode recipe so far, docs/heard.md);
5. sample a few test clips with the trained model (SAM-style npz plus a preview each);
6. train a small evaluator (cached per dataset) and print the evaluation table, scored in heard
   mode (the clip's mono source heard through the generated head: nothing of the answer), its
   headline first; then the reaction with the ground truth's ears and SSL track (they carry
   the turn) and with the source placed in the world;
7. render videos of two sample clips (generated next to the ground truth, with the sound source
   and the clip's audio) and write ``report.html``, one self-contained page of it all
   (``mospa report``).

Everything goes under one folder, printed at the end; the report's path is the last line.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from mospa.body.rotations import axis_angle_to_matrix
from mospa.config import compose, save_config
from mospa.config.schema import GENRES
from mospa.data.datamodule import SAMDataModule, build_skeleton, ensure_synthetic
from mospa.data.layout import check_command, index_dataset, load_motion, read_audio_labels
from mospa.data.motion import vector_to_sam
from mospa.evaluation.behaviour import headline_from_eval, reaction_eval
from mospa.evaluation.protocol import _table_markdown, ensure_evaluator, evaluate
from mospa.generation.sample import load_checkpoint, write_motion_npz
from mospa.generation.world import Hops
from mospa.media.callback import CAPTIONS_FILE, clip_arrays, window_audio
from mospa.media.preview import save_preview, source_to_world
from mospa.media.render import render_clip
from mospa.media.report import build_report
from mospa.models.conditions import BATCH_KEYS
from mospa.training.run import train
from mospa.utils.io import write_text_atomic

DEMO_OVERRIDES = ["experiment=heard_demo"]


def demo_config(out: Path, overrides: list[str]):

    # The demo owns out/train: running it again replaces that run (run.overwrite) instead of being refused.
    return compose([*DEMO_OVERRIDES, f"data.synth.dir={out / 'data'}", f"run.dir={out / 'train'}", "run.overwrite=true",
                    *overrides])


def _step(n: int, text: str) -> float:
    print(f"\n== [{n}] {text}", flush=True)
    return time.perf_counter()


def genre_previews(root: Path, out: Path, cfg) -> list[Path]:
    """One picture per genre of the same clip and source position."""
    import torch  # lazy: torch stays out of the light paths


    index = index_dataset(root, cfg.data.genre_map, cfg.data.ignore_list)
    seqs = [s for split in index.values() for s in split]
    labels = read_audio_labels(root / "audio.txt")
    by_key: dict[tuple[str, str], dict[int, object]] = {}
    for s in seqs:
        by_key.setdefault((s.audio_id, s.id[3:-1]), {})[s.genre] = s
    full = [v for k, v in sorted(by_key.items()) if len(v) == len(GENRES)] or [dict(enumerate(seqs[:3]))]
    # a near, lateral source shows the reaction best (synthetic ids: location digits 3-4)
    def score(v):
        loc = next(iter(v.values())).id[3:-1]
        return (0 if loc.isdigit() and int(loc) in (1, 2, 3, 5, 6, 7) else 1)
    chosen = sorted(full, key=score)[0]
    skeleton = build_skeleton(cfg.body)
    paths = []
    for g, s in sorted(chosen.items()):
        m = load_motion(s.motion)
        poses = torch.from_numpy(m["poses"][::4])
        trans = torch.from_numpy(m["trans"][::4])
        joints = skeleton.fk(poses, trans).numpy()
        root_rot = axis_angle_to_matrix(poses[:, 0]).numpy()
        src = source_to_world(m["sound_source"][::4], root_rot, joints[:, 0])
        title = f"{s.id}: {labels.get(s.audio_id, '?')} - genre {GENRES[s.genre]}"
        paths.append(save_preview(out / f"preview_{GENRES[s.genre]}.png", joints, src, title))
    return paths


def sample_test_clips(run_dir: Path, dm, out: Path, k: int = 3, keep: dict | None = None) -> list[Path]:
    """Generate ``k`` test clips; ``keep`` (a dict) receives the items, the generated motion and
    the module, for the videos of step 7."""
    import torch  # lazy: torch stays out of the light paths


    module = load_checkpoint(run_dir / "checkpoints" / "last.ckpt")
    ds = dm.datasets["test"]
    items = [ds[i] for i in range(min(k, len(ds)))]
    batch = {key: torch.stack([it[key] for it in items]) for key in BATCH_KEYS}
    gen = torch.Generator().manual_seed(0)
    motion = module.generate(batch, generator=gen).numpy()
    if keep is not None:
        keep.update(items=items, batch=batch, motion=motion, module=module)
    paths = []

    for it, mo in zip(items, motion):
        g = int(it["genre"])
        p = write_motion_npz(out / f"{it['id']}.npz", mo, it["ssl"].numpy(), g, module.skeleton)
        sam = vector_to_sam(mo, module.skeleton)
        import torch as _t  # lazy: torch stays out of the light paths


        root_rot = axis_angle_to_matrix(_t.as_tensor(np.asarray(sam["poses"])[:, 0])).numpy()
        joints = np.asarray(sam["joints"])
        src = source_to_world(it["ssl"].numpy(), root_rot, joints[:, 0])
        save_preview(out / f"{it['id']}.png", joints, src, f"generated {it['id']} ({GENRES[g]})")
        paths.append(p)
    return paths


def render_sample_videos(kept: dict, dm, out: Path, k: int = 2, size: tuple[int, int] = (400, 300)) -> list[Path]:
    """Videos of the first ``k`` sampled test clips next to their ground truth, with the sound
    source (placed by the ground-truth root, as in training's media) and the clip's audio."""

    import torch  # lazy: torch stays out of the light paths


    items, batch, module = kept["items"][:k], kept["batch"], kept["module"]
    pred = torch.as_tensor(kept["motion"][:k])
    gt = module.denormalize(batch["motion"][:k])
    paths, captions = [], {}
    for it, arr in zip(items, clip_arrays(pred, gt, batch["ssl"][:k])):
        frames = arr["joints"].shape[0]
        sound = window_audio(dm, str(it["id"]), int(it["start"]), frames)
        caption = f"test clip {it['id']} ({GENRES[int(it['genre'])]}), demo model"
        p = render_clip(arr["joints"], out / f"{it['id']}.mp4", gt_joints=arr["gt_joints"],
                        source_world=arr["source_world"], audio=None if sound is None else sound[0],
                        sample_rate=None if sound is None else sound[1], caption=caption, size=size)
        paths.append(Path(p))
        captions[Path(p).name] = caption
    write_text_atomic(out / CAPTIONS_FILE, json.dumps(captions, indent=2))
    return paths


def demo_command(out: str | Path, overrides: list[str] | None = None) -> int:

    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    cfg = demo_config(out, list(overrides or []))
    save_config(cfg, out)
    t_all = time.perf_counter()

    t = _step(1, f"synthetic SAM-like data ({cfg.data.synth.sequences} sequences) -> {cfg.data.synth.dir}")
    root = ensure_synthetic(cfg.data)
    print(f"   {time.perf_counter() - t:.1f} s")

    t = _step(2, "audio features (cached) and dataset check")
    dm = SAMDataModule(cfg.data, cfg.body, validate=False)
    dm.prepare_data()
    check_cfg = cfg.copy()
    check_cfg.data.root = str(root)
    if check_command(check_cfg) != 0:
        raise RuntimeError(f"the synthetic data in {root} failed its check")
    print(f"   {time.perf_counter() - t:.1f} s")

    t = _step(3, "preview images per genre")
    previews = genre_previews(root, out / "previews", cfg)
    for p in previews:
        print(f"   {p}")

    t = _step(4, f"train the demo model ({DEMO_OVERRIDES[0]}: the best heard-mode recipe so far, docs/heard.md)")
    run_dir = train(cfg, datamodule=dm)
    print(f"   {time.perf_counter() - t:.1f} s; run folder {run_dir}")

    t = _step(5, "sample test clips")
    dm.setup("test")
    kept: dict = {}
    samples = sample_test_clips(run_dir, dm, out / "samples", keep=kept)
    for p in samples:
        print(f"   {p}")
    print(f"   {time.perf_counter() - t:.1f} s")

    t = _step(6, f"evaluator (evaluator=demo) and evaluation table, in {cfg.eval.ssl} mode")

    evaluator, edm = ensure_evaluator(cfg, dm)
    ckpt = run_dir / "checkpoints" / "last.ckpt"
    module = load_checkpoint(ckpt)
    result = evaluate(module, dm, evaluator, cfg, out / "eval", evaluator_dm=edm,
                      checkpoint={"path": str(ckpt), "reason": "last (the demo scores its last checkpoint)"})
    print(_table_markdown(result))

    reaction = [headline_from_eval(result), *gt_reaction_lines(module, dm)]
    world = world_reaction_lines(module, dm)
    for line in reaction + world:
        print(f"   {line}")
    print(f"   {time.perf_counter() - t:.1f} s")

    t = _step(7, "videos of two sample clips, and the report")

    videos = render_sample_videos(kept, dm, out / "videos")
    for p in videos:
        print(f"   {p}")
    report = build_report(run_dir, out / "report.html", evals=[out / "eval"], media=[out / "videos", out / "previews"],
                          title="mospa demo")
    print(f"   {time.perf_counter() - t:.1f} s")

    print(f"\nDemo finished in {time.perf_counter() - t_all:.0f} s. Outputs under {out}:")
    print(f"  data      {root}")
    print(f"  previews  {out / 'previews'}")
    print(f"  training  {run_dir} (metrics.csv, checkpoints/, wandb/)")
    print(f"  samples   {out / 'samples'}")
    print(f"  eval      {out / 'eval'} (eval.json, eval.md, eval.csv)")
    print(f"  videos    {out / 'videos'}")
    print(f"  report    {report}")
    print("Does the demo model react to where the sound is (test clips, scored by FK of its rotations)?")
    for line in reaction + world:
        print(f"  {line}")
    return 0


def _reaction_line(label: str, r: dict) -> str:
    f = lambda v: "-" if v != v else f"{v:.2f}"  # noqa: E731
    return (f"{label}: turn toward {f(r['turn_toward'])} (ground truth {f(r['gt_turn_toward'])}), turns the way the "
            f"ground truth turns {f(r['turn_agreement'])}, yaw ratio {f(r['yaw_ratio'])}, "
            f"swap mirror {f(r['swap_mirror'])}")


def gt_reaction_lines(module, dm) -> list[str]:
    """The reaction with the clip's ground-truth ears and local SSL track (the paper's protocol;
    both carry the ground-truth turn, so a model can read the answer off them)."""
    r = reaction_eval(module, dm, ssl="gt", seed=int(module.cfg.eval.seed))
    return [_reaction_line("with the ground truth's ears and SSL track (gt mode: they carry the turn)", r)]


def world_reaction_lines(module, dm) -> list[str]:
    """The reaction with each test clip's source placed in the world and the loop closed by the
    model (`mospa.generation.world`: no ground-truth track given; the mirror gets the mirrored source)."""

    hops = Hops.from_cfg(module.cfg)
    r = reaction_eval(module, dm, ssl="world", hops=hops, seed=int(module.cfg.eval.seed))
    return [
        _reaction_line(f"with the source placed in the world (the model closes the loop, hops of "
                       f"{hops.resolved(module.seq_len)[0]} frames; the ground truth's ears)", r),
        "  (world mode hands the ground truth's ears, rendered from its moving head; heard mode, the first "
        "line, hands nothing of the answer: docs/heard.md, docs/world.md)",
    ]
