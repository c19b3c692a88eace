"""mospa.models.popdg: the POPDG denoiser (channel attention, chain attention, alignment,
learned variance, null conditions, learning)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from helpers import denoiser_inputs, one_thread, other_conditions  # noqa: F401 (autouse fixture)
from mospa.diffusion.gaussian import GaussianDiffusion
from mospa.diffusion.schedule import make_betas
from mospa.models.popdg import CHAIN, AlignmentModule, POPDGDenoiser, SpaceAttention, chain_average

M, A, T = 162, 12, 20
TINY = dict(motion_dim=M, audio_dim=A, seq_len=T, latent_dim=32, ff_dim=64, num_layers=2,
            num_heads=4, dropout=0.0, music_layers=2, channel_heads=5, space_heads=2, joint_dim=8)


def _model(**kw) -> POPDGDenoiser:
    torch.manual_seed(0)
    return POPDGDenoiser(**{**TINY, **kw})


def _inputs(b=3, n=T, seed=1):
    return denoiser_inputs(b, n, M, A, seed)


def _other_conditions(x, seed=7):
    return other_conditions(x, A, seed)


# ---------------------------------------------------------------------- shapes, checks
@pytest.mark.parametrize("learned", [True, False])
def test_output_shape(learned):
    m = _model(learned_variance=learned).eval()
    with torch.no_grad():
        out = m(**_inputs())
    assert out.shape == (3, T, 2 * M if learned else M)
    assert torch.isfinite(out).all()
    if learned:
        assert out[..., M:].abs().max() <= 1.0


def test_frames_must_divide_by_channel_heads_and_match_seq_len():
    with pytest.raises(ValueError, match="channel_heads"):
        POPDGDenoiser(**{**TINY, "seq_len": 22})
    POPDGDenoiser(**{**TINY, "seq_len": 30})  # 30 % 5 == 0
    m = _model()
    with pytest.raises(ValueError, match="seq_len"):
        m(**_inputs(n=T - 5))
    with pytest.raises(ValueError, match="space_heads"):
        POPDGDenoiser(**{**TINY, "joint_dim": 9})
    with pytest.raises(ValueError, match="unknown condition"):
        m(**_inputs(), drop={"music": torch.zeros(3, dtype=torch.bool)})
    with pytest.raises(ValueError, match="ssl"):
        m(**{**_inputs(), "ssl": torch.randn(3, T, 4)})


@pytest.mark.parametrize("cls", ["edge", "popdg"])
def test_shared_trunk_sizes_default_once_and_a_misspelt_one_is_refused(cls):
    """EDGE and POPDG take the shared sizes as keywords with one set of defaults
    (TRUNK_DEFAULTS); a misspelt size is a TypeError naming it, not a silently ignored key."""
    from mospa.models.edge import TRUNK_DEFAULTS, EDGEDenoiser

    kind = POPDGDenoiser if cls == "popdg" else EDGEDenoiser
    own = TINY if cls == "popdg" else {k: v for k, v in TINY.items()
                                       if k not in ("music_layers", "channel_heads", "space_heads", "joint_dim")}
    m = kind(**{k: v for k, v in own.items() if k != "dropout"})
    assert m.num_genres == TRUNK_DEFAULTS["num_genres"] == 3
    assert m.dropout_p == TRUNK_DEFAULTS["dropout"] == 0.1
    assert (m.use_ssl, m.use_genre) == (True, True)
    assert (m.latent_dim, m.num_layers, m.seq_len) == (32, 2, T)
    assert len(m.layers) == 2
    with pytest.raises(TypeError, match=r"(EDGE|POPDG)Denoiser: unexpected argument\(s\) \['laten_dim'\]"):
        kind(**own, laten_dim=64)


def test_variance_is_clamped():
    m = _model().eval()
    with torch.no_grad():
        m.output.bias[M:] = 5.0
        m.output.bias[M + 1] = -5.0
        out = m(**_inputs())
    assert torch.all(out[..., M] == 1.0) and torch.all(out[..., M + 1] == -1.0)


def test_learned_variance_feeds_gaussian_diffusion():
    m = _model().eval()
    x = _inputs()
    diff = GaussianDiffusion(make_betas("cosine", 1000), variance="learned_range")
    t = torch.tensor([0, 10, 999])
    with torch.no_grad():
        out = m(**{**x, "t": t})
    mv = diff.p_mean_variance(out, x["x_t"], t)
    assert mv.mean.shape == mv.var.shape == mv.pred_x0.shape == (3, T, M)
    assert torch.equal(mv.pred_x0, out[..., :M])
    lo = diff.coef("posterior_log_variance_clipped", t, x["x_t"])
    hi = diff.coef("log_betas", t, x["x_t"])
    assert torch.all(mv.log_var >= torch.minimum(lo, hi) - 1e-5)
    assert torch.all(mv.log_var <= torch.maximum(lo, hi) + 1e-5)
    with pytest.raises(ValueError):  # a fixed-variance model's output is not accepted
        diff.p_mean_variance(_model(learned_variance=False)(**x), x["x_t"], t)


# ---------------------------------------------------------------------- chain attention
def test_chain_average_by_hand():
    g = torch.Generator().manual_seed(0)
    w = torch.softmax(torch.randn(2, 3, 25, 25, generator=g), dim=-1)
    out = chain_average(w)
    chain = list(CHAIN)
    assert chain == [0, 3, 6, 9, 12, 13, 14, 16, 17]
    want_row = sum(w[..., j, :] for j in chain) / len(chain)
    for i in range(25):
        if i in chain:
            torch.testing.assert_close(out[..., i, :], want_row)
        else:
            assert torch.equal(out[..., i, :], w[..., i, :])
    torch.testing.assert_close(out.sum(-1), torch.ones(2, 3, 25))
    small = torch.arange(9.0).reshape(3, 3)
    assert torch.equal(chain_average(small, (0, 2)),
                       torch.tensor([[3.0, 4.0, 5.0], [3.0, 4.0, 5.0], [3.0, 4.0, 5.0]]))
    with pytest.raises(ValueError):
        chain_average(small, (0, 3))


def test_space_attention_rows_equal_on_chain():
    torch.manual_seed(0)
    sa = SpaceAttention(16, joint_dim=8, num_heads=2)
    z = torch.randn(2, 4, 16)
    a = sa.attention(z)
    assert a.shape == (8, 2, 25, 25)
    for i in CHAIN[1:]:
        torch.testing.assert_close(a[..., i, :], a[..., CHAIN[0], :])
    others = [i for i in range(25) if i not in CHAIN]
    assert not torch.allclose(a[..., others[0], :], a[..., CHAIN[0], :])
    # the forward uses those weights: recompute it by hand
    q, k, v = sa._qkv(z)
    o = (a @ v).transpose(1, 2).flatten(-2)
    want = sa.from_joints(sa.out(o).reshape(2, 4, 25 * 8))
    torch.testing.assert_close(sa(z), want)


def test_alignment_formula():
    torch.manual_seed(0)
    mod = AlignmentModule(6)
    h = torch.randn(2, 5, 6)
    f = torch.randn(2, 6)
    lin = mod.block[1]
    raw = F.mish(f + h.mean(dim=1)) @ lin.weight.T + lin.bias
    want = (raw[:, None, :6] + 1.0) * h + raw[:, None, 6:]
    torch.testing.assert_close(mod(h, f), want)


# ---------------------------------------------------------------------- conditions
def test_all_dropped_is_condition_free_and_none_dropped_is_not():
    m = _model().eval()
    x = _inputs()
    other = _other_conditions(x)
    everything = {k: torch.ones(3, dtype=torch.bool) for k in ("audio", "ssl", "genre")}
    with torch.no_grad():
        a = m(**x, drop=everything)
        torch.testing.assert_close(m(**{**x, **other}, drop=everything), a, rtol=0, atol=1e-6)
        base = m(**x)
        for name in ("audio", "ssl", "genre"):
            changed = m(**{**x, name: other[name]})
            assert (changed - base).abs().amax(dim=(1, 2)).min() > 1e-4, name


@pytest.mark.parametrize("name", ["audio", "ssl", "genre"])
def test_single_drop_only_affects_dropped_samples(name):
    m = _model().eval()
    x = _inputs()
    other = _other_conditions(x)
    drop = {name: torch.tensor([False, True, False])}
    with torch.no_grad():
        a = m(**x, drop=drop)
        diff = (a - m(**{**x, name: other[name]}, drop=drop)).abs().amax(dim=(1, 2))
        assert diff[1] < 1e-6
        assert diff[0] > 1e-4 and diff[2] > 1e-4
        torch.testing.assert_close(a[0], m(**x)[0], rtol=0, atol=1e-6)


def test_gradients_reach_every_parameter():
    m = _model().train()
    drop = {k: torch.tensor([True, False, False]) for k in ("audio", "ssl", "genre")}
    out = m(**_inputs(), drop=drop)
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
    with torch.no_grad():
        out = m(**x, drop={"ssl": torch.tensor([True, False, False])})
    assert out.shape == (3, T, 2 * M)


def test_learns_a_fixed_target():
    torch.manual_seed(0)
    m = _model(num_layers=1, music_layers=1, learned_variance=False)
    x = _inputs(b=4, seed=3)
    target = torch.sin(torch.linspace(0, 6, T))[None, :, None] * torch.linspace(-1, 1, M)
    target = target.expand(4, T, M)
    opt = torch.optim.Adam(m.parameters(), lr=2e-3)
    losses = []
    for _ in range(40):
        loss = F.mse_loss(m(**x), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.2 * losses[0], losses
