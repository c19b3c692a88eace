"""mospa.models.transformer and mospa.models.dropout: the fused encoder computes what
nn.TransformerEncoder computes (same weights, same init, loadable both ways), its dropout
attention is attention with dropout p, and the fast dropout mask has nn.Dropout's law."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from helpers import denoiser_inputs, one_thread  # noqa: F401 (autouse fixture: one intra-op thread)
from mospa.models import MOSPADenoiser
from mospa.models import dropout as dropout_mod
from mospa.models import transformer
from mospa.models.dropout import Dropout, keep_mask
from mospa.models.transformer import dropout_attention

A = 20
SMALL = dict(audio_dim=A, latent_dim=32, num_layers=2, num_heads=4, ff_dim=48, audio_hidden=16,
             seq_len=24)


def _pair(**kw):
    """The same seed through both implementations."""
    torch.manual_seed(0)
    ref = MOSPADenoiser(**SMALL, impl="torch", **kw)
    torch.manual_seed(0)
    new = MOSPADenoiser(**SMALL, **kw)
    return ref, new


# ---------------------------------------------------------------------- encoder equivalence
@pytest.mark.parametrize("norm_first, activation", [(False, "gelu"), (True, "relu")])
def test_fused_encoder_has_torch_init_and_state_dict(norm_first, activation):
    ref, new = _pair(norm_first=norm_first, activation=activation, dropout=0.2)
    a, b = ref.state_dict(), new.state_dict()
    assert list(a) == list(b)
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.mark.parametrize("norm_first", [False, True])
def test_fused_encoder_is_the_torch_function(norm_first):
    ref, new = _pair(norm_first=norm_first, dropout=0.0)
    x = denoiser_inputs(3, 20, 300, A)
    # eval, with autograd on (the layer-by-layer path): identical
    ref.eval(), new.eval()
    assert torch.equal(ref(**x), new(**x))
    # eval without grad: nn.TransformerEncoder takes its fused fast path (rounding differs)
    with torch.no_grad():
        torch.testing.assert_close(new(**x), ref(**x), rtol=1e-5, atol=1e-5)
    # train with dropout 0: identical outputs, the same gradients
    ref.train(), new.train()
    out_r, out_n = ref(**x), new(**x)
    assert torch.equal(out_r, out_n)
    out_r.square().mean().backward()
    out_n.square().mean().backward()
    for (name, p), q in zip(ref.named_parameters(), new.parameters()):
        torch.testing.assert_close(q.grad, p.grad, rtol=1e-4, atol=1e-7, msg=name)


@pytest.mark.parametrize("norm_first", [False, True])
def test_encoder_last_computes_the_last_tokens_only(norm_first):
    """Encoder(x, last=Q) gives forward(x)[:, -Q:] (values and gradients) while the last
    layer's queries, feed-forward and norms see Q tokens only; the denoiser uses it."""
    torch.manual_seed(0)
    norm = torch.nn.LayerNorm(16) if norm_first else None
    enc = transformer.Encoder(transformer.EncoderLayer(16, 4, 24, dropout=0.0, activation="gelu",
                                                       norm_first=norm_first), 3, norm=norm)
    x = torch.randn(2, 11, 16, dtype=torch.float64, requires_grad=True)
    enc = enc.double()
    seen = []
    enc.layers[-1].linear1.register_forward_hook(lambda mod, inp, out: seen.append(inp[0].shape[1]))
    enc.layers[0].linear1.register_forward_hook(lambda mod, inp, out: seen.append(inp[0].shape[1]))
    for mode in (False, True):
        enc.train(mode)
        seen.clear()
        full, part = enc(x)[:, -4:], enc(x, last=4)
        assert seen == [11, 11, 11, 4]  # (first, last) layer of the full call, then of last=4
        assert part.shape == (2, 4, 16)
        torch.testing.assert_close(part, full, rtol=1e-12, atol=1e-12)
        w = torch.randn_like(full)
        g_full = torch.autograd.grad((full * w).sum(), [x, *enc.parameters()], allow_unused=True)
        g_part = torch.autograd.grad((part * w).sum(), [x, *enc.parameters()], allow_unused=True)
        for a, b in zip(g_full, g_part):
            torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-12)
    assert torch.equal(enc(x, last=11), enc(x)) and torch.equal(enc(x, last=50), enc(x))
    # MOSPA's denoiser reads its T motion tokens off the end: its last layer runs on T of 3T + 2
    m = MOSPADenoiser(**SMALL).eval()
    ff_tokens = []
    m.encoder.layers[-1].linear1.register_forward_hook(lambda mod, inp, out: ff_tokens.append(inp[0].shape[1]))
    m(**denoiser_inputs(2, 10, 300, A))
    assert ff_tokens == [10]


