"""The evaluator's GRUs on CPU: ``nn.GRU``'s function with a backward that costs a few ops a frame.

On CPU, autograd through ``nn.GRU`` records every gate of every frame (about 15 nodes a frame
and direction), so the evaluator's backward runs thousands of tiny ops: at the demo size (batch
16, 240 frames, hidden 64) it was 85% of an evaluator step. :func:`gru` computes the same
function with one :class:`torch.autograd.Function` per layer:

- **forward**: the input projections of every frame in one batched product, then the
  recurrence without autograd, both directions in one batched product a frame, keeping each
  frame's gates for the backward (as fast as ``nn.GRU``'s own C++ loop run twice, once per
  direction, followed by a recomputation of the gates; measured, and simpler);
- **backward**: the gradient reaching ``h[t-1]`` is linear in the one reaching ``h[t]``, with
  per-frame coefficients that are all known after the forward, so the loop over frames is a
  multiply, an add and one batched product (both directions together) a frame; the weight
  and input gradients are then single products over all frames.

The equations are ``nn.GRU``'s (gates r, z, n in its weight order)::

    r = s(W_ir x + b_ir + W_hr h + b_hr)     z = s(W_iz x + b_iz + W_hz h + b_hz)
    n = tanh(W_in x + b_in + r * (W_hn h + b_hn))     h' = (1 - z) * n + z * h

The parameters stay those of the ``nn.GRU`` module (state dicts and evaluator files do not
change). CUDA keeps ``nn.GRU`` (cuDNN), as does anything without gradients or outside what this
covers (``batch_first`` layers without projections, biases, or inter-layer dropout in training).
``tests/test_evaluator_gru.py`` checks outputs and every gradient against ``nn.GRU``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def _layer_weights(gru: nn.GRU, layer: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(D, 3H, In), (D, 3H, H), (D, 3H), (D, 3H) of one layer, directions stacked."""
    sfx = [f"_l{layer}"] + ([f"_l{layer}_reverse"] if gru.bidirectional else [])
    get = lambda name: torch.stack([getattr(gru, name + s) for s in sfx])  # noqa: E731
    return get("weight_ih"), get("weight_hh"), get("bias_ih"), get("bias_hh")


def _flip_reverse(a: Tensor) -> Tensor:
    """(D, B, T, ...) with direction 1 (if any) reversed in time."""
    if a.shape[0] == 1:
        return a
    return torch.stack([a[0], a[1].flip(1)])


