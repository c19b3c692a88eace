"""Where the time of ``mospa eval`` goes: sampling, encoding, metrics.

    python benchmarks/eval.py [--sequences 60] [--repeats 5] [--steps 4] [--out runs/bench-eval]

Trains nothing heavy: a demo-size model for one epoch and the demo evaluator (both cached in
--out), then evaluates the built-in synthetic test split and prints a table of seconds per
stage, per repeat and per clip.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--out", default="runs/bench-eval")
    args = ap.parse_args()

    from mospa.config import compose
    from mospa.data.datamodule import SAMDataModule
    from mospa.evaluation.protocol import ensure_evaluator, evaluate
    from mospa.generation.sample import load_checkpoint
    from mospa.training.run import train

    out = Path(args.out).resolve()
    cfg = compose([
        "experiment=demo", f"data.synth.dir={out / 'data'}", f"data.synth.sequences={args.sequences}",
        f"run.dir={out / 'train'}", "trainer.max_epochs=1", "logger.wandb.enabled=false", "train.resume=last",
        f"eval.repeats={args.repeats}", f"eval.steps={args.steps}",
    ])
    dm = SAMDataModule(cfg.data, cfg.body)
    ckpt = out / "train" / "checkpoints" / "last.ckpt"
    if not ckpt.is_file():
        train(cfg, datamodule=dm)
    dm.prepare_data()
    dm.setup("test")
    evaluator, edm = ensure_evaluator(cfg, dm)
    module = load_checkpoint(ckpt)
    t0 = time.perf_counter()
    res = evaluate(module, dm, evaluator, cfg, out / "eval", progress=False, evaluator_dm=edm)
    wall = time.perf_counter() - t0
    sec = res["seconds"]
    n, r = res["clips"], res["repeats"]
    print(f"\nmospa eval on {n} synthetic test clips, {r} repeats, {res['sampling']}\n")
    print("| stage | seconds | per repeat | share |\n|---|---|---|---|")
    total = sec["total"]
    for k in ("sampling", "encoding", "metrics"):
        print(f"| {k} | {sec[k]:.2f} | {sec[k] / r:.2f} | {100 * sec[k] / total:.0f}% |")
    other = total - sum(sec[k] for k in ("sampling", "encoding", "metrics"))
    print(f"| other | {other:.2f} | {other / r:.2f} | {100 * other / total:.0f}% |")
    print(f"| total | {total:.2f} | {total / r:.2f} | 100% |")
    print(f"\nwall {wall:.1f} s; sampling {sec['sampling'] / (r * n + n):.3f} s per clip (incl. the swap pass)")


if __name__ == "__main__":
    main()