def test_checkpoints_load_both_ways():
    torch.manual_seed(1)
    old = MOSPADenoiser(**SMALL, impl="torch", dropout=0.2).eval()
    torch.manual_seed(2)  # different init: only the loaded weights can make them agree
    new = MOSPADenoiser(**SMALL, dropout=0.2).eval()
    x = denoiser_inputs(2, 16, 300, A, seed=4)
    assert not torch.allclose(new(**x), old(**x))
    new.load_state_dict(old.state_dict())  # strict
    assert torch.equal(new(**x), old(**x))
    back = MOSPADenoiser(**SMALL, impl="torch", dropout=0.2).eval()
    back.load_state_dict(new.state_dict())
    assert torch.equal(back(**x), old(**x))


def test_attn_dropout_option():
    m = MOSPADenoiser(**SMALL, dropout=0.3, attn_dropout=0.0)
    for layer in m.encoder.layers:
        assert layer.self_attn.dropout == 0.0
        assert layer.dropout.p == pytest.approx(0.3)
        assert layer.dropout1.p == pytest.approx(0.3)
    assert m.pos_encoding.dropout.p == pytest.approx(0.3)
    default = MOSPADenoiser(**SMALL, dropout=0.3)
    assert default.encoder.layers[0].self_attn.dropout == pytest.approx(0.3)
    with pytest.raises(ValueError, match="impl='fused'"):
        MOSPADenoiser(**SMALL, dropout=0.3, attn_dropout=0.0, impl="torch")
    with pytest.raises(ValueError, match="impl"):
        MOSPADenoiser(**SMALL, impl="flash")
    with pytest.raises(ValueError, match="attn_dropout"):
        MOSPADenoiser(**SMALL, attn_dropout=1.0)


def test_attention_dropout_routes(monkeypatch):
    """p > 0 in CPU training: the dropout attention; eval or p = 0: the fused sdpa kernel."""
    sdpa, mine = [], []
    real_sdpa, real_mine = F.scaled_dot_product_attention, transformer._DropoutAttention.apply
    monkeypatch.setattr(F, "scaled_dot_product_attention",
                        lambda *a, **k: sdpa.append(k.get("dropout_p", 0.0)) or real_sdpa(*a, **k))
    monkeypatch.setattr(transformer._DropoutAttention, "apply",
                        lambda *a: mine.append(a[3]) or real_mine(*a))
    x = denoiser_inputs(2, 8, 300, A)
    m = MOSPADenoiser(**SMALL, dropout=0.1).train()
    m(**x).sum().backward()
    assert mine == [0.1, 0.1] and sdpa == []
    m.eval()(**x)
    assert sdpa == [0.0, 0.0]
    MOSPADenoiser(**SMALL, dropout=0.1, attn_dropout=0.0).train()(**x).sum().backward()
    assert sdpa == [0.0] * 4 and len(mine) == 2


# ---------------------------------------------------------------------- dropout attention
def _qkv(b=2, h=3, n=13, d=5, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(b, h, n, d, generator=g, dtype=dtype).requires_grad_() for _ in range(3)]


@pytest.mark.parametrize("chunk_elements, nq", [
    (1 << 21, 13), (2 * 13 * 13, 13),  # one chunk; 2 heads + a rest
    (1 << 21, 4), (2 * 4 * 13, 4),  # the last 4 tokens' queries only (Encoder(last=4))
])
def test_dropout_attention_is_attention_with_that_mask(monkeypatch, chunk_elements, nq):
    monkeypatch.setattr(transformer, "_CHUNK_ELEMENTS", chunk_elements)
    masks = []

    def recording_mask(shape, p, dtype=torch.float32, out=None):
        m = keep_mask(shape, p, dtype, out)
        masks.append(m.clone())
        return m

    monkeypatch.setattr(transformer, "keep_mask", recording_mask)
    q, k, v = _qkv()
    q = q[:, :, 13 - nq:].detach().requires_grad_()
    p = 0.3
    out = dropout_attention(q, k, v, p)
    assert out.shape == (2, 3, nq, 5)
    grads = torch.autograd.grad(out.mul(torch.arange(5.0, dtype=q.dtype)).sum(), (q, k, v))
    mask = torch.cat(masks).view(2, 3, nq, 13)
    assert 0 < mask.sum() < mask.numel()
    attn = (q @ k.transpose(-2, -1) / 5**0.5).softmax(-1)
    ref = (attn * mask / (1 - p)) @ v
    ref_grads = torch.autograd.grad(ref.mul(torch.arange(5.0, dtype=q.dtype)).sum(), (q, k, v))
    torch.testing.assert_close(out, ref)
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r)


def test_dropout_attention_gradcheck(monkeypatch):
    monkeypatch.setattr(transformer, "_CHUNK_ELEMENTS", 4 * 9 * 9)
    q, k, v = _qkv(b=1, h=5, n=9, d=3)

    def f(q, k, v):
        torch.manual_seed(7)  # the same mask every call
        return dropout_attention(q, k, v, 0.25)

    assert torch.autograd.gradcheck(f, (q, k, v))


