"""The evaluator's CPU GRU (mospa.evaluation.evaluator.gru) computes nn.GRU's function and gradients."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from mospa.evaluation.evaluator.encoders import AudioEncoder, MotionEncoder
from mospa.evaluation.evaluator.gru import covered, gru


def _grads(out, h_n, g_out, g_h, inputs):
    loss = (out * g_out).sum() + (h_n * g_h).sum()
    return torch.autograd.grad(loss, inputs)


@pytest.mark.parametrize("layers,bidirectional,with_h0", [
    (1, True, False), (1, True, True), (1, False, True), (2, True, True), (3, False, False),
])
def test_gru_matches_nn_gru_outputs_and_every_gradient(layers, bidirectional, with_h0):
    torch.manual_seed(layers * 10 + bidirectional)
    m = nn.GRU(6, 5, num_layers=layers, batch_first=True, bidirectional=bidirectional).double()
    d = 2 if bidirectional else 1
    x = torch.randn(3, 13, 6, dtype=torch.double, requires_grad=True)
    h0 = torch.randn(layers * d, 3, 5, dtype=torch.double, requires_grad=True) if with_h0 else None
    inputs = [x, *m.parameters()] + ([h0] if with_h0 else [])
    assert covered(m, x)
    ref_out, ref_h = m(x, h0)
    out, h_n = gru(m, x, h0)
    assert out.shape == ref_out.shape and h_n.shape == ref_h.shape
    torch.testing.assert_close(out, ref_out, rtol=0, atol=1e-12)
    torch.testing.assert_close(h_n, ref_h, rtol=0, atol=1e-12)
    g_out, g_h = torch.randn_like(out), torch.randn_like(h_n)
    for got, want in zip(_grads(out, h_n, g_out, g_h, inputs), _grads(ref_out, ref_h, g_out, g_h, inputs)):
        torch.testing.assert_close(got, want, rtol=0, atol=1e-10)


def test_gru_gradient_through_the_final_state_only():
    # The evaluator reads only h_n: the output sequence gets no gradient (None in backward).
    torch.manual_seed(0)
    m = nn.GRU(4, 3, batch_first=True, bidirectional=True).double()
    x = torch.randn(2, 9, 4, dtype=torch.double, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x_: gru(m, x_)[1], (x,))
    got = torch.autograd.grad(gru(m, x)[1].pow(2).sum(), [x, *m.parameters()])
    want = torch.autograd.grad(m(x)[1].pow(2).sum(), [x, *m.parameters()])
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


def test_gru_falls_back_to_nn_gru_where_not_covered():
    m = nn.GRU(4, 3, num_layers=2, dropout=0.5, batch_first=True, bidirectional=True)
    x = torch.randn(2, 5, 4)
    assert not covered(m.train(), x)  # inter-layer dropout in training
    assert covered(m.eval(), x)
    with torch.no_grad():
        assert not covered(m, x)  # no gradients: nn.GRU's C++ loop is the fast one
        torch.testing.assert_close(gru(m, x)[1], m(x)[1])
    assert not covered(nn.GRU(4, 3, batch_first=False), x)


def test_encoders_give_the_nn_gru_embedding_and_gradients():
    torch.manual_seed(1)
    audio = AudioEncoder(7, audio_hidden=12, gru_hidden=6, gru_layers=2).double()
    motion = MotionEncoder(motion_latent=8, motion_layers=1, motion_heads=2, motion_ff=16, dropout=0.0,
                           gru_hidden=6, gru_layers=1).double()
    a_in = (torch.randn(2, 11, 7, dtype=torch.double), torch.randn(2, 11, 3, dtype=torch.double),
            torch.tensor([0, 2]))
    m_in = torch.randn(2, 11, 300, dtype=torch.double)
    e_a, e_m = audio(*a_in), motion(m_in)
    loss = e_a.pow(2).sum() + (e_m * e_a.detach()).sum()
    got = torch.autograd.grad(loss, [*audio.parameters(), *motion.parameters()], allow_unused=True)
    # The same encoders with nn.GRU's own forward, as on CUDA.
    _, ha = audio.gru(audio.gru_input(*a_in))
    _, hm = motion.gru(motion.features(m_in))
    ref_a, ref_m = torch.cat([ha[-2], ha[-1]], -1), torch.cat([hm[-2], hm[-1]], -1)
    torch.testing.assert_close(e_a, ref_a, rtol=0, atol=1e-12)
    torch.testing.assert_close(e_m, ref_m, rtol=0, atol=1e-12)
    ref_loss = ref_a.pow(2).sum() + (ref_m * ref_a.detach()).sum()
    want = torch.autograd.grad(ref_loss, [*audio.parameters(), *motion.parameters()], allow_unused=True)
    for a, b in zip(got, want):
        if b is None:  # parameters the loss does not reach (the motion decoder)
            assert a is None
        else:
            torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


def test_gru_input_without_gradient_still_trains_the_weights():
    # After the evaluator's front is frozen its GRU input needs no gradient: only the weights get one.
    torch.manual_seed(2)
    m = nn.GRU(4, 3, batch_first=True, bidirectional=True).double()
    x = torch.randn(2, 7, 4, dtype=torch.double)
    got = torch.autograd.grad(gru(m, x)[1].sum(), list(m.parameters()))
    want = torch.autograd.grad(m(x)[1].sum(), list(m.parameters()))
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)
