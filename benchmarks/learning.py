"""Learning benchmark: does a model trained here turn toward the sound on clips it never saw?

    python benchmarks/learning.py [--seed 4242] [--sequences 300] [--steps 495 | --minutes M]
        [--models mospa,edge] [--sample-steps 4,50] [--ssl gt,world,heard] [--ears-only] [--kemar] [--repeats 3]
        [--reference-repeats 30] [--out DIR] [key=value ...]

1. **data**: a synthetic set made with ``--seed`` (default 4242, a seed no test uses) of
   ``--sequences`` sequences (8:1:1 split), and its feature cache;
2. **train**: each model of ``--models`` with ``experiment=demo`` (or the experiment named in
   the overrides) for ``--steps`` optimiser steps or ``--minutes`` of wall clock
   (`trainer.max_time`), through the platform's own `mospa.training.run.train`;
3. **react**: its last checkpoint samples every test clip (and its mirror, ears swapped and SSL
   mirrored) at each of ``--sample-steps``: turn-toward rate, yaw ratio, swap mirror,
   approach/avoid agreement, APD / real APD, fastest root, and per genre the speed and the
   reaction latency (`mospa.evaluation.behaviour`, `mospa.evaluation.metrics.reaction`); with ``--ssl`` (default
   gt,world,heard) at the first setting also ``world`` (the source placed in the world and the
   SSL loop closed by the model, `mospa.generation.world`; the ears are still the ground truth's, which
   carry the turn) and ``heard`` (the clip's mono source on its world path, rendered through
   the generated head, SSL closed-loop: nothing of the ground truth's motion, `mospa.generation.heard`,
   `mospa.evaluation.protocol.heard_reaction_eval`). Each row says its mode and what it hands the model;
3b. **ears only** (``--ears-only``): the same recipe trained again with the SSL input always
   dropped (``diffusion.cond_drop.ssl=1``, and at sampling the SSL replaced by the model's null
   condition in every pass, :func:`ssl_always_dropped`), scored in heard mode: do the ears alone
   localise?
3c. **a measured head** (``--kemar``): at the first setting, heard mode through the MIT KEMAR
   HRTF (``mospa[hrtf]``) of three sounds no synthetic class contains (slab-made stand-ins for
   speech, a phone and a blast, not recordings) at +-60 and +-120 degrees, 2 m, every genre
   (`mospa.evaluation.measured_head`): the turn-toward and turn-away rates, the mean |yaw change|,
   per sound and per |azimuth|, beside the turn share the synthetic data's own rules give;
3d. **the data's rules, redrawn** (``--rules-draws``, default 10 a clip; 0 leaves it out): on a
   synthetic set, no model: every test clip's reaction and motion drawn again from the synthetic
   reaction table, the same sound, place and genre (`mospa.evaluation.rules`). The table picks a
   reaction at random, so this row is what a model that samples the data's own rules exactly
   would score: the ceiling of the turn-toward, swap and turning-share columns for a faithful
   sampler (a model that sharpens toward each clip's most likely reaction can do better);
4. **eval**: at the first sampler setting, `mospa eval`'s table with the Real motion, Random
   training motion and Mean pose rows (FID, R-precision, Diversity with 95% intervals over
   ``--repeats``; the reference rows over ``--reference-repeats`` draws, default 30: they cost
   no sampling, and at 10 draws the Random row's interval was 3.91 +/- 1.81 on the seed-4242
   set, about as wide as the gap to a model's FID), with an evaluator trained once on this
   set's train + val splits; plus the Real motion (val split) row, and the model's samples in
   heard mode when ``--ssl`` has it (``--eval-ssl``; gt otherwise).

One table is printed (a row per model and sampler setting), the same as JSON in
``--out/learning.json``, and the time of every phase.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch
import yaml
from omegaconf import OmegaConf, open_dict

_MISSING = object()


def _fmt(x, nd=2):
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int,)):
        return str(x)
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{nd}f}"


def run_name(model: str, train_seed: int = 0) -> str:
    """The run folder's name under --out: ``run_<model>``, ``run_<model>_seed<k>`` for k > 0."""
    return f"run_{model}" + (f"_seed{train_seed}" if train_seed else "")


