"""mospa.models.edge: the EDGE denoiser (rotary, FiLM, null conditions, shapes, learning)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from helpers import denoiser_inputs, one_thread, other_conditions  # noqa: F401 (autouse fixture)
from mospa.models.edge import (
    EDGEDenoiser,
    FiLM,
    MultiHeadAttention,
    apply_rotary,
    film,
    group_attention_mask,
)

M, A, T, SEQ = 10, 12, 20, 30
TINY = dict(motion_dim=M, audio_dim=A, seq_len=SEQ, latent_dim=32, ff_dim=64, num_layers=2,
            num_heads=4, dropout=0.0, cond_layers=2)


def _model(**kw) -> EDGEDenoiser:
    torch.manual_seed(0)
    return EDGEDenoiser(**{**TINY, **kw})


def _inputs(b=3, n=T, seed=1):
    return denoiser_inputs(b, n, M, A, seed)


def _other_conditions(x, seed=7):
    return other_conditions(x, A, seed)


# ---------------------------------------------------------------------- shapes
@pytest.mark.parametrize("n", [1, T, SEQ])
def test_output_shape(n):
    m = _model().eval()
    with torch.no_grad():
        out = m(**_inputs(n=n))
    assert out.shape == (3, n, M)
    assert torch.isfinite(out).all()


def test_out_dim_and_extra_memory():
    m = _model(out_dim=7, extra_memory_tokens=2).eval()
    x = _inputs()
    extra = torch.randn(3, 2, 32)
    with torch.no_grad():
        out = m(**x, extra_memory=extra)
        out2 = m(**x, extra_memory=extra + 1.0)
    assert out.shape == (3, T, 7)
    assert not torch.allclose(out, out2)  # the extra tokens are read
    with pytest.raises(ValueError, match="extra_memory"):
        m(**x)
    with pytest.raises(ValueError, match="extra_memory"):
        m(**x, extra_memory=torch.randn(3, 1, 32))
    with pytest.raises(ValueError, match="extra_memory"):
        _model()(**x, extra_memory=extra)


def test_input_validation():
    m = _model()
    x = _inputs()
    bad = {
        "x_t": torch.randn(3, T, M + 1),
        "t": torch.zeros(2, dtype=torch.long),
        "audio": torch.randn(3, T, A + 1),
        "ssl": torch.randn(3, T, 2),
        "genre": torch.tensor([0, 1, 3]),
    }
    for name, value in bad.items():
        with pytest.raises(ValueError, match=name):
            m(**{**x, name: value})
    with pytest.raises(ValueError, match="T <= seq_len"):
        m(**_inputs(n=SEQ + 1))
    with pytest.raises(ValueError, match="unknown condition"):
        m(**x, drop={"music": torch.zeros(3, dtype=torch.bool)})
    with pytest.raises(ValueError, match="drop"):
        m(**x, drop={"audio": torch.zeros(3)})
    with pytest.raises(ValueError, match="num_heads"):
        EDGEDenoiser(**{**TINY, "num_heads": 5})
    with pytest.raises(ValueError, match="latent_dim"):
        EDGEDenoiser(**{**TINY, "latent_dim": 0})


# ---------------------------------------------------------------------- rotary
def test_rotary_matches_complex_formula():
    g = torch.Generator().manual_seed(0)
    d, n, theta = 8, 6, 10000.0
    x = torch.randn(2, 3, n, d, generator=g, dtype=torch.float64)
    pos = torch.tensor([0, 1, 2, 5, 11, 239])
    got = apply_rotary(x, pos, theta)
    # independent: pairs as complex numbers times exp(i p w_k), w_k = theta^(-2k/d)
    w = np.array([theta ** (-2.0 * k / d) for k in range(d // 2)])
    z = x.numpy().reshape(2, 3, n, d // 2, 2)
    zc = z[..., 0] + 1j * z[..., 1]
    rot = zc * np.exp(1j * pos.numpy()[:, None] * w[None, :])
    want = np.stack((rot.real, rot.imag), axis=-1).reshape(2, 3, n, d)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12, atol=1e-12)
    # position 0 is the identity, and the norm of each pair is kept
    np.testing.assert_allclose(got[..., 0, :].numpy(), x[..., 0, :].numpy())
    assert torch.allclose(got.norm(dim=-1), x.norm(dim=-1))


def test_rotary_scores_are_relative():
    g = torch.Generator().manual_seed(1)
    d, n = 16, 9
    q = torch.randn(n, d, generator=g, dtype=torch.float64)
    k = torch.randn(n, d, generator=g, dtype=torch.float64)
    pos = torch.arange(n)

    def scores(shift):
        return apply_rotary(q, pos + shift) @ apply_rotary(k, pos + shift).T

    base = scores(0)
    for s in (1, 13, 200):
        assert torch.allclose(scores(s), base, atol=1e-10)
    # but not position-free: without rotation the scores differ
    assert not torch.allclose(q @ k.T, base, atol=1e-3)


def test_attention_shift_invariant_with_rotary():
    torch.manual_seed(0)
    attn = MultiHeadAttention(16, 2, rotary_theta=10000.0).double().eval()
    x = torch.randn(2, 7, 16, dtype=torch.float64)
    pos = torch.arange(7)
    out = attn(x, q_pos=pos)
    assert torch.allclose(attn(x, q_pos=pos + 50), out, atol=1e-10)
    assert not torch.allclose(attn(x, q_pos=pos * 2), out, atol=1e-4)  # distances matter


# ---------------------------------------------------------------------- FiLM
def test_film_formula():
    h = torch.tensor([[[1.0, -2.0]]])
    assert torch.equal(film(h, torch.tensor(0.5), torch.tensor(3.0)), torch.tensor([[[4.5, 0.0]]]))
    torch.manual_seed(0)
    mod = FiLM(4)
    h = torch.randn(2, 5, 4)
    c = torch.randn(2, 4)
    lin = mod.block[1]
    raw = F.mish(c) @ lin.weight.T + lin.bias          # (2, 8)
    scale, shift = raw[:, :4], raw[:, 4:]
    want = (scale[:, None, :] + 1.0) * h + shift[:, None, :]
    assert torch.allclose(mod(h, c), want, atol=1e-6)


def test_group_attention_mask():
    groups = torch.tensor([0, 0, 1, 1, 2])
    dropped = torch.tensor([[False, True, False], [False, False, False]])
    m = group_attention_mask(groups, dropped)
    assert m.shape == (2, 1, 5, 5)
    assert m[1].all()
    want = torch.ones(5, 5, dtype=torch.bool)
    want[[0, 1, 4], 2:4] = False  # group-1 keys hidden from everyone outside group 1
    assert torch.equal(m[0, 0], want)


# ---------------------------------------------------------------------- conditions
def test_all_dropped_is_condition_free_and_none_dropped_is_not():
    m = _model().eval()
    x = _inputs()
    other = _other_conditions(x)
    everything = {k: torch.ones(3, dtype=torch.bool) for k in ("audio", "ssl", "genre")}
    with torch.no_grad():
        a = m(**x, drop=everything)
        b = m(**{**x, **other}, drop=everything)
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
        base = m(**x)
        for name in ("audio", "ssl", "genre"):
            changed = m(**{**x, name: other[name]})
            assert (changed - base).abs().amax(dim=(1, 2)).min() > 1e-4, name
        # still depends on the noisy motion and the step
        assert not torch.allclose(m(**{**x, "x_t": x["x_t"] + 1}, drop=everything), a)
        assert not torch.allclose(m(**{**x, "t": (x["t"] + 100) % 1000}, drop=everything), a)


@pytest.mark.parametrize("name", ["audio", "ssl", "genre"])
def test_single_drop_only_affects_dropped_samples(name):
    m = _model().eval()
    x = _inputs()
    other = _other_conditions(x)
    drop = {name: torch.tensor([True, False, True])}
    with torch.no_grad():
        a = m(**x, drop=drop)
        b = m(**{**x, name: other[name]}, drop=drop)
        diff = (a - b).abs().amax(dim=(1, 2))
        assert diff[0] < 1e-6 and diff[2] < 1e-6  # dropped: independent of the condition
        assert diff[1] > 1e-4                     # kept: depends on it
        # the kept sample is unchanged by the drop of the others
        torch.testing.assert_close(a[1], m(**x)[1], rtol=0, atol=1e-6)
        # a dropped sample still reads the other conditions
        rest = [c for c in ("audio", "ssl", "genre") if c != name][0]
        c = m(**{**x, rest: other[rest]}, drop=drop)
        assert (c - a).abs().amax(dim=(1, 2))[0] > 1e-4


def test_gradients_reach_every_parameter():
    m = _model(extra_memory_tokens=1).train()
    x = _inputs()
    drop = {k: torch.tensor([True, False, False]) for k in ("audio", "ssl", "genre")}
    out = m(**x, drop=drop, extra_memory=torch.randn(3, 1, 32))
    (out ** 2).mean().backward()
    dead = [n for n, p in m.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not dead, dead


@pytest.mark.parametrize("use_ssl,use_genre", [(False, True), (True, False), (False, False)])
def test_optional_conditions(use_ssl, use_genre):
    m = _model(use_ssl=use_ssl, use_genre=use_genre).eval()
    x = _inputs()
    if not use_ssl:
        x["ssl"] = None
    if not use_genre:
        x["genre"] = None
    names = {n for n, _ in m.named_parameters()}
    assert any(n.startswith("ssl_") for n in names) == use_ssl
    assert any(n.startswith("genre_") for n in names) == use_genre
    drop = {k: torch.tensor([True, False, False]) for k in ("audio", "ssl", "genre")}
    with torch.no_grad():
        out = m(**x, drop=drop)
    assert out.shape == (3, T, M)
    # fewer parameters than the full model
    assert sum(p.numel() for p in m.parameters()) < sum(p.numel() for p in _model().parameters())


def test_learns_a_fixed_target():
    torch.manual_seed(0)
    m = _model(num_layers=1, cond_layers=1)
    x = _inputs(b=4, n=12, seed=3)
    target = torch.sin(torch.linspace(0, 6, 12))[None, :, None].expand(4, 12, M) * torch.linspace(-1, 1, M)
    opt = torch.optim.Adam(m.parameters(), lr=2e-3)
    losses = []
    for _ in range(40):
        loss = F.mse_loss(m(**x), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.2 * losses[0], losses
