"""The five methods side by side: parameters, training-step throughput and sampling time.

    python benchmarks/baselines.py [--size demo|paper] [--batch B] [--steps N]

Every method is built from its own model file at the chosen size (``experiment=demo`` or
``experiment=paper``) and trained for N steps of its own loss on the same in-memory batches
(random conditions, FK-consistent motion of the real shapes) with its own optimiser; a
multi-stage method is timed in each of its stages. Then the time to generate one 8-s clip
with each method's own sampler (``diffusion.sample_steps`` of the chosen experiment: 4 in the
demo, the methods' own in the paper). Ratios are against MOSPA, measured in the same run.
"""

from __future__ import annotations

import argparse
import time

import torch

METHODS = ("mospa", "edge", "popdg", "lodge", "bailando")


def batches(n: int, batch: int, audio_dim: int, seed: int = 0) -> list[dict]:
    from mospa.body.rotations import axis_angle_to_matrix
    from mospa.body.skeleton import Skeleton
    from mospa.data.motion import vector_from_rotations

    g = torch.Generator().manual_seed(seed)
    sk = Skeleton.default()
    out = []
    for i in range(n):
        aa = torch.cumsum(torch.randn(batch, 240, 25, 3, generator=g) * 0.02, dim=1)
        trans = torch.cumsum(torch.randn(batch, 240, 3, generator=g) * 0.01, dim=1)
        out.append({
            "audio": torch.randn(batch, 240, audio_dim, generator=g),
            "ssl": torch.randn(batch, 240, 3, generator=g),
            "genre": torch.randint(0, 3, (batch,), generator=g),
            "motion": vector_from_rotations(axis_angle_to_matrix(aa), trans, sk),
            "id": [f"b{i}c{j}" for j in range(batch)],
            "start": torch.zeros(batch, dtype=torch.long),
        })
    return out


def build(name: str, size: str, audio_dim: int, data: list[dict]):
    from mospa.config import compose
    from mospa.training.registry import build_module

    cfg = compose([f"experiment={size}", f"model={name}", "logger.wandb.enabled=false"])
    module = build_module(cfg, audio_dim=audio_dim)
    if hasattr(module, "prepare_from_data"):
        module.prepare_from_data(torch.cat([b["motion"] for b in data]))
    return module, cfg


def time_steps(module, cfg, data, steps: int, stage: str | None) -> float:
    """Seconds per step (after 2 warm-up steps) of the module's own loss and optimiser."""
    from mospa.training.optim import build_optimizer

    module.train()
    if stage is None:
        params, losses = list(module.net.parameters()), lambda b: module._losses(module.net, b)[0]
    else:
        params = module.stage_parameters(stage)
        weights = module.loss_weights(0)

        def losses(b):
            terms = module.stage_losses(stage, b, train=True)
            return sum(weights.get(k, 0.0) * v for k, v in terms.items() if weights.get(k, 0.0) > 0)

    opt = build_optimizer(params, cfg.optim)
    t0 = 0.0
    for i in range(steps + 2):
        if i == 2:
            t0 = time.perf_counter()
        loss = losses(data[i % len(data)])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return (time.perf_counter() - t0) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", choices=["demo", "paper"], default="demo")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--methods", default=",".join(METHODS))
    args = ap.parse_args()
    torch.manual_seed(0)
    from mospa.baselines.base import BaselineModule
    from mospa.config import compose
    from mospa.data.audio import feature_dims

    audio_dim = feature_dims(list(compose([f"experiment={args.size}"]).data.feature_parts))
    data = batches(3, args.batch, audio_dim)
    rows = []
    for name in args.methods.split(","):
        module, cfg = build(name, args.size, audio_dim, data)
        params = sum(p.numel() for p in module.net.parameters())
        stages = list(module.STAGES) if isinstance(module, BaselineModule) else [None]
        per_stage = {s: time_steps(module, cfg, data, args.steps, s) for s in stages}
        module.eval()
        cond = {k: v[:1] for k, v in data[0].items() if k in ("audio", "ssl", "genre")}
        t0 = time.perf_counter()
        with torch.no_grad():
            out = module.generate(cond, generator=torch.Generator().manual_seed(0))
        gen = time.perf_counter() - t0
        assert out.shape == (1, 240, 300) and torch.isfinite(out).all(), name
        sampler = "greedy tokens" if name == "bailando" else f"{cfg.diffusion.sampler} {cfg.diffusion.sample_steps}"
        rows.append((name, params, per_stage, gen, sampler))

    base = rows[0][2][None] if rows and rows[0][0] == "mospa" else None
    print(f"\nModel size '{args.size}', audio {audio_dim}-d, batch {args.batch}, {args.steps} timed steps, "
          f"{torch.get_num_threads()} threads\n")
    print("| method | parameters | stage | s / step | samples/s | step time vs MOSPA | 8-s clip s | sampler |")
    print("|---|---|---|---|---|---|---|---|")
    for name, params, per_stage, gen, sampler in rows:
        for i, (stage, sec) in enumerate(per_stage.items()):
            ratio = f"{sec / base:.2f}x" if base else ""
            first = i == 0
            print(f"| {name if first else ''} | {f'{params / 1e6:.1f} M' if first else ''} | {stage or '-'} | "
                  f"{sec:.3f} | {args.batch / sec:.2f} | {ratio} | {f'{gen:.2f}' if first else ''} | "
                  f"{sampler if first else ''} |")


if __name__ == "__main__":
    main()