def compose_for(model: str, args, extra: list[str], train_seed: int = 0):
    from mospa.config import compose

    over = ["experiment=demo"] + [o for o in extra if o.startswith("experiment=")]
    over += [f"model={model}", f"data.synth.dir={args.data}", f"data.synth.sequences={args.sequences}",
             f"data.synth.seed={args.seed}", f"run.dir={args.out / run_name(model, train_seed)}",
             "logger.wandb.enabled=false", "train.sample_clips=0", f"run.seed={int(train_seed)}"]
    if args.minutes:
        over += ["trainer.max_steps=-1", "trainer.max_epochs=100000",
                 f"trainer.max_time={{minutes: {args.minutes}}}"]
    else:
        over += [f"trainer.max_steps={args.steps}", "trainer.max_epochs=100000"]
    over += [o for o in extra if not o.startswith("experiment=")]
    return compose(over)


#: What each row hands the model (the table's "input" column; the JSON row's "hands" is longer).
INPUTS = {
    "gt": "GT ears + GT SSL",
    "world": "GT ears + loop SSL",
    "heard": "mono via own head + loop SSL",
    "ears-only": "mono via own head, no SSL",
}
SSL_MODES = ("gt", "world", "heard")


def hands(mode: str, ears_only: bool = False) -> str:
    """What a row's model was handed, in words (mospa.evaluation.protocol.SSL_HANDS)."""
    from mospa.evaluation.protocol import SSL_HANDS

    if ears_only:
        return ("the clip's mono source rendered through the generated head, the SSL input always dropped "
                "(trained and sampled with its null condition): the ears alone")
    return SSL_HANDS[mode]


def ears_only_overrides(cfg) -> list[str]:
    """Overrides training the same recipe with the SSL input always dropped: cond_drop.ssl=1
    (and the conditions dropped one by one, not together, where the recipe drops them together)."""
    over = ["diffusion.cond_drop.ssl=1.0"]
    if bool(cfg.diffusion.get("cond_drop_together", False)):
        over.append("diffusion.cond_drop_together=false")
    return over


def ssl_always_dropped(module):
    """``module`` with its SSL condition replaced by the null one in every denoiser call (the
    drop mask ``ssl`` True for every sample, as training with cond_drop.ssl=1 served it; guidance's
    unconditional pass drops it as well). Returns the module."""

    def forced(make):
        def make_fn(net, **extra):
            fn = make(net, **extra)

            def dropped(x_t, t, cond, drop_mask=None):
                mask = dict(drop_mask or {})
                mask["ssl"] = torch.ones(x_t.shape[0], dtype=torch.bool, device=x_t.device)
                return fn(x_t, t, cond, mask)

            return dropped

        return make_fn

    for name in ("model_fn", "cond_model_fn"):
        if hasattr(module, name):
            object.__setattr__(module, name, forced(getattr(module, name)))
    return module


def spatial_extra(module, dm, motion: torch.Tensor, test: dict, situations: dict | None = None) -> dict:
    """Approach/avoid agreement and APD against the real APD (FK joints), and with
    ``situations`` ({axis: label per clip}) the reaction per situation (``situations`` key,
    :func:`mospa.evaluation.metrics.reaction.reaction_by_situation`)."""
    from mospa.evaluation.behaviour import fk_joints
    from mospa.evaluation.metrics import APD, ApproachAgreement
    from mospa.evaluation.metrics.reaction import reaction_by_situation
    from mospa.evaluation.metrics.spatial import ssl_to_world

    joints, gt = fk_joints(motion), fk_joints(test["motion"])
    by = reaction_by_situation(joints, gt, test["ssl"], situations) if situations else None
    src = ssl_to_world(test["ssl"].double(), test["motion"].double())
    aa = ApproachAgreement()
    aa.update(joints, gt, src)
    apd, apd_real = APD(), APD()
    apd.update(joints)
    apd_real.update(gt)
    a, r = float(next(iter(apd.compute().values()))), float(next(iter(apd_real.compute().values())))
    out = {"approach_accuracy": float(aa.compute()["approach_accuracy"]), "apd": a, "apd_real": r,
           "apd_ratio": a / r if r > 0 else math.nan}
    if by is not None:
        out["situations"] = by
    return out


def apply_at_sampling(run_cfg, today_cfg, items: list[str]) -> None:
    """--at-sampling KEY=VALUE (YAML value) into the loaded run's config: a key the run's config
    has, or one today's schema has gained since the run was trained (an old run scored with a new
    sampling option); any other key is refused, naming it."""
    for item in items:
        key, sep, value = item.partition("=")
        known = sep and any(OmegaConf.select(c, key, default=_MISSING) is not _MISSING for c in (run_cfg, today_cfg))
        if not known:
            raise SystemExit(f"--at-sampling {item!r}: give KEY=VALUE with a key the run's config (or today's) has")
        with open_dict(run_cfg):
            OmegaConf.update(run_cfg, key, yaml.safe_load(value), merge=False, force_add=True)