def test_dropout_attention_has_the_law_of_sdpa_dropout():
    """Mean and per-entry variance over many draws match scaled_dot_product_attention's."""
    q, k, v = (x.detach().float() for x in _qkv(b=1, h=2, n=6, d=4, seed=3))
    p, draws = 0.2, 3000
    torch.manual_seed(0)
    ours = torch.stack([dropout_attention(q, k, v, p) for _ in range(draws)])
    theirs = torch.stack([F.scaled_dot_product_attention(q, k, v, dropout_p=p) for _ in range(draws)])
    exact = F.scaled_dot_product_attention(q, k, v)
    sd = theirs.std(0)
    assert ((ours.mean(0) - exact).abs() < 5 * sd / draws**0.5 + 1e-6).all()
    ratio = ours.var(0) / theirs.var(0)
    assert ((ratio > 0.8) & (ratio < 1.25)).all(), ratio
    with pytest.raises(ValueError, match="p must be"):
        dropout_attention(q, k, v, 1.0)


# ---------------------------------------------------------------------- the mask
@pytest.mark.parametrize("p", [0.1, 0.2, 0.5])
def test_keep_mask_rate_and_independence(p):
    torch.manual_seed(0)
    m = keep_mask((2_000_000,), p)
    assert m.dtype == torch.float32 and set(m.unique().tolist()) <= {0.0, 1.0}
    sd = (p * (1 - p) / m.numel()) ** 0.5
    assert abs((1 - m.mean().item()) - p) < 5 * sd
    a, b = m[:-1].bool(), m[1:].bool()  # neighbours are independent
    assert abs((a & b).float().mean().item() - (1 - p) ** 2) < 5 * sd


@pytest.mark.parametrize("f", [0.0, 0.25, 0.9])
def test_keep_mask_resolves_ties_exactly(f):
    """p = (1 + f) / 2^8: u = 0 always drops, a tie (u = 1) drops with probability f."""
    torch.manual_seed(0)
    n = 2**22
    rate = (keep_mask((n,), (1 + f) / 256) == 0).float().mean().item() * 256
    assert abs(rate - (1 + f)) < 5 * (256 * (1 + f) / n) ** 0.5  # 5 sd


def test_keep_mask_follows_torch_seed_not_thread_count():
    torch.manual_seed(5)
    a = keep_mask((3, 2**20 + 11), 0.1)  # several pieces, an uneven last one
    torch.set_num_threads(2)
    torch.manual_seed(5)
    b = keep_mask((3, 2**20 + 11), 0.1)
    torch.set_num_threads(1)
    assert torch.equal(a, b)
    c = keep_mask((3, 2**20 + 11), 0.1)
    assert not torch.equal(a, c)
    out = torch.empty(4, 7, dtype=torch.bool)
    assert keep_mask((4, 7), 0.5, out=out) is out
    with pytest.raises(ValueError, match="contiguous"):
        keep_mask((4, 7), 0.5, out=torch.empty(7, 4).t())
    assert keep_mask((5,), 1.0).sum() == 0


def _mask_in_child(queue):
    torch.manual_seed(5)  # (torch keeps one thread in a forked child)
    queue.put((list(dropout_mod._pool().map(abs, [1, -2])),
               keep_mask((3, 2**20 + 11), 0.1).sum().item()))


def test_keep_mask_works_in_a_forked_child():
    """A child forked after the parent's mask pool started (a DataLoader worker, ddp_fork)
    gets a fresh pool instead of one whose threads it does not have."""
    import multiprocessing as mp

    torch.set_num_threads(2)
    torch.manual_seed(5)
    expected = keep_mask((3, 2**20 + 11), 0.1).sum().item()  # the parent's pool now runs
    torch.set_num_threads(1)
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_mask_in_child, args=(queue,))
    child.start()
    child.join(30)
    if child.is_alive():
        child.kill()
        pytest.fail("the mask pool hung in a forked child")
    assert child.exitcode == 0
    assert queue.get(timeout=5) == ([1, 2], expected)


def test_fast_dropout_module():
    x = torch.randn(64, 500, requires_grad=True)
    d = Dropout(0.25)
    assert isinstance(d, torch.nn.Dropout)
    torch.manual_seed(0)
    y = d(x)
    kept = y != 0
    torch.testing.assert_close(y[kept], x[kept] / 0.75)
    assert abs((~kept).float().mean().item() - 0.25) < 0.01
    y.sum().backward()
    torch.testing.assert_close(x.grad, kept.float() / 0.75)
    assert torch.equal(d.eval()(x), x)
    assert torch.equal(Dropout(0.0).train()(x), x)
    assert (Dropout(1.0).train()(x) == 0).all()


def test_dropout_module_uses_the_fast_mask(monkeypatch):
    called = []
    real = dropout_mod.keep_mask
    monkeypatch.setattr(dropout_mod, "keep_mask", lambda *a, **k: called.append(1) or real(*a, **k))
    monkeypatch.setattr(torch.Tensor, "bernoulli_", lambda *a, **k: pytest.fail("bernoulli_ used"))
    Dropout(0.1).train()(torch.randn(10, 10))
    assert called == [1]
