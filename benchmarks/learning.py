"""Learning benchmark: does a model trained here turn toward the sound on clips it never saw?

    python benchmarks/learning.py [--seed 4242] [--sequences 300] [--steps 495 | --minutes M]
        [--models mospa,edge] [--sample-steps 4,50] [--ssl gt,world] [--repeats 3]
        [--reference-repeats 30] [--out DIR] [key=value ...]

1. **data**: a synthetic set made with ``--seed`` (default 4242, a seed no test uses) of
   ``--sequences`` sequences (8:1:1 split), and its feature cache;
2. **train**: each model of ``--models`` with ``experiment=demo`` (or the experiment named in
   the overrides) for ``--steps`` optimiser steps or ``--minutes`` of wall clock
   (`trainer.max_time`), through the platform's own `mospa.training.run.train`;
3. **react**: its last checkpoint samples every test clip (and its mirror, ears swapped and SSL
   mirrored) at each of ``--sample-steps``: turn-toward rate, yaw ratio, swap mirror,
   approach/avoid agreement, APD / real APD, fastest root, and per genre the speed and the
   reaction latency (`mospa.behaviour`, `mospa.metrics.reaction`); with ``--ssl`` world (the
   default gt,world), at the first setting also with the source placed in the world and the
   loop closed by the model (`mospa.world`; no ground-truth track given);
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


def spatial_extra(module, dm, motion: torch.Tensor, test: dict) -> dict:
    """Approach/avoid agreement and APD against the real APD (FK joints)."""
    from mospa.behaviour import fk_joints
    from mospa.metrics import APD, ApproachAgreement
    from mospa.metrics.spatial import ssl_to_world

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
    p.add_argument("--ssl", default="gt,world",
                   help="comma-separated SSL modes: gt (the ground-truth local track, the paper's) and world (the "
                        "source placed in the world, the model closing the loop; at the first sampler setting)")
    args, extra = p.parse_known_args(argv)
    args.out = args.out.resolve()
    args.data = (args.data or args.out / f"data-{args.seed}-{args.sequences}").resolve()
    torch.set_num_threads(max(1, torch.get_num_threads()))

    from mospa.behaviour import reaction_eval, stack_test
    from mospa.data.datamodule import SAMDataModule, ensure_synthetic
    from mospa.sampling import load_checkpoint
    from mospa.training.run import train

    phases: dict[str, float] = {}
    results = []
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    sample_steps = [int(s) for s in args.sample_steps.split(",") if s.strip()]
    modes = [m.strip() for m in args.ssl.split(",") if m.strip()]
    if not set(modes) <= {"gt", "world"} or not modes:
        p.error(f"--ssl takes gt and/or world, got {args.ssl!r}")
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
        steps_done = int(module.global_step) if hasattr(module, "global_step") else None
        for k, st in enumerate(sample_steps):
            if st > int(module.cfg.diffusion.steps):
                continue
            t = time.perf_counter()
            r = reaction_eval(module, dm, steps=st, seed=args.seed, test=test)
            r.update(spatial_extra(module, dm, r.pop("motion"), test))
            phases[f"react {model} {st} steps"] = time.perf_counter() - t
            row = {"model": model, "ssl": "gt", "sample_steps": st, "train_seconds": round(phases[f"train {model}"], 1),
                   "run_dir": str(run_dir), **{k2: v for k2, v in r.items()}}
            if k == 0 and not args.no_eval:
                t = time.perf_counter()
                from mospa.evaluation import ensure_evaluator, evaluate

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
                from mospa.world import Hops

                t = time.perf_counter()
                w = reaction_eval(module, dm, steps=st, seed=args.seed, test=test, ssl="world",
                                  hops=Hops.from_cfg(module.cfg))
                w.update(spatial_extra(module, dm, w.pop("motion"), test))
                phases[f"react {model} {st} steps world"] = time.perf_counter() - t
                results.append({"model": model, "ssl": "world", "sample_steps": st, "run_dir": str(run_dir), **w})
                print(f"[{model} {st} steps world] " + json.dumps(
                    {k2: v for k2, v in results[-1].items() if k2 != "per_genre"}, default=str), flush=True)
            if "gt" not in modes:
                results.remove(row)
            print(f"[{model} {st} steps] " + json.dumps({k2: v for k2, v in row.items() if k2 not in ("eval", "per_genre")},
                                                        default=str), flush=True)
    print_table(results, args, phases)
    args.out.mkdir(parents=True, exist_ok=True)
    out = {"seed": args.seed, "sequences": args.sequences, "steps": args.steps, "minutes": args.minutes,
           "overrides": extra, "phases_s": {k: round(v, 1) for k, v in phases.items()}, "results": results}
    (args.out / "learning.json").write_text(json.dumps(out, indent=2, default=str))
    print(f"\nJSON: {args.out / 'learning.json'}")
    return 0


def print_table(results: list[dict], args, phases: dict) -> None:
    print(f"\nLearning benchmark: synthetic seed {args.seed}, {args.sequences} sequences, "
          f"{'%s min' % args.minutes if args.minutes else '%d steps' % args.steps} per model\n")
    cols = ["model", "ssl", "steps", "turn-toward", "GT", "agreement", "yaw ratio", "swap mirror", "approach acc",
            "APD/real", "max root m/s", "speed order", "latency order"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in results:
        print("| " + " | ".join([
            r["model"], r.get("ssl", "gt"), str(r["sample_steps"]), _fmt(r["turn_toward"]), _fmt(r["gt_turn_toward"]),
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
    print("\nPhases (s): " + ", ".join(f"{k} {v:.0f}" for k, v in phases.items()))


if __name__ == "__main__":
    sys.exit(main())