def score_run(model: str, ts: int, args, extra: list[str], cfg0, dm, test: dict, sample_steps: list[int],
              modes: list[str], phases: dict, shared: dict) -> list[dict]:
    """Train (or with --reuse load) one model at training seed ``ts`` and score it: its rows.
    ``shared`` keeps the evaluator, trained once for every run."""
    from mospa.data.datamodule import SAMDataModule
    from mospa.evaluation.behaviour import reaction_eval
    from mospa.generation.sample import load_checkpoint
    from mospa.training.run import train

    name = model + (f" seed{ts}" if ts else "")
    rows: list[dict] = []
    cfg = compose_for(model, args, extra, ts)
    t = time.perf_counter()
    run_dir = Path(cfg.run.dir)
    if not (args.reuse and (run_dir / "checkpoints" / "last.ckpt").is_file()):
        run_dir = train(cfg, datamodule=SAMDataModule(cfg.data, cfg.body))
    phases[f"train {name}"] = time.perf_counter() - t
    module = load_checkpoint(run_dir / "checkpoints" / "last.ckpt")
    module.eval()
    if args.guidance is not None:
        module.cfg.diffusion.guidance = float(args.guidance)
        module.guidance_keys(args.guidance)  # refuses a scale the run was not trained for, now
    if args.hop is not None:
        module.cfg.sample.hop = int(args.hop)
    apply_at_sampling(module.cfg, cfg0, args.at_sampling)
    for k, st in enumerate(sample_steps):
        if st > int(module.cfg.diffusion.steps):
            continue
        t = time.perf_counter()
        r = reaction_eval(module, dm, steps=st, seed=args.seed, test=test)
        r.update(spatial_extra(module, dm, r.pop("motion"), test, args.situations))
        phases[f"react {name} {st} steps"] = time.perf_counter() - t
        row = {"model": model, "train_seed": ts, "ssl": "gt", "input": INPUTS["gt"], "hands": hands("gt"),
               "sample_steps": st, "train_seconds": round(phases[f"train {name}"], 1), "run_dir": str(run_dir), **r}
        if k == 0 and not args.no_eval:
            t = time.perf_counter()
            from mospa.evaluation.protocol import ensure_evaluator, evaluate

            if "evaluator" not in shared:
                shared["evaluator"], shared["edm"] = ensure_evaluator(cfg0, dm)
                phases["evaluator"] = time.perf_counter() - t
                t = time.perf_counter()
            ecfg = module.cfg.copy()
            ecfg.eval.repeats = args.repeats
            ecfg.eval.reference_repeats = args.reference_repeats
            ecfg.eval.steps = st
            ecfg.eval.swap_test = False
            ecfg.eval.held_out_real = True  # real motion disjoint from the test set: the val split
            ecfg.eval.ssl = args.eval_ssl or ("heard" if "heard" in modes else "gt")
            res = evaluate(module, dm, shared["evaluator"], ecfg, run_dir / f"eval-{st}", progress=False,
                           evaluator_dm=shared["edm"])
            row["eval_ssl"] = str(ecfg.eval.ssl)
            row["eval"] = {r_["method"]: {m: v for m, v in r_["metrics"].items()
                                          if m in ("FID", "R@1", "R@3", "Diversity", "APD")}
                           for r_ in res["rows"]}
            phases[f"eval {name} {st} steps"] = time.perf_counter() - t
        rows.append(row)
        if k == 0 and "world" in modes:
            from mospa.generation.world import Hops

            t = time.perf_counter()
            w = reaction_eval(module, dm, steps=st, seed=args.seed, test=test, ssl="world",
                              hops=Hops.from_cfg(module.cfg))
            w.update(spatial_extra(module, dm, w.pop("motion"), test, args.situations))
            phases[f"react {name} {st} steps world"] = time.perf_counter() - t
            rows.append({"model": model, "train_seed": ts, "ssl": "world", "input": INPUTS["world"],
                         "hands": hands("world"), "sample_steps": st, "run_dir": str(run_dir), **w})
            print(f"[{name} {st} steps world] " + json.dumps(
                {k2: v for k2, v in rows[-1].items() if k2 != "per_genre"}, default=str), flush=True)
        if k == 0 and "heard" in modes:
            rows.append(heard_row(module, dm, test, args, model, st, run_dir, phases, train_seed=ts))
        if k == 0 and getattr(args, "kemar", False):
            rows.append(kemar_row(module, args, model, st, run_dir, phases, shared, train_seed=ts))
        if "gt" not in modes:
            drop_gt_row(rows, row)
        print(f"[{name} {st} steps] " + json.dumps({k2: v for k2, v in row.items() if k2 not in ("eval", "per_genre")},
                                                    default=str), flush=True)
    if args.ears_only:
        rows.append(ears_only_row(model, args, extra, dm, test, sample_steps, phases, ts))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=4242)
    p.add_argument("--sequences", type=int, default=300)
    p.add_argument("--steps", type=int, default=495, help="optimiser steps per model")
    p.add_argument("--minutes", type=float, default=None, help="wall-clock budget per model instead of --steps")
    p.add_argument("--models", default="mospa", help="comma-separated model= choices (mospa, edge, popdg)")
    p.add_argument("--sample-steps", default="4,50", help="comma-separated sampler step counts")
    p.add_argument("--repeats", type=int, default=3, help="repeats of the embedding metrics")
    p.add_argument("--reference-repeats", type=int, default=30,
                   help="draws of the Real / Random / Mean reference rows (eval.reference_repeats)")
    p.add_argument("--no-eval", action="store_true", help="skip the evaluator metrics (FID, R-precision)")
    p.add_argument("--data", type=Path, default=None, help="synthetic data folder (default OUT/data-SEED-N)")
    p.add_argument("--out", type=Path, default=Path("outputs/learning"))
    p.add_argument("--reuse", action="store_true", help="evaluate an existing run folder instead of training")
    p.add_argument("--ssl", default="gt,world,heard",
                   help="comma-separated SSL modes: gt (the ground truth's ears and local track, the paper's), world "
                        "(the source placed in the world, SSL closed-loop, the ground truth's ears) and heard (the "
                        "clip's mono source heard through the generated head, SSL closed-loop; nothing of the "
                        "ground truth); world and heard at the first sampler setting")
    p.add_argument("--ears-only", action="store_true",
                   help="also train each model with the SSL input always dropped (diffusion.cond_drop.ssl=1, null "
                        "SSL at sampling) and score it in heard mode: do the ears alone localise?")
    p.add_argument("--kemar", action="store_true",
                   help="also score each model in heard mode through the measured KEMAR head on sounds the "
                        "synthetic classes do not contain (needs pip install 'mospa[hrtf]')")
    p.add_argument("--rules-draws", type=int, default=10,
                   help="on a synthetic set, also the row of the data's own rules redrawn this many times per "
                        "test clip (mospa.evaluation.rules: what a model that samples the reaction table exactly "
                        "would score); 0 leaves it out")
    p.add_argument("--train-seeds", default="0,1,2",
                   help="comma-separated training seeds (run.seed): every row is trained once per seed and "
                        "reported as the mean with its 95%% t-interval over them (issue 24's counting: 3)")
    p.add_argument("--eval-ssl", choices=SSL_MODES, default=None,
                   help="the mode of the embedding metrics' samples (FID, R-precision, Diversity); default heard "
                        "when --ssl has it, else gt")
    p.add_argument("--guidance", type=float, default=None,
                   help="classifier-free guidance scale at sampling, every mode (default: the run's "
                        "diffusion.guidance); with --reuse, one trained model scored at several scales")
    p.add_argument("--hop", type=int, default=None,
                   help="world / heard mode's hop in frames (default: the run's sample.hop)")
    p.add_argument("--at-sampling", action="append", default=[], metavar="KEY=VALUE",
                   help="set a key of the loaded run's config before sampling (repeatable), e.g. "
                        "diffusion.sampler=ddim: one trained run scored under another sampler")
    args, extra = p.parse_known_args(argv)
    args.out = args.out.resolve()
    args.data = (args.data or args.out / f"data-{args.seed}-{args.sequences}").resolve()
    torch.set_num_threads(max(1, torch.get_num_threads()))

    from mospa.data.datamodule import SAMDataModule, ensure_synthetic
    from mospa.evaluation.behaviour import stack_test

    phases: dict[str, float] = {}
    results = []
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    sample_steps = [int(s) for s in args.sample_steps.split(",") if s.strip()]
    modes = [m.strip() for m in args.ssl.split(",") if m.strip()]
    if not set(modes) <= set(SSL_MODES) or not modes:
        p.error(f"--ssl takes any of {', '.join(SSL_MODES)}, got {args.ssl!r}")
    cfg0 = compose_for(models[0], args, extra)
    t = time.perf_counter()
    ensure_synthetic(cfg0.data)
    dm = SAMDataModule(cfg0.data, cfg0.body)
    dm.prepare_data()
    dm.setup("fit")
    dm.setup("test")
    phases["data"] = time.perf_counter() - t
    test = stack_test(dm)
    try:  # per situation (static / moving source, genre, sound group): labelled on a synthetic set only
        from mospa.synth.generate import situations

        args.situations = situations(args.data, test["id"])
    except ValueError as err:
        print(f"no per-situation rows: {err}")
        args.situations = None
    args.rules = rules_row(args, dm, test, phases) if args.rules_draws > 0 and args.situations is not None else None
    shared: dict = {}
    train_seeds = [int(x) for x in args.train_seeds.split(",") if x.strip()]
    for model in models:
        for ts in train_seeds:
            results += score_run(model, ts, args, extra, cfg0, dm, test, sample_steps, modes, phases, shared)
    grouped = aggregate(results)
    print_table(grouped, args, phases)
    args.out.mkdir(parents=True, exist_ok=True)
    out = {"seed": args.seed, "sequences": args.sequences, "steps": args.steps, "minutes": args.minutes,
           "train_seeds": train_seeds, "test_clips": len(test["id"]), "overrides": extra, "guidance": args.guidance,
           "hop": args.hop, "at_sampling": args.at_sampling, "rules": args.rules, "phases_s": {k: round(v, 1) for k, v in phases.items()}, "rows": grouped,
           "results": results}
    (args.out / "learning.json").write_text(json.dumps(out, indent=2, default=str))
    print(f"\nJSON: {args.out / 'learning.json'}")
    return 0


