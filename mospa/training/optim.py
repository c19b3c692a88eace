"""Optimisers: AdamW (MOSPA), Adam (Bailando) and Adan (EDGE, POPDG, LODGE).

Adan (Xie et al., "Adan: Adaptive Nesterov Momentum Algorithm", 2022), with gradient g_k,
the difference d_k = g_k - g_{k-1} (d_1 = 0) and decay rates b1, b2, b3:

    m_k = b1 m_{k-1} + (1 - b1) g_k                      (gradient momentum)
    v_k = b2 v_{k-1} + (1 - b2) d_k                      (gradient-difference momentum)
    n_k = b3 n_{k-1} + (1 - b3) (g_k + b2 d_k)^2         (second moment)
    eta = lr / (sqrt(n_k / (1 - b3^k)) + eps)
    theta_k = (theta_{k-1} - eta * (m_k / (1 - b1^k) + b2 v_k / (1 - b2^k))) / (1 + lr * wd)

the bias-corrected form with the proximal ("decoupled") weight decay of the paper's
Algorithm 1. Betas follow the decay convention (0.98, 0.92, 0.99); EDGE's call
``Adan(betas=(0.02, 0.08, 0.01))`` used an older package whose betas were 1 - decay, which is
the same optimiser.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import torch

OPTIMIZERS = ("adamw", "adam", "adan")


class Adan(torch.optim.Optimizer):
    def __init__(
        self,
        params: Iterable[Any],
        lr: float = 1e-3,
        betas: tuple[float, float, float] = (0.98, 0.92, 0.99),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
    ) -> None:
        if lr < 0:
            raise ValueError(f"Adan: lr must be >= 0, got {lr}")
        if len(betas) != 3 or not all(0.0 <= b < 1.0 for b in betas):
            raise ValueError(f"Adan: betas must be three decay rates in [0, 1), got {tuple(betas)}")
        if eps <= 0:
            raise ValueError(f"Adan: eps must be > 0, got {eps}")
        super().__init__(params, dict(lr=lr, betas=tuple(betas), eps=eps, weight_decay=weight_decay))

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            b1, b2, b3 = group["betas"]
            lr, eps, wd = group["lr"], group["eps"], group["weight_decay"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                g = p.grad
                if g.is_sparse:
                    raise RuntimeError("Adan does not support sparse gradients")
                state = self.state[p]
                if not state:
                    state["step"] = 0
                    state["exp_avg"] = torch.zeros_like(p)
                    state["exp_avg_diff"] = torch.zeros_like(p)
                    state["exp_avg_sq"] = torch.zeros_like(p)
                    state["prev_grad"] = g.clone()
                state["step"] += 1
                k = state["step"]
                m, v, n = state["exp_avg"], state["exp_avg_diff"], state["exp_avg_sq"]
                d = g - state["prev_grad"]
                m.mul_(b1).add_(g, alpha=1.0 - b1)
                v.mul_(b2).add_(d, alpha=1.0 - b2)
                u = g + b2 * d
                n.mul_(b3).addcmul_(u, u, value=1.0 - b3)
                denom = (n / (1.0 - b3**k)).sqrt_().add_(eps)
                p.addcdiv_(m, denom, value=-lr / (1.0 - b1**k))
                p.addcdiv_(v, denom, value=-lr * b2 / (1.0 - b2**k))
                if wd:
                    p.div_(1.0 + lr * wd)
                state["prev_grad"].copy_(g)
        return loss


def build_optimizer(params: Iterable[Any], optim_cfg: Any, lr: float | None = None) -> torch.optim.Optimizer:
    """The optimiser ``optim.name`` over ``params`` (lr defaults to optim.lr)."""
    name = str(optim_cfg.get("name", "adamw") if hasattr(optim_cfg, "get") else optim_cfg.name)
    lr = float(optim_cfg.lr if lr is None else lr)
    betas = tuple(float(b) for b in optim_cfg.betas)
    wd = float(optim_cfg.weight_decay)
    params = list(params)
    if name == "adan":
        if len(betas) != 3:
            raise ValueError(
                f"optim.name=adan needs three betas (decay convention, e.g. [0.98, 0.92, 0.99]); "
                f"got optim.betas={list(betas)}"
            )
        return Adan(params, lr=lr, betas=betas, weight_decay=wd)  # type: ignore[arg-type]
    if name in ("adam", "adamw"):
        if len(betas) != 2:
            raise ValueError(f"optim.name={name} needs two betas; got optim.betas={list(betas)}")
        cls = torch.optim.AdamW if name == "adamw" else torch.optim.Adam
        return cls(params, lr=lr, betas=betas, weight_decay=wd)  # type: ignore[arg-type]
    raise ValueError(f"optim.name={name!r} is not known; choose one of {', '.join(OPTIMIZERS)}")


def cosine_factor(step: int, total: int, floor: float) -> float:
    """lr multiplier: cosine from 1 at step 0 to ``floor`` at ``total`` (then held)."""
    if total <= 0:
        return 1.0
    x = min(max(step, 0), total) / total
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * x))


def warmup_cosine(opt, total: int, warmup: int, lr: float, lr_min: float):
    """LambdaLR: linear warm-up from lr / warmup to lr over ``warmup`` steps, then
    `cosine_factor` from lr to ``lr_min`` over the remaining ``total - warmup`` steps (flat at
    lr_min after it)."""
    total, warmup = max(1, int(total)), max(0, int(warmup))
    floor = float(lr_min) / float(lr) if lr else 0.0

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        return cosine_factor(step - warmup, max(1, total - warmup), floor)

    return torch.optim.lr_scheduler.LambdaLR(opt, factor)


__all__ = ["Adan", "OPTIMIZERS", "build_optimizer", "cosine_factor", "warmup_cosine"]
