"""The denoiser's Transformer encoder, the same function as `nn.TransformerEncoder`, faster on CPU.

`Encoder(EncoderLayer(...), num_layers, norm)` computes exactly what
`nn.TransformerEncoder(nn.TransformerEncoderLayer(..., batch_first=True), num_layers, norm)`
computes, with the same parameter names (`layers.{i}.self_attn.in_proj_weight`, ...,
`layers.{i}.linear1.weight`, `norm.weight`), so state dicts load either way, and the same
initialisation (same RNG draws in the same order; every layer a copy of the first, as
`nn.TransformerEncoder` deep-copies its layer).

What is different is only how attention runs:
- eval, or attention dropout 0: `F.scaled_dot_product_attention`, which on CPU takes the fused
  (flash) kernel, forward and backward, without materialising the N x N attention map;
- training with attention dropout p > 0 on CPU: `dropout_attention`, softmax(q k^T / sqrt(d))
  with each attention weight independently zeroed with probability p and the rest scaled by
  1 / (1 - p) (what the math path of `scaled_dot_product_attention` computes; PyTorch's CPU
  flash kernel has no dropout). It runs over a few heads at a time so the maps stay in cache,
  and draws the mask with `mospa.models.dropout.keep_mask` instead of the serial `bernoulli_`
  (the same distribution, to within 2^-33);
- on other devices with p > 0: `F.scaled_dot_product_attention(dropout_p=p)` (CUDA's fused
  kernels support dropout).

The residual and feed-forward dropouts are `mospa.models.dropout.Dropout` (nn.Dropout's
function, the fast mask on CPU). The attention dropout probability (`attn_dropout`) may differ
from theirs (`dropout`); nn.TransformerEncoderLayer uses one value for all.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mospa.models.dropout import Dropout, keep_mask

# Attention maps per chunk in `dropout_attention`: about 2M weights (8 MB in float32).
_CHUNK_ELEMENTS = 1 << 21


class _DropoutAttention(torch.autograd.Function):
    """softmax(q k^T * scale) with dropout p on the weights, times v; chunked over heads."""

    @staticmethod
    def forward(ctx, q: Tensor, k: Tensor, v: Tensor, p: float, scale: float) -> Tensor:
        b, h, n, d = q.shape
        bh = b * h
        qf = (q * scale).reshape(bh, n, d)
        kt = k.reshape(bh, n, d).transpose(1, 2)
        vf = v.reshape(bh, n, d)
        c = max(1, min(bh, _CHUNK_ELEMENTS // (n * n)))
        # For backward: the softmax weights P and the weights after dropout P' = P * keep
        # (enough for it: P * (keep * dP') = P' * dP'). The 0/1 mask is a float: multiplying
        # by it is several times faster on CPU than masked_fill with a bool one.
        attn = q.new_empty(bh, n, n)
        dropped = q.new_empty(bh, n, n)
        out = q.new_empty(bh, n, d)
        buf = q.new_empty(c, n, n)
        keep = q.new_empty(c, n, n)
        for i in range(0, bh, c):
            j = min(i + c, bh)
            s, m = buf[: j - i], keep[: j - i]
            torch.bmm(qf[i:j], kt[i:j], out=s)
            torch.ops.aten._softmax.out(s, -1, False, out=attn[i:j])
            keep_mask(m.shape, p, out=m)
            torch.mul(attn[i:j], m, out=dropped[i:j])
            torch.bmm(dropped[i:j], vf[i:j], out=out[i:j])
        out.mul_(1.0 / (1.0 - p))
        ctx.save_for_backward(qf, kt, vf, attn, dropped)
        ctx.p, ctx.scale, ctx.chunk, ctx.shape = p, scale, c, (b, h, n, d)
        return out.view(b, h, n, d)

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        qf, kt, vf, attn, dropped = ctx.saved_tensors
        b, h, n, d = ctx.shape
        bh, c = b * h, ctx.chunk
        g = grad_out.reshape(bh, n, d) * (1.0 / (1.0 - ctx.p))
        dq, dk, dv = (torch.empty_like(vf) for _ in range(3))
        buf = attn.new_empty(c, n, n)
        buf2 = attn.new_empty(c, n, n)
        for i in range(0, bh, c):
            j = min(i + c, bh)
            s, t = buf[: j - i], buf2[: j - i]
            torch.bmm(dropped[i:j].transpose(1, 2), g[i:j], out=dv[i:j])
            torch.bmm(g[i:j], vf[i:j].transpose(1, 2), out=t)  # grad wrt P'
            # grad wrt the scores: P * (dP - rowsum(P * dP)) with dP = keep * dP', and
            # P * dP = P' * dP'.
            t.mul_(dropped[i:j])
            torch.addcmul(t, attn[i:j], t.sum(-1, keepdim=True), value=-1.0, out=s)
            torch.bmm(s, kt[i:j].transpose(1, 2), out=dq[i:j])
            torch.bmm(s.transpose(1, 2), qf[i:j], out=dk[i:j])
        dq.mul_(ctx.scale)  # dk = ds^T (q * scale) needs none: qf holds the scale
        return dq.view(b, h, n, d), dk.view(b, h, n, d), dv.view(b, h, n, d), None, None


@torch.compiler.disable  # numpy draws the mask: not traceable (torch.compile runs it eagerly)
def dropout_attention(q: Tensor, k: Tensor, v: Tensor, p: float) -> Tensor:
    """(B, H, N, D) q, k, v -> (B, H, N, D): attention with dropout p on the weights.

    The function of `F.scaled_dot_product_attention(q, k, v, dropout_p=p)` (no mask, not
    causal); p = 0 goes to that call. CPU only for p > 0 (see the module docstring).
    """
    if p == 0.0:
        return F.scaled_dot_product_attention(q, k, v)
    if not 0.0 < p < 1.0:
        raise ValueError(f"dropout_attention: p must be in [0, 1), got {p}")
    return _DropoutAttention.apply(q, k, v, float(p), 1.0 / math.sqrt(q.shape[-1]))


class SelfAttention(nn.Module):
    """Multi-head self-attention with `nn.MultiheadAttention`'s parameters and initialisation
    (packed in_proj_weight / in_proj_bias, out_proj), batch first: x (B, N, E) -> (B, N, E)."""

    batch_first = True

    def __init__(self, embed_dim: int, num_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        if embed_dim % num_heads:
            raise ValueError(f"embed_dim ({embed_dim}) must be divisible by num_heads ({num_heads})")
        self.embed_dim = int(embed_dim)
        self.num_heads = int(num_heads)
        self.head_dim = self.embed_dim // self.num_heads
        self.dropout = float(dropout)
        self.in_proj_weight = nn.Parameter(torch.empty(3 * embed_dim, embed_dim))
        self.in_proj_bias = nn.Parameter(torch.empty(3 * embed_dim))
        self.out_proj = nn.Linear(embed_dim, embed_dim)
        # nn.MultiheadAttention._reset_parameters, in its order (after out_proj's own init).
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.constant_(self.in_proj_bias, 0.0)
        nn.init.constant_(self.out_proj.bias, 0.0)

    def forward(self, x: Tensor) -> Tensor:
        b, n, e = x.shape
        qkv = F.linear(x, self.in_proj_weight, self.in_proj_bias)
        q, k, v = qkv.view(b, n, 3, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4).unbind(0)
        p = self.dropout if self.training else 0.0
        if p > 0.0 and x.device.type == "cpu":
            o = dropout_attention(q, k, v, p)
        else:
            o = F.scaled_dot_product_attention(q, k, v, dropout_p=p)
        return self.out_proj(o.transpose(1, 2).reshape(b, n, e))

    def extra_repr(self) -> str:
        return f"embed_dim={self.embed_dim}, num_heads={self.num_heads}, dropout={self.dropout}"


_ACTIVATIONS = {"gelu": F.gelu, "relu": F.relu}


class EncoderLayer(nn.Module):
    """nn.TransformerEncoderLayer(batch_first=True) with its parameter names and init, plus a
    separate attention dropout (`attn_dropout`, default: `dropout`)."""

    def __init__(
        self,
        d_model: int,
        nhead: int,
        dim_feedforward: int = 2048,
        dropout: float = 0.1,
        activation: str = "relu",
        norm_first: bool = False,
        attn_dropout: float | None = None,
        layer_norm_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(_ACTIVATIONS)}, got {activation!r}")
        attn_dropout = dropout if attn_dropout is None else attn_dropout
        # Construction order = nn.TransformerEncoderLayer's (the same RNG draws).
        self.self_attn = SelfAttention(d_model, nhead, attn_dropout)
        self.linear1 = nn.Linear(d_model, dim_feedforward)
        self.dropout = Dropout(dropout)
        self.linear2 = nn.Linear(dim_feedforward, d_model)
        self.norm_first = bool(norm_first)
        self.norm1 = nn.LayerNorm(d_model, eps=layer_norm_eps)
        self.norm2 = nn.LayerNorm(d_model, eps=layer_norm_eps)
        self.dropout1 = Dropout(dropout)
        self.dropout2 = Dropout(dropout)
        self.activation = _ACTIVATIONS[activation]

    def _ff(self, x: Tensor) -> Tensor:
        return self.dropout2(self.linear2(self.dropout(self.activation(self.linear1(x)))))

    def forward(self, x: Tensor) -> Tensor:
        if self.norm_first:
            x = x + self.dropout1(self.self_attn(self.norm1(x)))
            return x + self._ff(self.norm2(x))
        x = self.norm1(x + self.dropout1(self.self_attn(x)))
        return self.norm2(x + self._ff(x))


class Encoder(nn.Module):
    """num_layers deep copies of `layer` (as nn.TransformerEncoder), then `norm` if given."""

    def __init__(self, layer: EncoderLayer, num_layers: int, norm: nn.Module | None = None) -> None:
        super().__init__()
        self.layers = nn.ModuleList([copy.deepcopy(layer) for _ in range(num_layers)])
        self.num_layers = int(num_layers)
        self.norm = norm

    def forward(self, x: Tensor) -> Tensor:
        for layer in self.layers:
            x = layer(x)
        return x if self.norm is None else self.norm(x)


__all__ = ["Encoder", "EncoderLayer", "SelfAttention", "dropout_attention"]