def rules_row(args, dm, test: dict, phases: dict) -> dict | None:
    """The data's rules redrawn ``--rules-draws`` times per test clip (:mod:`mospa.evaluation.rules`), with the
    ground truth's turn-toward rate and turning share beside; its per-clip draws are left out."""
    from mospa.evaluation.behaviour import fk_joints, window_starts
    from mospa.evaluation.metrics.reaction import TURN_DEG, source_azimuth_deg, turns_toward, yaw_change_deg
    from mospa.evaluation.rules import RULES_HANDS, rules_reference

    t = time.perf_counter()
    gt, az = yaw_change_deg(fk_joints(test["motion"])), source_azimuth_deg(test["ssl"])
    try:
        r = rules_reference(args.data, test["id"], window_starts(dm.datasets["test"], len(test["id"])),
                            int(test["motion"].shape[1]), gt.numpy(), az.numpy(), draws=args.rules_draws)
    except ValueError as err:  # a set whose plan is not this generator's: no row, and why
        print(f"no rules row: {err}")
        return None
    turning = gt.abs() > TURN_DEG
    phases["rules"] = time.perf_counter() - t
    row = {k: v for k, v in r.items() if k not in ("yaw", "yaw_mirrored")}
    row.update(gt_turn_toward=float(turns_toward(gt, az)[turning].double().mean()) if turning.any() else math.nan,
               gt_turning_share=float(turning.double().mean()), hands=RULES_HANDS)
    print("[rules] " + json.dumps(row), flush=True)
    return row


