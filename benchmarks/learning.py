"""Learning benchmark: does a model trained here turn toward the sound on clips it never saw?

    python benchmarks/learning.py [--seed 4242] [--sequences 300] [--steps 495 | --minutes M]
        [--models mospa,edge] [--sample-steps 4,50] [--ssl gt,world,heard] [--ears-only] [--repeats 3]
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
4. **eval**: at the first sampler setting, `mospa eval`'s table with the Real motion, Random
   training motion and Mean pose rows (FID, R-precision, Diversity with 95% intervals over
   ``--repeats``; the reference rows over ``--reference-repeats`` draws, default 30: they cost
   no sampling, and at 10 draws the Random row's interval was 3.91 +/- 1.81 on the seed-4242
   set, about as wide as the gap to a model's FID), with an evaluator trained once on this
   set's train + val splits.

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


def _fmt(x, nd=2):
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int,)):
        return str(x)
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{nd}f}"


def compose_for(model: str, args, extra: list[str]):
    from mospa.config import compose

    over = ["experiment=demo"] + [o for o in extra if o.startswith("experiment=")]
    over += [f"model={model}", f"data.synth.dir={args.data}", f"data.synth.sequences={args.sequences}",
             f"data.synth.seed={args.seed}", f"run.dir={args.out / ('run_' + model)}",
             "logger.wandb.enabled=false", "train.sample_clips=0", "run.seed=0"]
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


def spatial_extra(module, dm, motion: torch.Tensor, test: dict) -> dict:
    """Approach/avoid agreement and APD against the real APD (FK joints)."""
    from mospa.evaluation.behaviour import fk_joints
    from mospa.evaluation.metrics import APD, ApproachAgreement
    from mospa.evaluation.metrics.spatial import ssl_to_world

    joints, gt = fk_joints(motion), fk_joints(test["motion"])
    src = ssl_to_world(test["ssl"].double(), test["motion"].double())
    aa = ApproachAgreement()
    aa.update(joints, gt, src)
    apd, apd_real = APD(), APD()
    apd.update(joints)
    apd_real.update(gt)
    a, r = float(next(iter(apd.compute().values()))), float(next(iter(apd_real.compute().values())))
    return {"approach_accuracy": float(aa.compute()["approach_accuracy"]), "apd": a, "apd_real": r,
            "apd_ratio": a / r if r > 0 else math.nan}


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
    p.add_argument("--guidance", type=float, default=None,
                   help="classifier-free guidance scale at sampling, every mode (default: the run's "
                        "diffusion.guidance); with --reuse, one trained model scored at several scales")
    p.add_argument("--hop", type=int, default=None,
                   help="world / heard mode's hop in frames (default: the run's sample.hop)")
    args, extra = p.parse_known_args(argv)
    args.out = args.out.resolve()
    args.data = (args.data or args.out / f"data-{args.seed}-{args.sequences}").resolve()
    torch.set_num_threads(max(1, torch.get_num_threads()))

    from mospa.evaluation.behaviour import reaction_eval, stack_test
    from mospa.data.datamodule import SAMDataModule, ensure_synthetic
    from mospa.generation.sample import load_checkpoint
    from mospa.training.run import train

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
    evaluator = edm = None
    for model in models:
        cfg = compose_for(model, args, extra)
        t = time.perf_counter()
        run_dir = Path(cfg.run.dir)
        if not (args.reuse and (run_dir / "checkpoints" / "last.ckpt").is_file()):
            run_dir = train(cfg, datamodule=SAMDataModule(cfg.data, cfg.body))
        phases[f"train {model}"] = time.perf_counter() - t
        module = load_checkpoint(run_dir / "checkpoints" / "last.ckpt")
        module.eval()
        if args.guidance is not None:
            module.cfg.diffusion.guidance = float(args.guidance)
            module.guidance_keys(args.guidance)  # refuses a scale the run was not trained for, now
        if args.hop is not None:
            module.cfg.sample.hop = int(args.hop)
        steps_done = int(module.global_step) if hasattr(module, "global_step") else None
        for k, st in enumerate(sample_steps):
            if st > int(module.cfg.diffusion.steps):
                continue
            t = time.perf_counter()
            r = reaction_eval(module, dm, steps=st, seed=args.seed, test=test)
            r.update(spatial_extra(module, dm, r.pop("motion"), test))
            phases[f"react {model} {st} steps"] = time.perf_counter() - t
            row = {"model": model, "ssl": "gt", "input": INPUTS["gt"], "hands": hands("gt"), "sample_steps": st,
                   "train_seconds": round(phases[f"train {model}"], 1), "run_dir": str(run_dir),
                   **{k2: v for k2, v in r.items()}}
            if k == 0 and not args.no_eval:
                t = time.perf_counter()
                from mospa.evaluation.protocol import ensure_evaluator, evaluate

                if evaluator is None:
                    evaluator, edm = ensure_evaluator(cfg0, dm)
                    phases["evaluator"] = time.perf_counter() - t
                    t = time.perf_counter()
                ecfg = module.cfg.copy()
                ecfg.eval.repeats = args.repeats
                ecfg.eval.reference_repeats = args.reference_repeats
                ecfg.eval.steps = st
                ecfg.eval.swap_test = False
                res = evaluate(module, dm, evaluator, ecfg, run_dir / f"eval-{st}", progress=False, evaluator_dm=edm)
                row["eval"] = {r_["method"]: {m: v for m, v in r_["metrics"].items()
                                              if m in ("FID", "R@1", "R@3", "Diversity", "APD")}
                               for r_ in res["rows"]}
                phases[f"eval {model} {st} steps"] = time.perf_counter() - t
            results.append(row)
            if k == 0 and "world" in modes:
                from mospa.generation.world import Hops

                t = time.perf_counter()
                w = reaction_eval(module, dm, steps=st, seed=args.seed, test=test, ssl="world",
                                  hops=Hops.from_cfg(module.cfg))
                w.update(spatial_extra(module, dm, w.pop("motion"), test))
                phases[f"react {model} {st} steps world"] = time.perf_counter() - t
                results.append({"model": model, "ssl": "world", "input": INPUTS["world"], "hands": hands("world"),
                                "sample_steps": st, "run_dir": str(run_dir), **w})
                print(f"[{model} {st} steps world] " + json.dumps(
                    {k2: v for k2, v in results[-1].items() if k2 != "per_genre"}, default=str), flush=True)
            if k == 0 and "heard" in modes:
                results.append(heard_row(module, dm, test, args, model, st, run_dir, phases))
            if "gt" not in modes:
                results.remove(row)
            print(f"[{model} {st} steps] " + json.dumps({k2: v for k2, v in row.items() if k2 not in ("eval", "per_genre")},
                                                        default=str), flush=True)
        if args.ears_only:
            results.append(ears_only_row(model, args, extra, dm, test, sample_steps, phases))
    print_table(results, args, phases)
    args.out.mkdir(parents=True, exist_ok=True)
    out = {"seed": args.seed, "sequences": args.sequences, "steps": args.steps, "minutes": args.minutes,
           "overrides": extra, "guidance": args.guidance, "hop": args.hop, "phases_s": {k: round(v, 1) for k, v in phases.items()}, "results": results}
    (args.out / "learning.json").write_text(json.dumps(out, indent=2, default=str))
    print(f"\nJSON: {args.out / 'learning.json'}")
    return 0


def heard_row(module, dm, test: dict, args, model: str, st: int, run_dir: Path, phases: dict,
              ears_only: bool = False) -> dict:
    """The heard-mode reaction row of one model at ``st`` sampler steps."""
    from mospa.evaluation.protocol import heard_reaction_eval
    from mospa.generation.world import Hops

    name = f"{model}{' ears-only' if ears_only else ''} {st} steps heard"
    t = time.perf_counter()
    h = heard_reaction_eval(module, dm, steps=st, seed=args.seed, test=test, hops=Hops.from_cfg(module.cfg))
    h.update(spatial_extra(module, dm, h.pop("motion"), test))
    phases[f"react {name}"] = time.perf_counter() - t
    row = {"model": model + (" (ears only)" if ears_only else ""), "ssl": "heard",
           "input": INPUTS["ears-only" if ears_only else "heard"], "sample_steps": st, "run_dir": str(run_dir),
           **h, "hands": hands("heard", ears_only)}
    print(f"[{name}] " + json.dumps({k2: v for k2, v in row.items() if k2 != "per_genre"}, default=str), flush=True)
    return row


def ears_only_row(model: str, args, extra: list[str], dm, test: dict, sample_steps: list[int], phases: dict) -> dict:
    """Train ``model``'s recipe with the SSL always dropped and score it in heard mode."""
    from mospa.data.datamodule import SAMDataModule
    from mospa.generation.sample import load_checkpoint
    from mospa.training.run import train

    base = compose_for(model, args, extra)
    over = extra + ears_only_overrides(base) + [f"run.dir={args.out / ('run_' + model + '_ears_only')}"]
    cfg = compose_for(model, args, over)
    t = time.perf_counter()
    run_dir = Path(cfg.run.dir)
    if not (args.reuse and (run_dir / "checkpoints" / "last.ckpt").is_file()):
        run_dir = train(cfg, datamodule=SAMDataModule(cfg.data, cfg.body))
    phases[f"train {model} ears-only"] = time.perf_counter() - t
    module = ssl_always_dropped(load_checkpoint(run_dir / "checkpoints" / "last.ckpt").eval())
    st = next((s for s in sample_steps if s <= int(module.cfg.diffusion.steps)), int(module.cfg.diffusion.sample_steps))
    row = heard_row(module, dm, test, args, model, st, run_dir, phases, ears_only=True)
    row["train_seconds"] = round(phases[f"train {model} ears-only"], 1)
    row["overrides"] = ears_only_overrides(base)
    return row


