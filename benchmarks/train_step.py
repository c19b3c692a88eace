"""Training-step throughput: Lightning against a plain PyTorch loop, and sampling speed.

    python benchmarks/train_step.py [--size demo|paper] [--batch B] [--steps N]

Both loops run the same MotionDiffusionModule loss on the same in-memory batches (random
conditions and motion of the real shapes), with the same optimizer and EMA update, so the
difference is what Lightning's loop costs. Then the time to sample 8 s of motion at 1000, 100
and 4 steps, as a real-time factor (seconds of motion per second of compute).
"""

from __future__ import annotations

import argparse
import time

import torch


def make_module(size: str, audio_dim: int):
    from mospa.config import compose
    from mospa.training.module import MotionDiffusionModule

    over = ["experiment=paper"] if size == "paper" else ["experiment=demo"]
    cfg = compose(over + ["logger.wandb.enabled=false"])
    return MotionDiffusionModule(cfg, audio_dim=audio_dim), cfg


class Batches(torch.utils.data.Dataset):
    def __init__(self, n: int, batch: int, audio_dim: int, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        self.items = [
            {
                "audio": torch.randn(batch, 240, audio_dim, generator=g),
                "ssl": torch.randn(batch, 240, 3, generator=g),
                "genre": torch.randint(0, 3, (batch,), generator=g),
                "motion": 0.1 * torch.randn(batch, 240, 300, generator=g),
            }
            for _ in range(n)
        ]

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


def plain_loop(module, data, steps: int) -> float:
    opt = torch.optim.AdamW(module.net.parameters(), lr=1e-4)
    module.train()
    t0 = None
    for i in range(steps + 2):
        if i == 2:
            t0 = time.perf_counter()
        batch = data[i % len(data)]
        loss = module._losses(module.net, batch)[0]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        module.ema.update(module.net)
    return time.perf_counter() - t0


def lightning_loop(module, data, steps: int) -> float:
    import lightning as L

    class Timer(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            if trainer.global_step == 2:
                self.t0 = time.perf_counter()

        def on_train_end(self, trainer, pl_module):
            self.t1 = time.perf_counter()

    timer = Timer()
    loader = torch.utils.data.DataLoader(data, batch_size=None, shuffle=False)
    trainer = L.Trainer(
        accelerator="cpu", devices=1, max_steps=steps + 2, logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0, num_sanity_val_steps=0,
        callbacks=[timer],
    )
    trainer.fit(module, train_dataloaders=loader)
    return timer.t1 - timer.t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", choices=["demo", "paper"], default="demo")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--sample-steps", default="1000,100,4")
    args = ap.parse_args()
    torch.manual_seed(0)
    from mospa.data.audio import feature_dims

    _, cfg = make_module(args.size, 1)
    audio_dim = feature_dims(list(cfg.data.feature_parts))
    data = Batches(4, args.batch, audio_dim)
    rows = []
    m1, _ = make_module(args.size, audio_dim)
    m2, _ = make_module(args.size, audio_dim)
    m2.load_state_dict(m1.state_dict())
    t_plain = plain_loop(m1, data, args.steps)
    t_light = lightning_loop(m2, data, args.steps)
    n = args.steps * args.batch
    rows.append(("plain PyTorch loop", n / t_plain, 1.0))
    rows.append(("Lightning fit", n / t_light, t_light / t_plain))
    print(f"\nTraining step, model size '{args.size}', batch {args.batch}, {args.steps} timed steps, "
          f"{torch.get_num_threads()} threads\n")
    print("| loop | samples/s | time vs plain |\n|---|---|---|")
    for name, sps, ratio in rows:
        print(f"| {name} | {sps:.2f} | {ratio:.3f}x |")

    m1.eval()
    batch = {k: v[:1] for k, v in data[0].items()}
    print(f"\nSampling one 8-s clip (240 frames), model size '{args.size}'\n")
    print("| steps | seconds | real-time factor |\n|---|---|---|")
    for s in [int(x) for x in args.sample_steps.split(",")]:
        t0 = time.perf_counter()
        m1.generate(batch, generator=torch.Generator().manual_seed(0), steps=s)
        dt = time.perf_counter() - t0
        print(f"| {s} | {dt:.2f} | {8.0 / dt:.2f}x |")


if __name__ == "__main__":
    main()