def heard_row(module, dm, test: dict, args, model: str, st: int, run_dir: Path, phases: dict,
              ears_only: bool = False, train_seed: int = 0) -> dict:
    """The heard-mode reaction row of one model (training seed ``train_seed``) at ``st`` sampler steps."""
    from mospa.evaluation.protocol import heard_reaction_eval
    from mospa.generation.world import Hops

    name = f"{model}{' ears-only' if ears_only else ''}{f' seed{train_seed}' if train_seed else ''} {st} steps heard"
    t = time.perf_counter()
    h = heard_reaction_eval(module, dm, steps=st, seed=args.seed, test=test, hops=Hops.from_cfg(module.cfg))
    h.update(spatial_extra(module, dm, h.pop("motion"), test, getattr(args, "situations", None)))
    phases[f"react {name}"] = time.perf_counter() - t
    row = {"model": model + (" (ears only)" if ears_only else ""), "train_seed": train_seed, "ssl": "heard",
           "input": INPUTS["ears-only" if ears_only else "heard"], "sample_steps": st, "run_dir": str(run_dir),
           **h, "hands": hands("heard", ears_only)}
    print(f"[{name}] " + json.dumps({k2: v for k2, v in row.items() if k2 != "per_genre"}, default=str), flush=True)
    return row