class _GRULayer(torch.autograd.Function):
    """One GRU layer, all its directions: x (B, T, In) -> outputs (D, B, T, H) in each
    direction's own time order, and the final states (D, B, H)."""

    @staticmethod
    def forward(ctx, x, h0, w_ih, w_hh, b_ih, b_hh):
        ctx.set_materialize_grads(False)
        d, g3, _ = w_ih.shape
        hid = g3 // 3
        bsz, steps, _ = x.shape
        xs = torch.stack([x, x.flip(1)])[:d]  # (D, B, T, In), each direction in its own order
        gi = torch.baddbmm(b_ih[:, None], xs.reshape(d, bsz * steps, -1), w_ih.transpose(1, 2))
        gi = gi.view(d, bsz, steps, g3)
        whh_t = w_hh.transpose(1, 2)
        bhh = b_hh[:, None]
        hs = x.new_empty(d, bsz, steps, hid)
        gates = x.new_empty(d, bsz, steps, g3)  # r, z, n
        ghn = x.new_empty(d, bsz, steps, hid)  # W_hn h + b_hn
        # Per-frame views, made once (slicing inside the loop cost as much as the arithmetic).
        gi_rz, gi_n = gi[..., :2 * hid].unbind(2), gi[..., 2 * hid:].unbind(2)
        g_rz, g_n = gates[..., :2 * hid].unbind(2), gates[..., 2 * hid:].unbind(2)
        g_z, ghn_t, hs_t = gates[..., hid:2 * hid].unbind(2), ghn.unbind(2), hs.unbind(2)
        h = h0
        for t in range(steps):
            gh = torch.baddbmm(bhh, h, whh_t)
            r = torch.sigmoid(torch.add(gi_rz[t], gh[..., :2 * hid], out=g_rz[t]), out=g_rz[t])[..., :hid]
            ghn_t[t].copy_(gh[..., 2 * hid:])
            n = torch.tanh(torch.addcmul(gi_n[t], r, ghn_t[t], out=g_n[t]), out=g_n[t])
            h = torch.addcmul(n, g_z[t], h - n, out=hs_t[t])
        ctx.save_for_backward(xs, h0, w_ih, w_hh, hs, gates, ghn)
        return hs, h.clone()

    @staticmethod
    def backward(ctx, g_out, g_last):
        xs, h0, w_ih, w_hh, hs, gates, ghn = ctx.saved_tensors
        d, bsz, steps, hid = hs.shape
        prev = torch.cat([h0.unsqueeze(2), hs[:, :, :-1]], dim=2)  # h[t-1], (D, B, T, H)
        r, z, n = gates[..., :hid], gates[..., hid:2 * hid], gates[..., 2 * hid:]
        # d(pre-activations) = dh * coefficient, per gate: n's (1-z)(1-n^2), z's (h_prev-n) z(1-z),
        # r's n's times ghn r(1-r); the hidden part of n's pre-activation is scaled by r.
        a_n = (1 - z) * (1 - n * n)
        coef_i = torch.cat([a_n * ghn * r * (1 - r), (prev - n) * z * (1 - z), a_n], dim=-1)
        coef_h = torch.cat([coef_i[..., :2 * hid], a_n * r], dim=-1)
        dh = g_last.clone() if g_last is not None else torch.zeros_like(h0)
        dhs = torch.empty_like(hs)  # gradient reaching h[t] along every path
        coef_h3 = coef_h.view(d, bsz, steps, 3, hid)
        c_t, z_t, dhs_t = coef_h3.unbind(2), z.unbind(2), dhs.unbind(2)
        go_t = g_out.unbind(2) if g_out is not None else None
        dgh = hs.new_empty(d, bsz, 3, hid)
        for t in range(steps - 1, -1, -1):
            if go_t is not None:
                dh = torch.add(dh, go_t[t], out=dhs_t[t])
            else:
                dhs_t[t].copy_(dh)
            torch.mul(dh.unsqueeze(2), c_t[t], out=dgh)
            dh = torch.baddbmm(dh * z_t[t], dgh.view(d, bsz, 3 * hid), w_hh)  # dh[t-1]
        d_h0 = dh
        flat = lambda a: a.reshape(d, bsz * steps, -1)  # noqa: E731
        dgi = flat(dhs.unsqueeze(3) * coef_i.view(d, bsz, steps, 3, hid))  # (D, BT, 3H)
        dgh = flat(dhs.unsqueeze(3) * coef_h3)
        d_w_ih = torch.bmm(dgi.transpose(1, 2), flat(xs))
        d_w_hh = torch.bmm(dgh.transpose(1, 2), flat(prev))
        d_b_ih, d_b_hh = dgi.sum(1), dgh.sum(1)
        dx = None
        if ctx.needs_input_grad[0]:  # (not after the evaluator's front is frozen)
            dxs = torch.bmm(dgi, w_ih).view(d, bsz, steps, -1)
            dx = dxs[0] if d == 1 else dxs[0] + dxs[1].flip(1)
        return dx, d_h0, d_w_ih, d_w_hh, d_b_ih, d_b_hh


def covered(gru: nn.GRU, x: Tensor) -> bool:
    """Whether :func:`gru` takes its own path for this module and input."""
    return (
        x.device.type == "cpu" and torch.is_grad_enabled() and gru.batch_first and gru.bias
        and getattr(gru, "proj_size", 0) == 0 and x.dim() == 3
        and (gru.num_layers == 1 or gru.dropout == 0.0 or not gru.training)
    )


def gru(module: nn.GRU, x: Tensor, h0: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """``module(x, h0)`` (batch_first): output (B, T, D * H) and final states (layers * D, B, H)."""
    if not covered(module, x):
        return module(x, h0)
    d = 2 if module.bidirectional else 1
    hid = module.hidden_size
    if h0 is None:
        h0 = x.new_zeros(module.num_layers * d, x.shape[0], hid)
    inp, finals = x, []
    for layer in range(module.num_layers):
        w = _layer_weights(module, layer)
        hs, last = _GRULayer.apply(inp, h0[layer * d:(layer + 1) * d], *w)
        finals.append(last)
        hs = _flip_reverse(hs)  # both directions in input order
        inp = hs.permute(1, 2, 0, 3).reshape(x.shape[0], x.shape[1], d * hid)
    return inp, torch.cat(finals)


__all__ = ["covered", "gru"]
