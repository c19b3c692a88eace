"""Discrete-time Gaussian diffusion (DDPM / iDDPM maths), independent of any network.

`GaussianDiffusion(betas)` holds a schedule of S steps with indices i = 0 .. S-1 and the
`timestep_map` from those indices to the timesteps of the schedule it was trained on (the
identity for a fresh diffusion; a subset after `respaced`). Every method here takes the
diffusion's *own* indices; only the network is called with `timestep_map[i]`.

Formulas (alpha_t = 1 - beta_t, abar_t = prod_{s <= t} alpha_s, abar_{-1} = 1):
- forward:   q(x_t | x_0) = N(sqrt(abar_t) x_0, (1 - abar_t) I)
- posterior: q(x_{t-1} | x_t, x_0) = N(c0_t x_0 + ct_t x_t, beta~_t I) with
  c0_t = beta_t sqrt(abar_{t-1}) / (1 - abar_t), ct_t = (1 - abar_{t-1}) sqrt(alpha_t) / (1 - abar_t),
  beta~_t = beta_t (1 - abar_{t-1}) / (1 - abar_t)  (so beta~_0 = 0).
- "log_var_clipped" is log beta~ with its t = 0 entry replaced by beta~_1 (log 0 is -inf),
  as in iDDPM; for a one-step diffusion, where there is no beta~_1, it is log beta_0.

Variance types of the reverse step p(x_{t-1} | x_t):
- "fixed_small":   beta~_t (log: log_var_clipped);
- "fixed_large":   beta_t, with t = 0 using beta~_1 (iDDPM);
- "learned_range": the network emits extra channels v (same size as the prediction,
  concatenated after it along `channel_dim`); frac = (v + 1) / 2 and
  log var = frac * log beta_t + (1 - frac) * log_var_clipped_t. v is not clamped (iDDPM).

Precision: the schedule is stored in float64 and every formula is evaluated in float64 (when
the input is float64) or float32, then cast to the input `x_t` / `x_0` dtype, so bf16 autocast
callers get bf16-free schedule maths.

VLB units: `vlb_terms` returns bits per dimension by default (KL / ln 2, averaged over all
non-batch entries; iDDPM's convention, which the POPDG 0.01 weight was tuned for); pass
units="nats" for nats. At t = 0 the decoder term is the *continuous* Gaussian negative log
density of x_0 under N(model mean, model var) (motion is continuous; iDDPM's discretised 8-bit
likelihood does not apply). It can be negative.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Literal, NamedTuple

import numpy as np
import torch
from torch import Tensor

from mospa.diffusion.schedule import make_betas, space_timesteps

Predict = Literal["x0", "eps"]
Variance = Literal["fixed_small", "fixed_large", "learned_range"]
_PREDICT = ("x0", "eps")
_VARIANCE = ("fixed_small", "fixed_large", "learned_range")


class MeanVariance(NamedTuple):
    """The reverse step p(x_{t-1} | x_t) read from a network output."""

    mean: Tensor
    var: Tensor
    log_var: Tensor
    pred_x0: Tensor


class TrainingTargets(NamedTuple):
    """What one training step needs: the noised input, the regression target, the noise used."""

    x_t: Tensor
    target: Tensor
    noise: Tensor


def _table(name: str) -> property:
    """A read-only attribute for the float64 schedule table ``name`` (one of `GaussianDiffusion._np`)."""
    return property(lambda self: self._np[name], doc=f"The float64 table {name!r} of the schedule, (num_steps,).")


def randn_like_with(x_shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device, dtype: torch.dtype) -> Tensor:
    """Standard normal noise of a shape, drawn on the generator's device, returned on `device`."""
    draw_device = generator.device if generator is not None else device
    return torch.randn(x_shape, generator=generator, device=draw_device, dtype=dtype).to(device)


def normal_kl(mean1: Tensor, log_var1: Tensor, mean2: Tensor, log_var2: Tensor) -> Tensor:
    """Elementwise KL(N(mean1, exp(log_var1)) || N(mean2, exp(log_var2))) in nats."""
    return 0.5 * (
        log_var2 - log_var1 + torch.exp(log_var1 - log_var2) + (mean1 - mean2) ** 2 * torch.exp(-log_var2) - 1.0
    )