KEMAR_HANDS = ("the mono of a slab-made stand-in (speech, a phone, a blast) at a static world point, rendered "
               "through the MIT KEMAR HRTF at the generated head, SSL closed-loop; there is no ground truth")


def drop_gt_row(rows: list[dict], row: dict) -> None:
    """Remove the gt-mode ``row`` (``--ssl`` without gt) from ``rows``, keeping its embedding
    metrics: ``eval`` and ``eval_ssl`` move to the row of the mode they were sampled in (else to
    any row of the same seed and sampler steps; the table names the mode), so the table and the
    JSON still hold the FID. With no such row the gt row stays."""
    if "eval" not in row:
        rows.remove(row)
        return
    same = [r for r in rows if r is not row and r.get("sample_steps") == row.get("sample_steps")
            and r.get("train_seed") == row.get("train_seed")]
    target = next((r for r in same if r.get("ssl") == row.get("eval_ssl")), same[0] if same else None)
    if target is not None:
        target["eval"], target["eval_ssl"] = row["eval"], row["eval_ssl"]
        rows.remove(row)


def kemar_row(module, args, model: str, st: int, run_dir: Path, phases: dict, shared: dict,
              train_seed: int = 0) -> dict:
    """The measured-head row (mospa.evaluation.measured_head) of one model at ``st`` sampler steps;
    the clips are made once (from ``--seed``) and shared by every run."""
    from mospa.evaluation.measured_head import LABEL, measured_head_clips, measured_head_row

    name = f"{model}{f' seed{train_seed}' if train_seed else ''} {st} steps kemar"
    t = time.perf_counter()
    if "kemar_clips" not in shared:
        shared["kemar_clips"] = measured_head_clips(seed=args.seed)
    r = measured_head_row(module, shared["kemar_clips"], steps=st, seed=args.seed)
    phases[f"react {name}"] = time.perf_counter() - t
    r.pop("label")
    row = {"model": model, "train_seed": train_seed, "ssl": "kemar", "input": LABEL, "hands": KEMAR_HANDS,
           "sample_steps": st, "run_dir": str(run_dir), **r}
    print(f"[{name}] " + json.dumps({k: v for k, v in row.items() if k != "yaw_deg"}, default=str), flush=True)
    return row


def ears_only_row(model: str, args, extra: list[str], dm, test: dict, sample_steps: list[int], phases: dict,
                  train_seed: int = 0) -> dict:
    """Train ``model``'s recipe with the SSL always dropped and score it in heard mode."""
    from mospa.data.datamodule import SAMDataModule
    from mospa.generation.sample import load_checkpoint
    from mospa.training.run import train

    base = compose_for(model, args, extra, train_seed)
    folder = run_name(model + "_ears_only", train_seed)
    cfg = compose_for(model, args, extra + ears_only_overrides(base) + [f"run.dir={args.out / folder}"], train_seed)
    t = time.perf_counter()
    run_dir = Path(cfg.run.dir)
    if not (args.reuse and (run_dir / "checkpoints" / "last.ckpt").is_file()):
        run_dir = train(cfg, datamodule=SAMDataModule(cfg.data, cfg.body))
    phases[f"train {folder} ears-only"] = time.perf_counter() - t
    module = ssl_always_dropped(load_checkpoint(run_dir / "checkpoints" / "last.ckpt").eval())
    st = next((s for s in sample_steps if s <= int(module.cfg.diffusion.steps)), int(module.cfg.diffusion.sample_steps))
    row = heard_row(module, dm, test, args, model, st, run_dir, phases, ears_only=True, train_seed=train_seed)
    row["train_seconds"] = round(phases[f"train {folder} ears-only"], 1)
    row["overrides"] = ears_only_overrides(base)
    return row


def seed_stats(values: list) -> dict:
    """Mean and 95% t-interval (:func:`mospa.evaluation.metrics.stats.mean_ci`) over the finite
    values of one number across training seeds, with n and every value; ci is NaN below 2
    values."""
    from mospa.evaluation.metrics.stats import mean_ci

    vals = [float(v) for v in values]
    fin = [v for v in vals if math.isfinite(v)]
    mean, ci = mean_ci(fin) if fin else (math.nan, math.nan)
    return {"mean": mean, "ci": ci, "n": len(fin), "values": vals}


