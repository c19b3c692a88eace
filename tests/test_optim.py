"""Optimisers: Adan against an independent numpy transcription of the paper's algorithm."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mospa.config import compose
from mospa.training.optim import Adan, build_optimizer, cosine_factor


def adan_reference(grads, theta0, lr, betas, eps, wd):
    """Algorithm 1 of Xie et al. (2022), bias-corrected, proximal weight decay, in numpy."""
    b1, b2, b3 = betas
    theta = theta0.astype(np.float64).copy()
    m = np.zeros_like(theta)
    v = np.zeros_like(theta)
    n = np.zeros_like(theta)
    prev = None
    out = []
    for k, g in enumerate(grads, start=1):
        g = g.astype(np.float64)
        d = np.zeros_like(g) if prev is None else g - prev
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * d
        n = b3 * n + (1 - b3) * (g + b2 * d) ** 2
        eta = lr / (np.sqrt(n / (1 - b3**k)) + eps)
        theta = (theta - eta * (m / (1 - b1**k) + b2 * v / (1 - b2**k))) / (1 + lr * wd)
        prev = g
        out.append(theta.copy())
    return out


def test_adan_matches_the_paper_algorithm():
    rng = np.random.default_rng(0)
    theta0 = rng.normal(size=(5,))
    grads = [rng.normal(size=(5,)) for _ in range(6)]
    p = torch.nn.Parameter(torch.tensor(theta0, dtype=torch.float64))
    opt = Adan([p], lr=0.01, betas=(0.98, 0.92, 0.99), weight_decay=0.02)
    ref = adan_reference(grads, theta0, 0.01, (0.98, 0.92, 0.99), 1e-8, 0.02)
    for g, want in zip(grads, ref):
        p.grad = torch.tensor(g)
        opt.step()
        np.testing.assert_allclose(p.detach().numpy(), want, rtol=1e-10, atol=1e-12)


def test_adan_minimises_a_quadratic():
    torch.manual_seed(0)
    target = torch.randn(8)
    p = torch.nn.Parameter(torch.zeros(8))
    opt = Adan([p], lr=0.05)
    start = (p - target).abs().max().item()
    for _ in range(600):
        opt.zero_grad()
        loss = (p - target).square().sum()
        loss.backward()
        opt.step()
    assert (p - target).abs().max() < 0.01 * start


def test_build_optimizer_by_name_and_bad_betas():
    p = [torch.nn.Parameter(torch.zeros(2))]
    assert isinstance(build_optimizer(p, compose(["optim=edge"]).optim), Adan)
    assert isinstance(build_optimizer(p, compose([]).optim), torch.optim.AdamW)
    with pytest.raises(ValueError, match="three betas"):
        build_optimizer(p, compose(["optim=edge", "optim.betas=[0.9,0.99]"]).optim)
    with pytest.raises(ValueError, match="not known"):
        build_optimizer(p, compose(["optim.name=sgdx"]).optim)
    with pytest.raises(ValueError, match="decay rates"):
        Adan(p, betas=(0.02, 0.08))


def test_cosine_factor_endpoints():
    assert cosine_factor(0, 10, 0.1) == pytest.approx(1.0)
    assert cosine_factor(5, 10, 0.1) == pytest.approx(0.55)
    assert cosine_factor(10, 10, 0.1) == pytest.approx(0.1)
    assert cosine_factor(50, 10, 0.1) == pytest.approx(0.1)


def test_warmup_cosine_schedule():
    import math

    import torch

    from mospa.training.optim import warmup_cosine

    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.SGD([p], lr=2e-3)
    sched = warmup_cosine(opt, total=110, warmup=10, lr=2e-3, lr_min=1e-4)
    lrs = []
    for _ in range(120):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(2e-4) and lrs[9] == pytest.approx(2e-3)
    mid = 10 + 50
    assert lrs[mid] == pytest.approx(1e-4 + (2e-3 - 1e-4) * 0.5 * (1 + math.cos(math.pi * 0.5)))
    assert lrs[110] == pytest.approx(1e-4) and lrs[119] == pytest.approx(1e-4)
    assert all(a >= b - 1e-15 for a, b in zip(lrs[9:], lrs[10:]))