def gaussian_nll(x: Tensor, mean: Tensor, log_var: Tensor) -> Tensor:
    """Elementwise -log N(x; mean, exp(log_var)) in nats (a continuous density)."""
    return 0.5 * (math.log(2.0 * math.pi) + log_var + (x - mean) ** 2 * torch.exp(-log_var))


def _mean_flat(x: Tensor) -> Tensor:
    return x.mean(dim=tuple(range(1, x.dim()))) if x.dim() > 1 else x


class GaussianDiffusion:
    """A Gaussian diffusion over a fixed beta schedule.

    Args:
        betas: (S,) noise variances per step (any array-like; stored as float64).
        predict: what the network regresses: "x0" (MOSPA, EDGE, LODGE, POPDG) or "eps".
        variance: "fixed_small" (default), "fixed_large" or "learned_range".
        channel_dim: the dimension along which a "learned_range" output holds
            [prediction, v]; -1 for motion tensors laid out (B, frames, channels).
        timestep_map: (S,) original timestep of each index (identity when omitted).
        original_num_steps: the length of the schedule `timestep_map` points into.
        alphas_cumprod: (S,) the cumulative alphas, when known more exactly than the cumprod
            of `betas` (respacing passes the kept entries so they stay bit-identical).
    """

    def __init__(
        self,
        betas: np.ndarray | Tensor | list[float],
        predict: Predict = "x0",
        variance: Variance = "fixed_small",
        *,
        channel_dim: int = -1,
        timestep_map: np.ndarray | None = None,
        original_num_steps: int | None = None,
        alphas_cumprod: np.ndarray | None = None,
    ) -> None:
        if predict not in _PREDICT:
            raise ValueError(f"predict must be one of {_PREDICT}, got {predict!r}")
        if variance not in _VARIANCE:
            raise ValueError(f"variance must be one of {_VARIANCE}, got {variance!r}")
        if torch.is_tensor(betas):
            betas = betas.detach().cpu().double().numpy()
        b = np.asarray(betas, dtype=np.float64)
        if b.ndim != 1 or len(b) < 1:
            raise ValueError(f"betas must be a non-empty 1-D array, got shape {b.shape}")
        if not np.all((b > 0) & (b <= 1)):
            raise ValueError("betas must lie in (0, 1]")
        self.predict: Predict = predict
        self.variance: Variance = variance
        self.channel_dim = channel_dim
        self.num_steps = len(b)
        if timestep_map is None:
            timestep_map = np.arange(self.num_steps, dtype=np.int64)
        self.timestep_map = np.asarray(timestep_map, dtype=np.int64)
        if self.timestep_map.shape != (self.num_steps,):
            raise ValueError("timestep_map must have one entry per beta")
        self.original_num_steps = int(original_num_steps if original_num_steps is not None else self.timestep_map[-1] + 1)

        alphas = 1.0 - b
        abar = np.cumprod(alphas)
        if alphas_cumprod is not None:
            given = np.asarray(alphas_cumprod, dtype=np.float64)
            # (loose: 1 - beta loses digits when beta is close to 1)
            if given.shape != abar.shape or not np.allclose(given, abar, rtol=1e-6, atol=0):
                raise ValueError("alphas_cumprod does not match the cumulative product of betas")
            abar = given
            alphas = abar / np.append(1.0, abar[:-1])
        abar_prev = np.append(1.0, abar[:-1])
        post_var = b * (1.0 - abar_prev) / (1.0 - abar)
        clip_value = post_var[1] if self.num_steps > 1 else b[0]
        post_var_clipped = np.append(clip_value, post_var[1:])
        large_var = np.append(clip_value, b[1:])

        self._np: dict[str, np.ndarray] = {
            "betas": b,
            "alphas_cumprod": abar,
            "alphas_cumprod_prev": abar_prev,
            "sqrt_alphas_cumprod": np.sqrt(abar),
            "sqrt_one_minus_alphas_cumprod": np.sqrt(1.0 - abar),
            "sqrt_recip_alphas_cumprod": np.sqrt(1.0 / abar),
            "sqrt_recipm1_alphas_cumprod": np.sqrt(1.0 / abar - 1.0),
            "posterior_variance": post_var,
            "posterior_log_variance_clipped": np.log(post_var_clipped),
            "posterior_mean_coef_x0": b * np.sqrt(abar_prev) / (1.0 - abar),
            "posterior_mean_coef_xt": (1.0 - abar_prev) * np.sqrt(alphas) / (1.0 - abar),
            "log_betas": np.log(b),
            "fixed_large_variance": large_var,
            "fixed_large_log_variance": np.log(large_var),
        }
        self._cache: dict[tuple[str, torch.device, torch.dtype], Tensor] = {}

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_schedule(cls, schedule: str = "cosine", num_steps: int = 1000, **kwargs: Any) -> "GaussianDiffusion":
        """A diffusion over a named schedule ("cosine" or "linear")."""
        return cls(make_betas(schedule, num_steps), **kwargs)

    betas = _table("betas")
    alphas_cumprod = _table("alphas_cumprod")
    posterior_variance = _table("posterior_variance")
    posterior_log_variance_clipped = _table("posterior_log_variance_clipped")

    def respaced(self, num_steps: int) -> "GaussianDiffusion":
        """A diffusion that visits `num_steps` of this one's steps (see `space_timesteps`).

        The kept indices k_0 < ... < k_{n-1} keep their cumulative alphas exactly; the new
        betas are beta'_j = 1 - abar[k_j] / abar[k_{j-1}] (abar[k_{-1}] = 1). `timestep_map`
        composes, so respacing a respaced diffusion still maps to the original timesteps.
        Respacing to the current length returns an equivalent copy.
        """
        kept = space_timesteps(self.num_steps, num_steps)
        abar = self.alphas_cumprod[kept]
        abar_prev = np.append(1.0, abar[:-1])
        betas = 1.0 - abar / abar_prev
        return GaussianDiffusion(
            betas,
            predict=self.predict,
            variance=self.variance,
            channel_dim=self.channel_dim,
            timestep_map=self.timestep_map[kept],
            original_num_steps=self.original_num_steps,
            alphas_cumprod=abar,
        )

    # ------------------------------------------------------------------ helpers

    def coef(self, name: str, t: Tensor, like: Tensor) -> Tensor:
        """Schedule entry `name` at indices t (B,), shaped (B, 1, ..., 1) to broadcast with `like`,
        in the compute dtype (float64 for float64 inputs, else float32) on like's device.
        Names: betas, alphas_cumprod, alphas_cumprod_prev, sqrt_(one_minus_)alphas_cumprod,
        sqrt_recip(m1)_alphas_cumprod, posterior_variance, posterior_log_variance_clipped,
        posterior_mean_coef_x0 / _xt, log_betas, fixed_large_(log_)variance."""
        dtype = torch.float64 if like.dtype == torch.float64 else torch.float32
        key = (name, like.device, dtype)
        table = self._cache.get(key)
        if table is None:
            table = torch.as_tensor(self._np[name], dtype=dtype, device=like.device)
            self._cache[key] = table
        t = torch.as_tensor(t, device=like.device).long()
        if t.dim() == 0:
            t = t.expand(like.shape[0])
        if t.shape != (like.shape[0],):
            raise ValueError(f"t must have shape ({like.shape[0]},), got {tuple(t.shape)}")
        if t.device.type == "cpu" and torch.any((t < 0) | (t >= self.num_steps)):
            # (checked on CPU only: on an accelerator the check would sync every step)
            raise ValueError(f"t out of range 0..{self.num_steps - 1}")
        return table[t].reshape(-1, *([1] * (like.dim() - 1)))

    @staticmethod
    def _compute_dtype(x: Tensor) -> torch.dtype:
        return torch.float64 if x.dtype == torch.float64 else torch.float32

    def original_timesteps(self, t: Tensor) -> Tensor:
        """Map this diffusion's indices (B,) to the original timesteps the network was trained on."""
        table = self._cache.get(("timestep_map", t.device, torch.int64))
        if table is None:
            table = torch.as_tensor(self.timestep_map, dtype=torch.int64, device=t.device)
            self._cache[("timestep_map", t.device, torch.int64)] = table
        return table[t.long()]

    def index_of(self, t_original: Tensor) -> Tensor:
        """Inverse of `original_timesteps`: this diffusion's index of each original timestep.

        Raises if a timestep is not one this diffusion visits."""
        table = torch.as_tensor(self.timestep_map, dtype=torch.int64, device=t_original.device)
        t_original = t_original.long()
        idx = torch.searchsorted(table, t_original).clamp(max=self.num_steps - 1)
        if not torch.equal(table[idx], t_original):
            raise ValueError("index_of: some timesteps are not steps of this diffusion")
        return idx

    def split_output(self, model_out: Tensor) -> tuple[Tensor, Tensor | None]:
        """(prediction, v) for "learned_range", else (model_out, None)."""
        if self.variance != "learned_range":
            return model_out, None
        size = model_out.shape[self.channel_dim]
        if size % 2:
            raise ValueError(f"learned_range output needs an even channel count, got {size}")
        pred, v = torch.split(model_out, size // 2, dim=self.channel_dim)
        return pred, v

    # ------------------------------------------------------------------ forward process

    def q_mean_variance(self, x0: Tensor, t: Tensor) -> tuple[Tensor, Tensor]:
        """Mean and variance of q(x_t | x_0)."""
        xc = x0.to(self._compute_dtype(x0))
        mean = self.coef("sqrt_alphas_cumprod", t, x0) * xc
        var = (1.0 - self.coef("alphas_cumprod", t, x0)).expand_as(xc)
        return mean.to(x0.dtype), var.to(x0.dtype)

    def q_sample(self, x0: Tensor, t: Tensor, noise: Tensor | None = None, generator: torch.Generator | None = None) -> Tensor:
        """Draw x_t ~ q(x_t | x_0) = sqrt(abar_t) x_0 + sqrt(1 - abar_t) noise."""
        if noise is None:
            noise = randn_like_with(tuple(x0.shape), generator, x0.device, x0.dtype)
        dt = self._compute_dtype(x0)
        out = self.coef("sqrt_alphas_cumprod", t, x0) * x0.to(dt) + self.coef(
            "sqrt_one_minus_alphas_cumprod", t, x0
        ) * noise.to(dt)
        return out.to(x0.dtype)

    def q_posterior(self, x0: Tensor, xt: Tensor, t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(mean, var, log_var_clipped) of q(x_{t-1} | x_t, x_0); var is exactly 0 at t = 0."""
        dt = self._compute_dtype(xt)
        mean = self.coef("posterior_mean_coef_x0", t, xt) * x0.to(dt) + self.coef(
            "posterior_mean_coef_xt", t, xt
        ) * xt.to(dt)
        var = self.coef("posterior_variance", t, xt).expand_as(mean)
        log_var = self.coef("posterior_log_variance_clipped", t, xt).expand_as(mean)
        return mean.to(xt.dtype), var.to(xt.dtype), log_var.to(xt.dtype)

    def predict_x0_from_eps(self, xt: Tensor, t: Tensor, eps: Tensor) -> Tensor:
        """x_0 = sqrt(1 / abar_t) x_t - sqrt(1 / abar_t - 1) eps."""
        dt = self._compute_dtype(xt)
        out = self.coef("sqrt_recip_alphas_cumprod", t, xt) * xt.to(dt) - self.coef(
            "sqrt_recipm1_alphas_cumprod", t, xt
        ) * eps.to(dt)
        return out.to(xt.dtype)

    def predict_eps_from_x0(self, xt: Tensor, t: Tensor, x0: Tensor) -> Tensor:
        """eps = (sqrt(1 / abar_t) x_t - x_0) / sqrt(1 / abar_t - 1)."""
        dt = self._compute_dtype(xt)
        out = (self.coef("sqrt_recip_alphas_cumprod", t, xt) * xt.to(dt) - x0.to(dt)) / self.coef(
            "sqrt_recipm1_alphas_cumprod", t, xt
        )
        return out.to(xt.dtype)

    def training_targets(
        self,
        x0: Tensor,
        t: Tensor,
        noise: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> TrainingTargets:
        """(x_t, target, noise): the network sees x_t and regresses `target` (x_0 or noise,
        per `predict`). Draws the noise from `generator` when not given."""
        if noise is None:
            noise = randn_like_with(tuple(x0.shape), generator, x0.device, x0.dtype)
        xt = self.q_sample(x0, t, noise)
        target = x0 if self.predict == "x0" else noise
        return TrainingTargets(xt, target, noise)

    # ------------------------------------------------------------------ reverse process

    def p_mean_variance(
        self,
        model_out: Tensor,
        xt: Tensor,
        t: Tensor,
        *,
        clip: float | None = None,
        denoised_fn: Callable[[Tensor], Tensor] | None = None,
    ) -> MeanVariance:
        """Turn a network output at indices t into the reverse step p(x_{t-1} | x_t).

        pred_x0 is the x0 prediction (or derived from the eps prediction), then passed through
        `denoised_fn` and clamped to [-clip, clip] when given; the mean is the posterior mean
        at that pred_x0. All outputs have xt's dtype.
        """
        pred, v = self.split_output(model_out)
        if pred.shape != xt.shape:
            raise ValueError(f"model prediction shape {tuple(pred.shape)} != x_t shape {tuple(xt.shape)}")
        dt = self._compute_dtype(xt)
        if self.variance == "fixed_small":
            log_var = self.coef("posterior_log_variance_clipped", t, xt).expand(xt.shape)
            var = self.coef("posterior_variance", t, xt).expand(xt.shape)
        elif self.variance == "fixed_large":
            log_var = self.coef("fixed_large_log_variance", t, xt).expand(xt.shape)
            var = self.coef("fixed_large_variance", t, xt).expand(xt.shape)
        else:
            assert v is not None
            frac = (v.to(dt) + 1.0) / 2.0
            log_var = frac * self.coef("log_betas", t, xt) + (1.0 - frac) * self.coef(
                "posterior_log_variance_clipped", t, xt
            )
            var = torch.exp(log_var)

        if self.predict == "x0":
            pred_x0 = pred.to(xt.dtype)
        else:
            pred_x0 = self.predict_x0_from_eps(xt, t, pred)
        if denoised_fn is not None:
            pred_x0 = denoised_fn(pred_x0)
        if clip is not None:
            pred_x0 = pred_x0.clamp(-clip, clip)
        mean, _, _ = self.q_posterior(pred_x0, xt, t)
        return MeanVariance(mean, var.to(xt.dtype), log_var.to(xt.dtype), pred_x0)

    def vlb_terms(
        self,
        model_out: Tensor,
        x0: Tensor,
        xt: Tensor,
        t: Tensor,
        *,
        detach_mean: bool = True,
        units: Literal["bits", "nats"] = "bits",
    ) -> Tensor:
        """(B,) variational-bound term per sample, averaged over all non-batch entries.

        t > 0: KL(q(x_{t-1} | x_t, x_0) || p(x_{t-1} | x_t)); t = 0: the continuous Gaussian
        NLL of x_0 under p(x_0 | x_1) (see the module docstring). With `detach_mean` the
        prediction channels are detached so the term trains only the variance (iDDPM's hybrid
        loss: L_simple trains the mean, lambda * L_vlb the variance).
        Computed in float32 (float64 for float64 inputs) and returned in that dtype.
        """
        if units not in ("bits", "nats"):
            raise ValueError(f"units must be 'bits' or 'nats', got {units!r}")
        dt = self._compute_dtype(xt)
        if detach_mean:
            pred, v = self.split_output(model_out)
            model_out = pred.detach() if v is None else torch.cat([pred.detach(), v], dim=self.channel_dim)
        model_out = model_out.to(dt)
        xt_c, x0_c = xt.to(dt), x0.to(dt)
        true_mean, _, true_log_var = self.q_posterior(x0_c, xt_c, t)
        p = self.p_mean_variance(model_out, xt_c, t)
        kl = _mean_flat(normal_kl(true_mean, true_log_var, p.mean, p.log_var))
        nll = _mean_flat(gaussian_nll(x0_c, p.mean, p.log_var))
        t = torch.as_tensor(t, device=xt.device).long().expand(xt.shape[0])
        out = torch.where(t == 0, nll, kl)
        return out / math.log(2.0) if units == "bits" else out

    # ------------------------------------------------------------------ sampling

    def sample(self, model_fn: Callable[..., Tensor], shape: tuple[int, ...], **kwargs: Any) -> Tensor:
        """Generate samples; the keyword arguments and the contract are those of
        :func:`mospa.diffusion.samplers.sample`."""
        from mospa.diffusion.samplers import sample  # lazy: mospa.diffusion.samplers imports this module

        return sample(self, model_fn, shape, **kwargs)

    def __repr__(self) -> str:
        return (
            f"GaussianDiffusion(steps={self.num_steps}, of={self.original_num_steps}, "
            f"predict={self.predict!r}, variance={self.variance!r})"
        )