def _merge(values: list):
    """Numbers (bools count 0 / 1) -> :func:`seed_stats`; dicts -> their common keys merged;
    anything else -> the first value (the same text in every seed's row)."""
    if all(isinstance(v, dict) for v in values):
        keys = [k for k in values[0] if all(k in v for v in values)]
        return {k: _merge([v[k] for v in values]) for k in keys}
    if all(isinstance(v, bool) for v in values):  # the share of seeds where it holds
        return {**seed_stats(values), "ci": math.nan, "holds": sum(values)}
    if all(isinstance(v, (int, float)) and v is not None for v in values):
        return seed_stats(values)
    return values[0]


#: Keys of a row that name it: the same in every training seed's row of one group.
ROW_KEYS = ("model", "ssl", "input", "hands", "sample_steps")


def aggregate(results: list[dict]) -> list[dict]:
    """The rows of every training seed grouped by (model, mode, sampler steps), in first-seen
    order: each number becomes ``{"mean", "ci", "n", "values"}`` over the seeds (nested too: the
    per-situation, per-genre and embedding numbers; an embedding row's ``mean`` is then the
    seeds' means and ``ci`` their within-run intervals), booleans the share of seeds where they
    hold. Each row also gets ``joint_speed_ratio`` and ``joint_accel_ratio`` (generated / ground
    truth) before grouping."""
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        r = dict(r)
        for key in ("joint_speed", "joint_accel"):
            if key in r and r.get(f"gt_{key}"):
                r[f"{key}_ratio"] = r[key] / r[f"gt_{key}"]
        groups.setdefault(tuple(r.get(k) for k in ROW_KEYS), []).append(r)
    out = []
    for key, rows in groups.items():
        merged = _merge([{k: v for k, v in r.items() if k not in ROW_KEYS + ("run_dir", "train_seed", "yaw_deg")}
                         for r in rows])
        out.append({**dict(zip(ROW_KEYS, key)), "train_seeds": [r.get("train_seed", 0) for r in rows],
                    "run_dirs": [r.get("run_dir") for r in rows], **merged})
    return out


def cell(x, nd: int = 2) -> str:
    """A grouped number as "mean ± ci" (the mean alone for one seed), anything else as _fmt."""
    if isinstance(x, dict) and "holds" in x:
        return f"{x['holds']}/{x['n']}" if x["n"] >= 2 else _fmt(bool(x["holds"]))
    if isinstance(x, dict) and "mean" in x and "n" in x:
        if x["n"] >= 2 and math.isfinite(x["ci"]):
            return f"{_fmt(x['mean'], nd)} ± {_fmt(x['ci'], nd)}"
        return _fmt(x["mean"], nd)
    return _fmt(x, nd)


def _clips(x) -> str:
    """A situation's clip count: the same in every seed's rows (one test set), so one number."""
    return str(int(x["mean"])) if isinstance(x, dict) and "mean" in x else _fmt(x, 0)