def print_table(results: list[dict], args, phases: dict) -> None:
    print(f"\nLearning benchmark: synthetic seed {args.seed}, {args.sequences} sequences, "
          f"{'%s min' % args.minutes if args.minutes else '%d steps' % args.steps} per model\n")
    cols = ["model", "ssl", "input", "steps", "turn-toward", "GT", "agreement", "yaw ratio", "swap mirror", "approach acc",
            "APD/real", "max root m/s", "speed order", "latency order"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in results:
        print("| " + " | ".join([
            r["model"], r.get("ssl", "gt"), r.get("input", INPUTS[r.get("ssl", "gt")]), str(r["sample_steps"]), _fmt(r["turn_toward"]), _fmt(r["gt_turn_toward"]),
            _fmt(r.get("turn_agreement")), _fmt(r["yaw_ratio"]), _fmt(r.get("swap_mirror")), _fmt(r["approach_accuracy"]), _fmt(r["apd_ratio"]),
            _fmt(r["max_root_speed_mps"], 1), _fmt(r.get("speed_ordered")), _fmt(r.get("latency_ordered")),
        ]) + " |")
    evals = [r for r in results if "eval" in r]
    if evals:
        print("\nEmbedding metrics (mean ± 95% CI over repeats)\n")
        print("| model | row | FID | R@1 | R@3 | Diversity |")
        print("|---|---|---|---|---|---|")
        for r in evals:
            for method, m in r["eval"].items():
                cell = lambda k: (f"{m[k]['mean']:.3f} ± {m[k]['ci']:.3f}" if k in m else "-")  # noqa: E731
                name = f"{r['model']} ({r['sample_steps']} steps)" if method == "model" else method
                print(f"| {r['model']} | {name} | {cell('FID')} | {cell('R@1')} | {cell('R@3')} | {cell('Diversity')} |")
    print("\nInputs: " + "; ".join(f"{mode}: {hands(mode)}" for mode in SSL_MODES)
          + ("; ears only: " + hands("heard", True) if getattr(args, "ears_only", False) else "") + ".")
    print("\nPhases (s): " + ", ".join(f"{k} {v:.0f}" for k, v in phases.items()))


if __name__ == "__main__":
    sys.exit(main())
