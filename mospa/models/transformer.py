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
  saves them for backward one tensor per chunk (a tensor over 32 MB is a fresh mmap, page
  faults and all, every step), and draws the mask with `mospa.models.dropout.keep_mask`
  instead of the serial `bernoulli_` (the same distribution, to within 2^-33);
- on other devices with p > 0: `F.scaled_dot_product_attention(dropout_p=p)` (CUDA's fused
  kernels support dropout).

`Encoder.forward(x, last=Q)` returns only the last Q tokens' outputs, the values of
`forward(x)[:, -Q:]`, and the last layer then computes queries, attention rows, norms and the
feed-forward for those Q tokens alone (MOSPA reads its prediction off the last T of 3T + 2
tokens: at T = 240 this skips about two thirds of the last layer's work).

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
        b, h, nq, d = q.shape
        nk = k.shape[2]
        bh = b * h
        qf = (q * scale).reshape(bh, nq, d)
        kt = k.reshape(bh, nk, d).transpose(1, 2)
        vf = v.reshape(bh, nk, d)
        c = max(1, min(bh, _CHUNK_ELEMENTS // (nq * nk)))
        # For backward: the softmax weights P and the weights after dropout P' = P * keep
        # (enough for it: P * (keep * dP') = P' * dP'), one tensor per chunk of heads: a map
        # over 32 MB comes from a fresh mmap every step (glibc's largest heap block), and its
        # page faults cost about 4x writing it (0.05 s for the demo's 133 MB maps), while
        # chunk-sized blocks are reused from the heap. The 0/1 mask is a float: multiplying
        # by it is several times faster on CPU than masked_fill with a bool one.
        out = q.new_empty(bh, nq, d)
        keep = q.new_empty(c, nq, nk)
        attn, dropped = [], []
        for i in range(0, bh, c):
            j = min(i + c, bh)
            s, m = q.new_empty(j - i, nq, nk), keep[: j - i]
            torch.bmm(qf[i:j], kt[i:j], out=s)
            torch.ops.aten._softmax.out(s, -1, False, out=s)
            keep_mask(m.shape, p, out=m)
            attn.append(s)
            dropped.append(torch.mul(s, m))
            torch.bmm(dropped[-1], vf[i:j], out=out[i:j])
        # For backward also out = P' V (before the 1 / (1 - p) scale): rowsum(P' * dP') with
        # dP' = g V^T is rowsum(g * out), a (B H, Nq, D) product instead of a pass over the maps.
        ctx.save_for_backward(qf, kt, vf, out.clone(), *attn, *dropped)
        out.mul_(1.0 / (1.0 - p))
        ctx.p, ctx.scale, ctx.chunk, ctx.shape = p, scale, c, (b, h, nq, nk, d)
        return out.view(b, h, nq, d)

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        qf, kt, vf, raw, *maps = ctx.saved_tensors
        attn, dropped = maps[: len(maps) // 2], maps[len(maps) // 2:]
        b, h, nq, nk, d = ctx.shape
        bh, c = b * h, ctx.chunk
        g = grad_out.reshape(bh, nq, d) * (1.0 / (1.0 - ctx.p))
        rowsum = (g * raw).sum(-1, keepdim=True)  # rowsum(P' * dP'), see forward
        dq = torch.empty_like(qf)
        dk, dv = torch.empty_like(vf), torch.empty_like(vf)
        buf = qf.new_empty(c, nq, nk)
        buf2 = qf.new_empty(c, nq, nk)
        for n, i in enumerate(range(0, bh, c)):
            j = min(i + c, bh)
            s, t = buf[: j - i], buf2[: j - i]
            torch.bmm(dropped[n].transpose(1, 2), g[i:j], out=dv[i:j])
            torch.bmm(g[i:j], vf[i:j].transpose(1, 2), out=t)  # grad wrt P'
            # grad wrt the scores: P * (dP - rowsum(P * dP)) with dP = keep * dP', and
            # P * dP = P' * dP'.
            t.mul_(dropped[n])
            torch.addcmul(t, attn[n], rowsum[i:j], value=-1.0, out=s)
            torch.bmm(s, kt[i:j].transpose(1, 2), out=dq[i:j])
            torch.bmm(s.transpose(1, 2), qf[i:j], out=dk[i:j])
        dq.mul_(ctx.scale)  # dk = ds^T (q * scale) needs none: qf holds the scale
        return dq.view(b, h, nq, d), dk.view(b, h, nk, d), dv.view(b, h, nk, d), None, None


@torch.compiler.disable  # numpy draws the mask: not traceable (torch.compile runs it eagerly)
def dropout_attention(q: Tensor, k: Tensor, v: Tensor, p: float) -> Tensor:
    """(B, H, Nq, D) q, (B, H, Nk, D) k, v -> (B, H, Nq, D): attention with dropout p on the weights.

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

    def forward(self, x: Tensor, queries: int | None = None) -> Tensor:
        """x (B, N, E) -> (B, N, E); with `queries` = Q, only the last Q tokens' outputs
        (B, Q, E), attending to all N (the same values as the last Q rows of the full call)."""
        b, n, e = x.shape
        h, d = self.num_heads, self.head_dim
        if queries is None or queries >= n:
            qkv = F.linear(x, self.in_proj_weight, self.in_proj_bias)
            q, k, v = qkv.view(b, n, 3, h, d).permute(2, 0, 3, 1, 4).unbind(0)
            nq = n
        else:
            nq = int(queries)
            q = F.linear(x[:, n - nq:], self.in_proj_weight[:e], self.in_proj_bias[:e])
            q = q.view(b, nq, h, d).transpose(1, 2)
            kv = F.linear(x, self.in_proj_weight[e:], self.in_proj_bias[e:])
            k, v = kv.view(b, n, 2, h, d).permute(2, 0, 3, 1, 4).unbind(0)
        p = self.dropout if self.training else 0.0
        if p > 0.0 and x.device.type == "cpu":
            o = dropout_attention(q, k, v, p)
        else:
            o = F.scaled_dot_product_attention(q, k, v, dropout_p=p)
        return self.out_proj(o.transpose(1, 2).reshape(b, nq, e))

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

    def forward(self, x: Tensor, queries: int | None = None) -> Tensor:
        """x (B, N, E) -> (B, N, E), or with `queries` = Q the last Q tokens' outputs only
        (B, Q, E): every token still serves as a key and value, but the queries, the residual,
        the norms and the feed-forward run on those Q alone."""
        if queries is not None and queries >= x.shape[1]:
            queries = None
        tail = x if queries is None else x[:, x.shape[1] - queries:]
        if self.norm_first:
            y = self.norm1(x)
            tail = tail + self.dropout1(self.self_attn(y, queries))
            return tail + self._ff(self.norm2(tail))
        tail = self.norm1(tail + self.dropout1(self.self_attn(x, queries)))
        return self.norm2(tail + self._ff(tail))


class Encoder(nn.Module):
    """num_layers deep copies of `layer` (as nn.TransformerEncoder), then `norm` if given."""

    def __init__(self, layer: EncoderLayer, num_layers: int, norm: nn.Module | None = None) -> None:
        super().__init__()
        self.layers = nn.ModuleList([copy.deepcopy(layer) for _ in range(num_layers)])
        self.num_layers = int(num_layers)
        self.norm = norm

    def forward(self, x: Tensor, last: int | None = None) -> Tensor:
        """x (B, N, E) -> (B, N, E); with `last` = Q only the last Q tokens' outputs (B, Q, E),
        the same values as `forward(x)[:, -Q:]`, for less work: the last layer computes its
        queries, feed-forward and norms for those Q tokens only (nothing else reads the other
        tokens' outputs)."""
        for i, layer in enumerate(self.layers):
            x = layer(x, last if i == len(self.layers) - 1 else None)
        return x if self.norm is None else self.norm(x)


__all__ = ["Encoder", "EncoderLayer", "SelfAttention", "dropout_attention"]