def print_table(grouped: list[dict], args, phases: dict) -> None:
    seeds = max((len(g["train_seeds"]) for g in grouped), default=0)
    print(f"\nLearning benchmark: synthetic seed {args.seed}, {args.sequences} sequences, "
          f"{'%s min' % args.minutes if args.minutes else '%d steps' % args.steps} per model, "
          f"{seeds} training seed{'s' if seeds != 1 else ''} (mean ± 95% t-interval over them)\n")
    cols = ["model", "ssl", "input", "steps", "seeds", "turn-toward", "GT", "agreement", "yaw ratio", "swap mirror",
            "turning share", "GT share", "approach acc", "APD/real", "joint speed / GT", "joint accel / GT",
            "max root m/s", "speed order", "latency order"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for g in (g for g in grouped if g.get("ssl") != "kemar"):
        print("| " + " | ".join([
            g["model"], g.get("ssl", "gt"), g.get("input") or INPUTS[g.get("ssl", "gt")], str(g["sample_steps"]),
            str(len(g["train_seeds"])), cell(g.get("turn_toward")), cell(g.get("gt_turn_toward")),
            cell(g.get("turn_agreement")), cell(g.get("yaw_ratio")), cell(g.get("swap_mirror")),
            cell(g.get("turning_share")), cell(g.get("gt_turning_share")), cell(g.get("approach_accuracy")),
            cell(g.get("apd_ratio")), cell(g.get("joint_speed_ratio")), cell(g.get("joint_accel_ratio")),
            cell(g.get("max_root_speed_mps"), 1), cell(g.get("speed_ordered")), cell(g.get("latency_ordered")),
        ]) + " |")
    rules = getattr(args, "rules", None)
    if rules:
        from mospa.evaluation.rules import RULES_LABEL

        vals = {"model": RULES_LABEL, "input": "no model", "turn-toward": cell(rules["turn_toward"]),
                "GT": cell(rules["gt_turn_toward"]), "swap mirror": cell(rules["swap_mirror"]),
                "turning share": cell(rules["turning_share"]), "GT share": cell(rules["gt_turning_share"])}
        print("| " + " | ".join(vals.get(c, "-") for c in cols) + " |")
        print(f"\nThe data's rules, redrawn ({rules['draws']} draws a clip and as many of its mirror): what a model "
              f"that samples the synthetic reaction table exactly would score. Doing what most draws of a clip do "
              f"(the mode, as guidance sharpens toward) would turn toward on {cell(rules['mode_turn_toward'])} with "
              f"turning share {cell(rules['mode_turning_share'])}. Redrawing the set's own stream reproduced the "
              f"ground truth's turns to {rules['reproduced_deg']:.1e} degrees.")
    if any("situations" in g for g in grouped):
        print("\nPer situation (model / ground truth; turn-toward over the situation's turning clips)\n")
        print("| model | ssl | steps | situation | clips | turning share | turn-toward | mean joint speed m/s |")
        print("|---|---|---|---|---|---|---|---|")
        for g in grouped:
            for axis, labels in (g.get("situations") or {}).items():
                for label, m in labels.items():
                    pair = lambda k, nd=2: f"{cell(m.get(k), nd)} / {cell(m.get('gt_' + k), nd)}"  # noqa: E731
                    print(f"| {g['model']} | {g['ssl']} | {g['sample_steps']} | {axis}: {label} | "
                          f"{_clips(m.get('clips'))} | {pair('turning_share')} | {pair('turn_toward')} | "
                          f"{pair('speed', 3)} |")
    kemar = [g for g in grouped if g.get("ssl") == "kemar"]
    if kemar:
        print("\nHeard through a measured head (KEMAR HRTF; slab-made stand-ins, not recordings; static at "
              "2 m; turn-toward over every clip; data's rule: the turn share the synthetic reaction table "
              "gives that situation)\n")
        print("| model | steps | seeds | clips | turn-toward | turn-away | mean abs yaw (deg) | data's rule |")
        print("|---|---|---|---|---|---|---|---|")
        for g in kemar:
            parts = [("all", g)] + [(f"{s}", m) for s, m in (g.get("by_sound") or {}).items()] \
                + [(f"+-{a} deg", m) for a, m in (g.get("by_azimuth") or {}).items()]
            for label, m in parts:
                print(f"| {g['model']} {label} | {g['sample_steps']} | {len(g['train_seeds'])} | "
                      f"{_clips(m.get('clips'))} | {cell(m.get('turn_toward'))} | {cell(m.get('turn_away'))} | "
                      f"{cell(m.get('mean_abs_yaw_deg'), 1)} | {cell(m.get('data_turn_share'))} |")
    evals = [g for g in grouped if "eval" in g]
    if evals:
        print("\nEmbedding metrics (reference rows: mean ± 95% CI over their draws; the model: over its "
              "repeats for one seed, else the mean over seeds ± the seeds' 95% t-interval)\n")
        print("| model | row | FID | R@1 | R@3 | Diversity |")
        print("|---|---|---|---|---|---|")
        for g in evals:
            for method, m in g["eval"].items():
                def emb(k, m=m, method=method):
                    if k not in m:
                        return "-"
                    mean, ci = m[k]["mean"], m[k]["ci"]
                    if method == "model" and mean["n"] >= 2:
                        return cell(mean, 3)
                    return f"{mean['mean']:.3f} ± {ci['mean']:.3f}"
                name = (f"{g['model']} ({g['sample_steps']} steps, {g.get('eval_ssl', 'gt')} mode)"
                        if method == "model" else method)
                print(f"| {g['model']} | {name} | {emb('FID')} | {emb('R@1')} | {emb('R@3')} | {emb('Diversity')} |")
    print("\nInputs: " + "; ".join(f"{mode}: {hands(mode)}" for mode in SSL_MODES)
          + ("; ears only: " + hands("heard", True) if getattr(args, "ears_only", False) else "")
          + ("; kemar: " + KEMAR_HANDS if getattr(args, "kemar", False) else "") + ".")
    print("\nPhases (s): " + ", ".join(f"{k} {v:.0f}" for k, v in phases.items()))


if __name__ == "__main__":
    sys.exit(main())
