"""Training-step throughput: the denoiser's encoder implementations, Lightning against a plain
loop, and sampling speed.

    python benchmarks/train_step.py [--size demo,demo_filed,paper] [--batch-demo 16] [--batch-paper 8]
        [--steps 2] [--rounds 3] [--variants torch,fused,fused_attn0] [--profile]
        [--sections impl,lightning,sampling]

Implementations (the main table). Every variant trains a copy of the same weights on the same
in-memory batches (random conditions and motion of the real shapes) with the full training
step: MotionDiffusionModule's loss (noise, forward, losses with FK), backward, AdamW, EMA.
The variants run interleaved, `--rounds` times `--steps` timed steps each, every round after
one untimed step (so each variant runs in its own steady state, not in the heap the variant
before it left), and the table gives the median over rounds, so a busy shared machine slows
them alike:
- torch: `nn.TransformerEncoder` (model.impl=torch) and the joint-by-joint FK, the code as
  issue 12 found it: the reference and the ratio's 1.0;
- fused: `mospa.models.transformer` (model.impl=fused, the default), the same function;
- fused_attn0: fused with model.attn_dropout=0 (the fused attention kernel in training; a
  different function: no dropout on the attention weights);
- fused_bf16: fused under CPU bf16 autocast (a different precision);
- fused_compile: fused with the network under torch.compile (compile time reported apart);
- fused_motion_only: fused with model.condition_tokens=false (the T motion tokens alone, every
  condition added to them; a different network with the same parameters);
- fused_stride4: fused with model.condition_stride=4 (the audio and SSL tokens pooled over 4
  frames).
--profile prints torch.profiler's top operators of one step of each variant.

Section lightning: the same loss through Lightning's fit against the plain loop (what
Lightning costs), at the first size. Section sampling: the time to sample 8 s of motion at
1000, 100 and 4 steps, as a real-time factor, at the first size.

Sizes (--size): demo (experiment=demo as it is), demo_filed (the demo's network as issue 12
was filed: post-norm, dropout 0.1 on the attention weights too), paper (experiment=paper).

Measured (issue 12 item 3; 2 AMD EPYC cores, AVX2, torch 2.13 CPU, MKL, about 110 GFLOP/s
sgemm on 2 threads; the machine otherwise idle; `python benchmarks/train_step.py`):

| size | batch | impl | samples/s | ratio |
|---|---|---|---|---|
| demo | 16 | torch (the code as filed) | 20.7 | 1.00x |
| demo | 16 | fused (same function) | 30.7 | 1.48x |
| demo_filed | 16 | torch (the code as filed) | 7.26 | 1.00x |
| demo_filed | 16 | fused (same function) | 22.8 | **3.14x** |
| demo_filed | 16 | fused_attn0 (no attention dropout) | 29.8 | 4.10x |
| paper | 8 | torch (the code as filed) | 1.02 | 1.00x |
| paper | 8 | fused (same function) | 2.08 | **2.04x** |

The machine's speed drifts by up to 30% within a day (the same run earlier gave demo_filed
6.07 -> 18.1, 2.98x, and paper 1.92x); the ratio, measured interleaved, moves less: four runs
of demo_filed on one day gave 2.93x, 2.98x, 3.06x and 3.14x.

What "fused" does, all the same function as the reference:
- attention through the fused CPU kernel where there is no attention dropout, and a chunked
  dropout attention with a fast mask where there is (`mospa.models.transformer`; it removed
  `bernoulli_`, 28-40% of the demo step);
- the dropout attention saves its maps one tensor per chunk of heads: a tensor over 32 MB
  comes from a fresh mmap on every allocation (glibc's largest heap block), and the page
  faults of the demo's two 133 MB maps per layer cost more than writing them (2.82x -> about
  3x at demo_filed size);
- the last layer computes the T motion tokens only (`Encoder(x, last=T)`): nothing reads the
  other 2T + 2 tokens' outputs (1.06x -> 1.48x at demo size, 1.54x -> 1.92x at paper size,
  measured beside another job);
- FK one tree level at a time (`Skeleton.fk_matrices`, 8 dependent steps instead of 24; the
  reference variant runs the joint-by-joint loop as filed): about a third of FK's CPU time.

Where it stops: the demo recipe as it is already trains without attention dropout (a learning
choice, docs/learning.md), so its reference takes the fused kernel too, and the step is then
mostly that kernel (about 60% of it at head dim 32: ~30 GFLOP of attention per step). With
attention dropout (demo_filed) the attention's six batched products run at about 38 GFLOP/s
(two of them have an inner dimension of 32) and the mask draw is about 6% of the step. At
paper size the Linear layers run at about the machine's sgemm rate and are about half the
step. Going by the demo's real training, as filed against now (different functions: the recipe
changed for learning), 6.35 -> 24.5 samples/s was 3.9x on the previous day's machine.
fused_bf16 ran 0.3x (no bf16 matrix units on this CPU) and fused_compile 1.0x after a 36-s
first step (demo, last measured before these changes). In the same run Lightning's fit took
1.06x the plain loop's time over 4 steps (a short run: read it as "Lightning costs little"),
and sampling 8 s at demo size took 14.5 s at 1000 steps, 1.3 s at 100 and 0.05 s at 4.

Shorter sequences (`--size demo --variants fused,fused_motion_only,fused_stride4 --sections
impl --rounds 3 --steps 3`, one thread, idle, 46.4 GFLOP/s sgemm; session 30): 15.3, 33.9
(2.22x) and 26.1 (1.71x) samples/s. Both learn the heard-mode turn less (docs/heard.md).
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time

import torch

VARIANTS = {
    "torch": ("nn.TransformerEncoder, joint-by-joint FK (the code as filed)", {"model.impl": "torch"}),
    "fused": ("same function", {}),
    "fused_attn0": ("attn_dropout=0 (no attention dropout)", {"model.attn_dropout": 0.0}),
    "fused_bf16": ("bf16 autocast", {}),
    "fused_compile": ("torch.compile(net)", {}),
    # Shorter token sequences (a different network, the same parameters): the motion tokens
    # alone, the conditions only added to them; or the audio and SSL tokens pooled over 4 frames.
    "fused_motion_only": ("condition_tokens=false (T tokens, not 3T + 2)", {"model.condition_tokens": False}),
    "fused_stride4": ("condition_stride=4 (T + T/2 + 2 tokens)", {"model.condition_stride": 4}),
}


# --size choices: the experiment and the overrides on it.
SIZES = {
    "demo": ("experiment=demo", {}),
    # The demo's network as issue 12 was filed: post-norm, dropout 0.1 everywhere (attention
    # weights included), no condition added to the motion tokens (docs/learning.md's old recipe).
    "demo_filed": ("experiment=demo", {"model.norm_first": False, "model.dropout": 0.1,
                                       "model.attn_dropout": None, "model.add_to_motion": []}),
    "paper": ("experiment=paper", {}),
}


def make_module(size: str, audio_dim: int, overrides: dict | None = None):
    from mospa.config import compose
    from mospa.training.module import MotionDiffusionModule

    if size not in SIZES:
        raise SystemExit(f"unknown size {size!r}; known: {', '.join(SIZES)}")
    experiment, recipe = SIZES[size]
    cfg = compose([experiment, "logger.wandb.enabled=false"])
    for key, value in {**recipe, **(overrides or {})}.items():
        section, name = key.split(".")
        cfg[section][name] = value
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


def serial_skeleton(skeleton):
    """The skeleton with FK as issue 12 found it (the reference variant's): one joint at a
    time, 24 dependent steps, where `Skeleton.fk_matrices` now runs one tree level at a time."""
    from mospa.body.skeleton import Skeleton

    class SerialFK(Skeleton):
        def fk_matrices(self, rotmats, trans, return_global=False):
            trans = self._check_trans(trans, rotmats, rotmats.shape[:-3], "fk_matrices")
            lead = torch.broadcast_shapes(rotmats.shape[:-3], trans.shape[:-1])
            rotmats = rotmats.expand(*lead, 25, 3, 3)
            trans = trans.expand(*lead, 3)
            _, offsets = self._tensors_like(rotmats)
            inner = {p for p in self.parents if p >= 0}  # leaves need no global rotation
            glob = [rotmats[..., 0, :, :]] + [None] * 24
            pos = [offsets[0] + trans]
            for j in range(1, 25):
                gp = glob[self.parents[j]]
                pos.append(pos[self.parents[j]] + (gp @ offsets[j].unsqueeze(-1)).squeeze(-1))
                if return_global or j in inner:
                    glob[j] = gp @ rotmats[..., j, :, :]
            joints = torch.stack(pos, dim=-2)
            return (joints, torch.stack(glob, dim=-3)) if return_global else joints

    return SerialFK(skeleton.rest_joints, skeleton.parents)


class Trainee:
    """One variant: a module, its optimizer and how its step runs."""

    def __init__(self, name: str, module, net=None, autocast: bool = False):
        self.name, self.module = name, module
        self.net = module.net if net is None else net  # what the forward calls
        self.opt = torch.optim.AdamW(module.net.parameters(), lr=1e-4)
        self.autocast = autocast
        self.times: list[float] = []
        module.train()

    def step(self, batch) -> None:
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if self.autocast else contextlib.nullcontext()
        with ctx:
            loss = self.module._losses(self.net, batch)[0]
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.module.ema.update(self.module.net)


def build_variants(size: str, names: list[str], audio_dim: int) -> list[Trainee]:
    ref = None
    out = []
    for name in names:
        _, overrides = VARIANTS[name]
        m, _ = make_module(size, audio_dim, overrides)
        if ref is None:
            ref = m.state_dict()
        m.load_state_dict(ref)  # the same weights (the two encoders share parameter names)
        if name == "torch":
            m.skeleton = serial_skeleton(m.skeleton)
        net = None
        if name == "fused_compile":
            net = torch.compile(m.net)
        out.append(Trainee(name, m, net=net, autocast=name == "fused_bf16"))
    return out


def bench_impls(size: str, names: list[str], batch: int, steps: int, rounds: int, audio_dim: int,
                profile: bool) -> list[tuple]:
    data = Batches(2, batch, audio_dim)
    trainees = build_variants(size, names, audio_dim)
    warm = {}
    for tr in trainees:  # warm-up (and compile) step
        t0 = time.perf_counter()
        tr.step(data[0])
        warm[tr.name] = time.perf_counter() - t0
    for r in range(rounds):
        for tr in trainees:
            # One untimed step first: a step right after another variant's runs in the heap that
            # variant left (its freed blocks returned to the OS), which cost the next variant's
            # first step up to 0.2 s of page faults at demo size; a training run never switches.
            tr.step(data[(r + 1) % len(data)])
            t0 = time.perf_counter()
            for i in range(steps):
                tr.step(data[(r * steps + i) % len(data)])
            tr.times.append((time.perf_counter() - t0) / steps)
    if profile:
        from torch.profiler import ProfilerActivity
        from torch.profiler import profile as prof_ctx

        for tr in trainees:
            with prof_ctx(activities=[ProfilerActivity.CPU]) as prof:
                tr.step(data[0])
            total = sum(e.self_cpu_time_total for e in prof.key_averages())
            print(f"\nProfile of one step, size '{size}', batch {batch}, {tr.name}: "
                  f"{total / 1e6:.2f} s self CPU in all; top operators by self CPU time")
            for e in sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)[:8]:
                print(f"  {e.key:42s} {100 * e.self_cpu_time_total / total:5.1f}%  "
                      f"{e.self_cpu_time_total / 1e6:.3f} s  x{e.count}")
    base = statistics.median(trainees[0].times)
    rows = []
    for tr in trainees:
        med = statistics.median(tr.times)
        rows.append((size, batch, tr.name, VARIANTS[tr.name][0], batch / med, base / med,
                     min(tr.times), max(tr.times), warm[tr.name]))
    return rows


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
    ap.add_argument("--size", default="demo,demo_filed,paper", help=f"comma-separated, of {', '.join(SIZES)}")
    ap.add_argument("--batch-demo", type=int, default=16, help="the demo's data.batch_size")
    ap.add_argument("--batch-paper", type=int, default=8, help="(the paper trains with 128)")
    ap.add_argument("--steps", type=int, default=2, help="timed steps per variant per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--variants", default="torch,fused,fused_attn0",
                    help=f"comma-separated, the first is the ratio's reference; of {', '.join(VARIANTS)}")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--threads", type=int, default=0, help="intra-op threads (0: torch's default)")
    ap.add_argument("--sections", default="impl,lightning,sampling",
                    help="comma-separated: impl (the table above), lightning, sampling")
    ap.add_argument("--sample-steps", default="1000,100,4")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    from mospa.data.audio import feature_dims

    sizes = [s for s in args.size.split(",") if s]
    names = [v for v in args.variants.split(",") if v]
    for v in names:
        if v not in VARIANTS:
            raise SystemExit(f"unknown variant {v!r}; known: {', '.join(VARIANTS)}")
    sections = set(args.sections.split(","))
    rows = []
    for size in sizes if "impl" in sections else []:
        _, cfg = make_module(size, 1)
        audio_dim = feature_dims(list(cfg.data.feature_parts))
        batch = args.batch_paper if size == "paper" else args.batch_demo
        rows += bench_impls(size, names, batch, args.steps, args.rounds, audio_dim, args.profile)

    if rows:
        print_impl_table(rows, args)
    if "lightning" in sections or "sampling" in sections:
        size = sizes[0]
        _, cfg = make_module(size, 1)
        audio_dim = feature_dims(list(cfg.data.feature_parts))
        batch = args.batch_paper if size == "paper" else args.batch_demo
        data = Batches(4, batch, audio_dim)
        m1, _ = make_module(size, audio_dim)
    if "lightning" in sections:
        m2, _ = make_module(size, audio_dim)
        m2.load_state_dict(m1.state_dict())
        steps = max(args.steps, 4)
        t_plain = plain_loop(m1, data, steps)
        t_light = lightning_loop(m2, data, steps)
        n = steps * batch
        print(f"\nLightning against a plain loop, model size '{size}', batch {batch}, {steps} timed steps\n")
        print("| loop | samples/s | time vs plain |\n|---|---|---|")
        print(f"| plain PyTorch loop | {n / t_plain:.2f} | 1.000x |")
        print(f"| Lightning fit | {n / t_light:.2f} | {t_light / t_plain:.3f}x |")
    if "sampling" in sections:
        m1.eval()
        batch1 = {k: v[:1] for k, v in data[0].items()}
        print(f"\nSampling one 8-s clip (240 frames), model size '{size}'\n")
        print("| steps | seconds | real-time factor |\n|---|---|---|")
        for s in [int(x) for x in args.sample_steps.split(",")]:
            t0 = time.perf_counter()
            m1.generate(batch1, generator=torch.Generator().manual_seed(0), steps=s)
            dt = time.perf_counter() - t0
            print(f"| {s} | {dt:.2f} | {8.0 / dt:.2f}x |")


def print_impl_table(rows: list[tuple], args) -> None:
    print(f"\nTraining step (forward, losses with FK, backward, AdamW, EMA), {torch.get_num_threads()} "
          f"threads, median of {args.rounds} rounds x {args.steps} steps; ratio = samples/s over the "
          f"first variant's in the same run\n")
    print("| size | batch | impl | function | samples/s | ratio | step s (min-max) | first step s |")
    print("|---|---|---|---|---|---|---|---|")
    for size, batch, name, what, sps, ratio, lo, hi, warm in rows:
        print(f"| {size} | {batch} | {name} | {what} | {sps:.2f} | {ratio:.2f}x | {lo:.2f}-{hi:.2f} | {warm:.1f} |")


if __name__ == "__main__":
    main()
