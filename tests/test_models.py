"""mospa.models: the MOSPA denoiser (tokens, sizes, masking, SSL modes, training sanity)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from helpers import one_thread  # noqa: F401 (autouse fixture: one intra-op thread)
from mospa.models import (
    MOSPADenoiser,
    SinusoidalPositionalEncoding,
    TimestepEmbedding,
    normalize_ssl,
    sinusoid,
)

A = 20  # small audio width for most tests
SMALL = dict(latent_dim=64, num_layers=2, num_heads=4, ff_dim=128, audio_hidden=32, seq_len=240)


def _model(**kw) -> MOSPADenoiser:
    torch.manual_seed(0)
    cfg = dict(SMALL, audio_dim=A, dropout=0.0)
    cfg.update(kw)
    return MOSPADenoiser(**cfg)


def _inputs(b=3, n=12, audio_dim=A, seed=1):
    g = torch.Generator().manual_seed(seed)
    return dict(
        x_t=torch.randn(b, n, 300, generator=g),
        t=torch.randint(0, 1000, (b,), generator=g),
        audio=torch.randn(b, n, audio_dim, generator=g),
        ssl=torch.randn(b, n, 3, generator=g) * 2.0,
        genre=torch.arange(b) % 3,
    )


def _expected_params(audio_dim, latent_dim, num_layers, ff_dim, audio_hidden, num_genres=3,
                     use_ssl=True, use_genre=True, norm_first=False, motion_dim=300, **_):
    L, F_, H = latent_dim, ff_dim, audio_hidden
    n = audio_dim * H + H + H * L + L               # audio MLP
    n += (3 * L + L) if use_ssl else 0              # SSL linear
    n += (num_genres + 1) * L if use_genre else 0   # genre table + null row
    n += 2 * (L * L + L)                            # timestep MLP
    n += motion_dim * L + L                         # motion linear
    per_layer = (3 * L * L + 3 * L) + (L * L + L)   # attention in/out projections
    per_layer += (L * F_ + F_) + (F_ * L + L)       # feed-forward
    per_layer += 2 * (2 * L)                        # two LayerNorms
    n += num_layers * per_layer
    n += 2 * L if norm_first else 0                 # final LayerNorm (pre-norm only)
    n += L * motion_dim + motion_dim                # output head
    return n


# ---------------------------------------------------------------------- shapes and tokens
def test_output_shape_and_dtype():
    m = _model().eval()
    x = _inputs(b=2, n=240)
    with torch.no_grad():
        out = m(**x)
    assert out.shape == (2, 240, 300)
    assert out.dtype == torch.float32
    assert torch.isfinite(out).all()


@pytest.mark.parametrize(
    "kw, per_frame, extra",
    [({}, 3, 2), ({"use_genre": False}, 3, 1), ({"use_ssl": False}, 2, 2),
     ({"use_ssl": False, "use_genre": False}, 2, 1)],
)
def test_token_count(kw, per_frame, extra):
    m = _model(**kw).eval()
    seen = []
    m.encoder.register_forward_hook(lambda mod, inp, out: seen.append(tuple(inp[0].shape)))
    n = 10
    x = _inputs(n=n)
    if kw.get("use_ssl") is False:
        x["ssl"] = None
    if kw.get("use_genre") is False:
        x["genre"] = None
    with torch.no_grad():
        out = m(**x)
    assert seen == [(3, per_frame * n + extra, 64)]
    assert m.num_tokens(n) == per_frame * n + extra
    assert out.shape == (3, n, 300)
    if not kw:
        assert m.num_tokens(240) == 722


def test_prediction_is_read_from_the_motion_tokens():
    m = _model().eval()
    seen = []
    m.encoder.register_forward_hook(lambda mod, inp, out: seen.append(out))
    x = _inputs(n=10)
    with torch.no_grad():
        out = m(**x)
        torch.testing.assert_close(out, m.output(seen[0][:, -10:]))


@pytest.mark.parametrize(
    "kw",
    [{}, {"num_layers": 3}, {"ff_dim": 96}, {"latent_dim": 32, "num_heads": 2},
     {"audio_hidden": 16}, {"num_genres": 5}, {"use_ssl": False}, {"use_genre": False},
     {"norm_first": True}, {"audio_dim": 37}, {"motion_dim": 150}],
)
def test_parameter_count_matches_formula(kw):
    m = _model(**kw)
    cfg = dict(SMALL, audio_dim=A)
    cfg.update(kw)
    assert sum(p.numel() for p in m.parameters()) == _expected_params(**cfg)


def test_size_kwargs_reach_the_modules():
    m = _model(num_layers=3, num_heads=8, ff_dim=96, dropout=0.3, activation="relu")
    assert len(m.encoder.layers) == 3
    for layer in m.encoder.layers:
        assert layer.self_attn.num_heads == 8
        assert layer.self_attn.embed_dim == 64
        assert layer.self_attn.batch_first
        assert layer.linear1.out_features == 96
        assert layer.dropout.p == pytest.approx(0.3)
        assert layer.activation is F.relu
        assert layer.norm_first is False
    assert m.pos_encoding.dropout.p == pytest.approx(0.3)
    assert m.encoder.norm is None
    gelu = _model(norm_first=True)
    assert gelu.encoder.layers[0].activation is F.gelu
    assert gelu.encoder.layers[0].norm_first is True
    assert isinstance(gelu.encoder.norm, torch.nn.LayerNorm)


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="divisible"):
        _model(latent_dim=64, num_heads=5)
    with pytest.raises(ValueError, match="ssl_norm"):
        _model(ssl_norm="per_time")
    with pytest.raises(ValueError, match="activation"):
        _model(activation="tanh")
    with pytest.raises(ValueError, match="latent_dim"):
        _model(latent_dim=0)


# ---------------------------------------------------------------------- boundary checks
def test_wrong_audio_width_error_message():
    m = _model(audio_dim=2272)
    x = _inputs(b=4, n=240, audio_dim=1136)
    with pytest.raises(ValueError) as err:
        m(**x)
    assert str(err.value) == "audio: expected (B, T, 2272) with B=4, T=240; got (4, 240, 1136)"


def test_other_boundary_errors():
    m = _model(seq_len=16)
    x = _inputs(b=2, n=8)
    ssl_msg = r"ssl: expected \(B, T, 3\) with B=2, T=8; got \(2, 8, 2\)"
    with pytest.raises(ValueError, match=ssl_msg):
        m(**{**x, "ssl": x["ssl"][..., :2]})
    with pytest.raises(ValueError, match=r"x_t: expected \(B, T, 300\)"):
        m(**{**x, "x_t": x["x_t"][..., :299]})
    with pytest.raises(ValueError, match=r"t: expected \(B,\)"):
        m(**{**x, "t": x["t"][:1]})
    with pytest.raises(ValueError, match="genre: expected indices in"):
        m(**{**x, "genre": torch.tensor([0, 3])})
    with pytest.raises(TypeError, match="genre"):
        m(**{**x, "genre": torch.tensor([0.0, 1.0])})
    with pytest.raises(ValueError, match="max_len=16"):
        m(**_inputs(b=2, n=17))
    with pytest.raises(ValueError, match="unknown condition 'text'"):
        m(**x, drop={"text": torch.tensor([True, False])})
    with pytest.raises(TypeError, match="bool"):
        m(**x, drop={"audio": torch.tensor([1, 0])})
    with pytest.raises(ValueError, match=r"drop\['audio'\]: expected \(B,\)"):
        m(**x, drop={"audio": torch.tensor([True])})
    # Longer than seq_len is fine up to max_len.
    long = _model(seq_len=16, max_len=32).eval()
    with torch.no_grad():
        assert long(**_inputs(b=1, n=30)).shape == (1, 30, 300)


# ---------------------------------------------------------------------- condition dropout
@pytest.mark.parametrize("name", ["audio", "ssl"])
def test_drop_makes_output_independent_of_that_condition(name):
    m = _model().eval()
    x = _inputs(b=3, n=12)
    drop = {name: torch.tensor([True, False, False])}
    changed = x[name].clone()
    changed[0] = torch.randn_like(changed[0]) * 3.0
    changed[1] = torch.randn_like(changed[1]) * 3.0
    with torch.no_grad():
        out1 = m(**x, drop=drop)
        out2 = m(**{**x, name: changed}, drop=drop)
        zeroed = x[name].clone()
        zeroed[0] = 0.0
        undropped_zero = m(**{**x, name: zeroed})
    torch.testing.assert_close(out2[0], out1[0])
    torch.testing.assert_close(out2[2], out1[2])
    assert (out2[1] - out1[1]).abs().max() > 1e-3
    # Dropping means feeding zeros for that sample.
    torch.testing.assert_close(out1[0], undropped_zero[0])
    # And it differs from the undropped output of the same sample.
    with torch.no_grad():
        plain = m(**x)
    assert (plain[0] - out1[0]).abs().max() > 1e-3
    torch.testing.assert_close(plain[1:], out1[1:])


def test_genre_drop_uses_the_null_row():
    m = _model().eval()
    x = _inputs(b=3, n=12)
    drop = {"genre": torch.tensor([True, False, False])}
    with torch.no_grad():
        out1 = m(**x, drop=drop)
        out2 = m(**{**x, "genre": torch.tensor([2, 2, 2])}, drop=drop)
        real = [m(**{**x, "genre": torch.full((3,), g)})[0] for g in range(3)]
    torch.testing.assert_close(out2[0], out1[0])
    assert (out2[1] - out1[1]).abs().max() > 1e-3  # genre 1 -> 2 matters when not dropped
    for r in real:
        assert (r - out1[0]).abs().max() > 1e-3
    # The null row is row num_genres and only dropped samples reach it.
    m.train()
    m.zero_grad()
    m(**x).square().mean().backward()
    assert m.genre_embed.weight.grad[3].abs().sum() == 0
    m.zero_grad()
    m(**x, drop=drop).square().mean().backward()
    assert m.genre_embed.weight.grad[3].abs().sum() > 0
    assert m.genre_embed.weight.shape == (4, 64)


def test_drop_for_unused_condition_is_a_no_op():
    m = _model(use_ssl=False, use_genre=False).eval()
    x = _inputs()
    x.update(ssl=None, genre=None)
    drop = {"ssl": torch.ones(3, dtype=torch.bool), "genre": torch.ones(3, dtype=torch.bool)}
    with torch.no_grad():
        torch.testing.assert_close(m(**x, drop=drop), m(**x))


# ---------------------------------------------------------------------- SSL normalisation
def test_per_frame_ssl_is_scale_invariant_per_frame():
    x = _inputs(b=2, n=12)
    scale = torch.rand(2, 12, 1) * 10.0 + 0.1
    for mode, invariant in (("per_frame", True), ("none", False), ("release_time", False)):
        m = _model(ssl_norm=mode).eval()
        with torch.no_grad():
            a = m(**x)
            b = m(**{**x, "ssl": x["ssl"] * scale})
        if invariant:
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
        else:
            assert (a - b).abs().max() > 1e-3, mode


def test_release_time_ssl_matches_numpy():
    ssl = torch.randn(2, 12, 3, dtype=torch.float64) * 3.0
    s = ssl.numpy()
    expected = s / np.linalg.norm(s, axis=1, keepdims=True)  # over time, per coordinate
    np.testing.assert_allclose(normalize_ssl(ssl, "release_time").numpy(), expected, rtol=1e-12)
    np.testing.assert_allclose(
        normalize_ssl(ssl, "per_frame").numpy(),
        s / np.linalg.norm(s, axis=2, keepdims=True), rtol=1e-12,
    )
    assert normalize_ssl(ssl, "none") is ssl
    # The model applies it: release_time on raw SSL == "none" on numpy-normalised SSL.
    m_rel = _model(ssl_norm="release_time").eval()
    m_raw = _model(ssl_norm="none").eval()
    m_raw.load_state_dict(m_rel.state_dict())
    x = _inputs(b=2, n=12)
    x["ssl"] = ssl.float()
    with torch.no_grad():
        a = m_rel(**x)
        b = m_raw(**{**x, "ssl": torch.from_numpy(expected).float()})
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    # Zero SSL (e.g. dropped) stays finite.
    assert torch.isfinite(normalize_ssl(torch.zeros(1, 4, 3), "per_frame")).all()
    assert torch.isfinite(normalize_ssl(torch.zeros(1, 4, 3), "release_time")).all()


# ---------------------------------------------------------------------- embeddings
def test_sinusoid_and_positional_encoding():
    d = 8
    pos = np.arange(5)[:, None]
    w = 10000.0 ** (-2.0 * np.arange(d // 2) / d)
    ref = np.empty((5, d))
    ref[:, 0::2] = np.sin(pos * w)
    ref[:, 1::2] = np.cos(pos * w)
    np.testing.assert_allclose(sinusoid(torch.arange(5), d).numpy(), ref, rtol=1e-5, atol=1e-6)
    assert sinusoid(torch.arange(3), 7).shape == (3, 7)
    pe = SinusoidalPositionalEncoding(d, max_len=5)
    x = torch.zeros(2, 4, d)
    np.testing.assert_allclose(pe(x)[1].numpy(), ref[:4], rtol=1e-5, atol=1e-6)
    assert "table" not in pe.state_dict()
    with pytest.raises(ValueError, match="max_len=5"):
        pe(torch.zeros(1, 6, d))
    te = TimestepEmbedding(d)
    t = torch.tensor([0, 999])
    torch.testing.assert_close(te(t), te.mlp(sinusoid(t, d)))


# ---------------------------------------------------------------------- training
def test_attention_goes_through_sdpa_in_training(monkeypatch):
    calls = []
    real = F.scaled_dot_product_attention

    def spy(*args, **kwargs):
        calls.append(args[0].shape)
        return real(*args, **kwargs)

    monkeypatch.setattr(F, "scaled_dot_product_attention", spy)
    m = _model(num_layers=2).train()
    m(**_inputs(b=2, n=6)).sum().backward()
    assert len(calls) == 2  # once per layer
    assert calls[0] == (2, 4, m.num_tokens(6), 16)  # (B, heads, tokens, head dim)


def test_gradients_reach_every_parameter():
    m = _model(dropout=0.1).train()
    x = _inputs(b=4, n=8)
    x["genre"] = torch.tensor([0, 1, 2, 0])
    out = m(**x, drop={"genre": torch.tensor([False, False, False, True])})
    (out - torch.randn_like(out)).square().mean().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    assert (m.genre_embed.weight.grad.abs().sum(dim=1) > 0).all()


def test_overfits_a_tiny_batch():
    m = _model(dropout=0.0)
    x = _inputs(b=2, n=8, seed=3)
    target = torch.randn(2, 8, 300, generator=torch.Generator().manual_seed(4))
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    losses = []
    for _ in range(50):
        opt.zero_grad()
        loss = F.mse_loss(m(**x), target)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert math.isfinite(losses[-1])
    assert losses[-1] < 0.5 * losses[0], (losses[0], losses[-1])


# ---------------------------------------------------------------------- position and conditioning variants
def _encoder_input(m: MOSPADenoiser, x: dict) -> torch.Tensor:
    seen = []
    hook = m.encoder.register_forward_pre_hook(lambda mod, args: seen.append(args[0].detach().clone()))
    m.eval()(**x)
    hook.remove()
    return seen[0]


def _zero_embedders(m: MOSPADenoiser) -> None:
    with torch.no_grad():
        for mod in (m.audio_embed, m.ssl_embed, m.motion_embed, m.genre_embed, m.time_embed):
            for p in mod.parameters():
                p.zero_()
        if hasattr(m, "type_embed"):
            m.type_embed.zero_()


def test_sequence_positions_run_over_all_tokens():
    m = _model()
    _zero_embedders(m)
    x = _inputs(b=2, n=12)
    h = _encoder_input(m, x)
    np.testing.assert_allclose(h[0].numpy(), m.pos_encoding.table[: m.num_tokens(12)].numpy(), atol=1e-6)


def test_frame_positions_align_conditions_with_their_motion_frame():
    n = 12
    m = _model(pos_encoding="frame")
    _zero_embedders(m)
    h = _encoder_input(m, _inputs(b=2, n=n))
    table = m.pos_encoding.table[:n]
    for start in (0, n, 2 * n + 2):  # audio, SSL, motion tokens of frames 0..n-1
        np.testing.assert_allclose(h[0, start:start + n].numpy(), table.numpy(), atol=1e-6)
    # genre and timestep tokens carry no frame code
    np.testing.assert_allclose(h[0, 2 * n:2 * n + 2].numpy(), 0.0, atol=1e-6)
    # the learned stream vectors tell the streams apart
    with torch.no_grad():
        m.type_embed.copy_(torch.arange(5.0)[:, None].expand(5, m.latent_dim))
    h2 = _encoder_input(m, _inputs(b=2, n=n))
    np.testing.assert_allclose((h2 - h)[0, [0, n, 2 * n, 2 * n + 1, 2 * n + 2], 0].numpy(), [0, 1, 2, 3, 4], atol=1e-6)


def _with_and_without(kinds, n=6):
    """Encoder inputs of the same weights without and with add_to_motion=kinds."""
    x = _inputs(b=2, n=n)
    plain, added = _model(), _model(add_to_motion=kinds)
    added.load_state_dict(plain.state_dict())
    return plain, _encoder_input(plain, x), _encoder_input(added, x)


def test_add_to_motion_puts_ssl_and_audio_on_their_own_frame():
    n = 6
    plain, h0, h1 = _with_and_without(["ssl", "audio"], n)
    pe = plain.pos_encoding.table
    audio_tok = h0[:, :n] - pe[:n]
    ssl_tok = h0[:, n:2 * n] - pe[n:2 * n]
    np.testing.assert_allclose((h1 - h0)[:, 2 * n + 2:].numpy(), (audio_tok + ssl_tok).numpy(), atol=1e-5)


def test_add_to_motion_puts_time_and_genre_on_every_motion_token():
    n = 6
    plain, h0, h1 = _with_and_without(["time", "genre"], n)
    genre_tok, time_tok = h0[:, 2 * n] - plain.pos_encoding.table[2 * n], h0[:, 2 * n + 1] - plain.pos_encoding.table[2 * n + 1]
    np.testing.assert_allclose((h1 - h0)[:, 2 * n + 2:].numpy(), (genre_tok + time_tok)[:, None].expand(2, n, -1).numpy(),
                               atol=1e-5)
    np.testing.assert_allclose((h1 - h0)[:, : 2 * n + 2].numpy(), 0.0, atol=1e-6)
    with pytest.raises(ValueError, match="add_to_motion"):
        _model(add_to_motion=["pose"])
    with pytest.raises(ValueError, match="add_to_motion"):
        _model(add_to_motion=["ssl"], use_ssl=False)
    with pytest.raises(ValueError, match="add_to_motion"):
        _model(add_to_motion=["genre"], use_genre=False)
    with pytest.raises(ValueError, match="pos_encoding"):
        _model(pos_encoding="rotary")


def test_add_to_motion_puts_the_window_mean_audio_on_every_motion_token():
    n = 6
    plain, h0, h1 = _with_and_without(["audio_mean"], n)
    audio_tok = h0[:, :n] - plain.pos_encoding.table[:n]
    mean = audio_tok.mean(dim=1, keepdim=True).expand(2, n, -1)
    np.testing.assert_allclose((h1 - h0)[:, 2 * n + 2:].numpy(), mean.numpy(), atol=1e-5)
    np.testing.assert_allclose((h1 - h0)[:, : 2 * n + 2].numpy(), 0.0, atol=1e-6)
    # a clip-level summary: every motion token gets the same vector, and it follows the audio
    assert not torch.allclose(audio_tok[:, :1], audio_tok[:, 1:2])


def test_without_condition_tokens_the_motion_tokens_carry_every_condition():
    """condition_tokens=False: the encoder sees the T motion tokens alone, each its motion
    embedding plus the timestep, genre, and its own frame's audio and SSL embeddings (built by
    hand from the same embedders), plus the sinusoid of its frame; every condition still moves
    the output."""
    n = 6
    kinds = ["time", "genre", "ssl", "audio"]
    x = _inputs(b=2, n=n)
    full, lean = _model(add_to_motion=kinds), _model(add_to_motion=kinds, condition_tokens=False)
    lean.load_state_dict(full.state_dict())
    assert lean.num_tokens(n) == n and full.num_tokens(n) == 3 * n + 2
    h = _encoder_input(lean, x)
    assert h.shape == (2, n, SMALL["latent_dim"])
    with torch.no_grad():
        d = x["ssl"] / x["ssl"].norm(dim=-1, keepdim=True)
        by_hand = (lean.motion_embed(x["x_t"]) + lean.audio_embed(x["audio"]) + lean.ssl_embed(d)
                   + lean.genre_embed(x["genre"])[:, None] + lean.time_embed(x["t"])[:, None]
                   + lean.pos_encoding.table[:n])
    np.testing.assert_allclose(h.numpy(), by_hand.numpy(), atol=1e-5)
    # the same motion tokens as the full layout's (its last n), without the 2n + 2 before them
    np.testing.assert_allclose((h - lean.pos_encoding.table[:n]).numpy(),
                               (_encoder_input(full, x)[:, 2 * n + 2:] - full.pos_encoding.table[2 * n + 2:3 * n + 2]).numpy(),
                               atol=1e-5)
    lean.eval()
    base = lean(**x)
    for key, change in (("audio", lambda v: v.index_fill(1, torch.tensor([3]), 5.0)),
                        ("ssl", lambda v: -v), ("genre", lambda v: (v + 1) % 3), ("t", lambda v: (v + 500) % 1000)):
        moved = lean(**{**x, key: change(x[key])})
        assert (moved - base).abs().max() > 1e-4, key
    # frame 3's audio reaches frame 3's token directly: the encoder input moves there only
    h3 = _encoder_input(lean, {**x, "audio": x["audio"].index_fill(1, torch.tensor([3]), 5.0)})
    frames_moved = (h3 - h).abs().amax(dim=(0, 2)) > 1e-6
    assert frames_moved.tolist() == [False, False, False, True, False, False]
    with pytest.raises(ValueError, match=r"condition_tokens=False.*lacks \['ssl'\]"):
        _model(add_to_motion=["time", "genre", "audio"], condition_tokens=False)
    with pytest.raises(ValueError, match=r"lacks \['time', 'genre'\]"):
        _model(add_to_motion=["ssl", "audio"], condition_tokens=False)
    # a condition the model does not use need not be added
    assert _model(add_to_motion=["time", "audio"], condition_tokens=False, use_ssl=False, use_genre=False).num_tokens(n) == n


def test_condition_stride_pools_the_audio_and_ssl_tokens_over_runs_of_frames():
    """condition_stride=4 on 10 frames: 3 audio and 3 SSL tokens, each the mean of its run's
    per-frame embeddings (frames 0-3, 4-7, 8-9, by numpy), then genre, timestep and the 10
    motion tokens, which are those of the full layout."""
    n, k = 10, 4
    x = _inputs(b=2, n=n)
    full, pooled = _model(add_to_motion=["ssl", "audio"]), _model(add_to_motion=["ssl", "audio"], condition_stride=k)
    pooled.load_state_dict(full.state_dict())
    assert pooled.num_tokens(n) == n + 3 * 2 + 2 and pooled.num_tokens(240) == 240 + 60 * 2 + 2
    h, hf = _encoder_input(pooled, x), _encoder_input(full, x)
    pe, runs = pooled.pos_encoding.table, [(0, 4), (4, 8), (8, 10)]
    audio_tok = (hf[:, :n] - pe[:n]).numpy()
    ssl_tok = (hf[:, n:2 * n] - pe[n:2 * n]).numpy()
    by_numpy = np.concatenate([np.stack([tok[:, a:b].mean(axis=1) for a, b in runs], axis=1) for tok in (audio_tok, ssl_tok)], axis=1)
    np.testing.assert_allclose((h[:, :6] - pe[:6]).numpy(), by_numpy, atol=1e-5)
    # genre, timestep and motion tokens: the full layout's, at their new positions
    np.testing.assert_allclose((h[:, 6:] - pe[6:n + 8]).numpy(), (hf[:, 2 * n:] - pe[2 * n:3 * n + 2]).numpy(), atol=1e-5)
    assert pooled.eval()(**x).shape == (2, n, 300) and "condition_stride=4" in repr(pooled)
    # pos_encoding=frame: a pooled token is the mean of its frames' (embedding + sinusoid)
    framed = _model(pos_encoding="frame", condition_stride=k)
    hfr = _encoder_input(framed, x)
    with torch.no_grad():
        per_frame = framed.audio_embed(x["audio"]) + framed.pos_encoding.table[:n] + framed.type_embed[0]
    np.testing.assert_allclose(hfr[:, 2].numpy(), per_frame[:, 8:10].mean(dim=1).numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="condition_stride"):
        _model(condition_stride=0)


def test_relative_ssl_embed_is_an_mlp_of_each_frame_and_the_first():
    """ssl_embed=relative: SSL token i = MLP([dir_i, dir_0]) (unit directions), checked against
    the MLP applied by hand; the release's linear embed is unchanged by the option existing."""
    n = 5
    x = _inputs(b=2, n=n)
    m = _model(ssl_embed="relative")
    assert isinstance(m.ssl_embed, torch.nn.Sequential) and m.ssl_embed[0].in_features == 6
    h = _encoder_input(m, x)
    d = x["ssl"] / x["ssl"].norm(dim=-1, keepdim=True)
    feats = torch.cat((d, d[:, :1].expand(-1, n, -1)), dim=-1)
    lin1, lin2 = m.ssl_embed[0], m.ssl_embed[2]
    by_hand = torch.nn.functional.silu(feats @ lin1.weight.T + lin1.bias) @ lin2.weight.T + lin2.bias
    np.testing.assert_allclose((h[:, n:2 * n] - m.pos_encoding.table[n:2 * n]).detach().numpy(),
                               by_hand.detach().numpy(), atol=1e-5)
    # a change of the first frame's SSL moves every SSL token (the linear embed: only frame 0's)
    x2 = {**x, "ssl": x["ssl"].clone()}
    x2["ssl"][:, 0] = torch.tensor([1.0, 0.0, 0.0])
    moved = (_encoder_input(m, x2) - h)[:, n:2 * n].abs().amax(dim=(0, 2))
    assert bool((moved > 1e-4).all())
    lin = _model()
    moved = (_encoder_input(lin, x2) - _encoder_input(lin, x))[:, n:2 * n].abs().amax(dim=(0, 2))
    assert moved[0] > 1e-4 and bool((moved[1:] < 1e-6).all())
    with pytest.raises(ValueError, match="ssl_embed"):
        _model(ssl_embed="conv")
