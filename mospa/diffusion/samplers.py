"""Sampling loops (ancestral DDPM, DDIM), classifier-free guidance and condition dropout.

The network protocol (every denoiser in mospa follows it):

    model_fn(x_t, t, cond, drop_mask=None) -> model_out

- x_t: (B, ...) the current noisy sample;
- t: (B,) int64 timesteps of the schedule the network was *trained* on (a respaced sampler
  passes `timestep_map[i]`, never its own index i);
- cond: the mapping given to `sample(cond=...)`, passed through untouched ({} when None),
  e.g. {"audio": (B, F, 2272), "ssl": (B, F, 3), "genre": (B,)};
- drop_mask: None (use every condition) or {name: BoolTensor (B,)}, True meaning "replace this
  condition by its null / zeroed version for that sample"; names absent from the dict are kept.
  Training draws these with `condition_dropout_masks`; guidance sets those of its keys to True
  for the unconditional pass (a model's callers pass `guidance_conditions`: only what training
  dropped, since the null of a condition never dropped was never learned).
- model_out: the prediction with x_t's shape (x0 or eps per the diffusion's `predict`), or
  [prediction, v] along `channel_dim` for "learned_range".

Samplers call `model_fn(x_t, t, cond)` (three positional arguments) when nothing is dropped,
so a model_fn that ignores dropping may take just three.

Inpainting / per-step edits: `step_callback(x, i, t) -> Tensor | None` is called before every
denoising step with the current x_t (i = the sampler's index, S-1 .. 0; t = (B,) original
timesteps) and once after the last step with i = -1, t = -1 (x is then the final sample). A
returned tensor replaces x; None keeps it. `Inpaint` builds the usual one (EDGE / LODGE): the
masked entries are replaced by the known values noised to level t.
"""

from __future__ import annotations

from typing import Any, Callable, Literal, Mapping, Sequence

import torch
from torch import Tensor

from mospa.diffusion.gaussian import GaussianDiffusion, randn_like_with
from mospa.models.conditions import CONDITIONS, dropout_groups
from mospa.models.lowpass import gaussian_frames
from mospa.utils.progress import track

ModelFn = Callable[..., Tensor]
StepCallback = Callable[[Tensor, int, Tensor], "Tensor | None"]


def condition_dropout_masks(
    batch_size: int,
    probs: Mapping[str, float],
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> dict[str, Tensor]:
    """{name: BoolTensor (B,)}: each condition dropped per sample with its own probability.

    Draws are independent across names and samples (one uniform per entry, in the mapping's
    order, drawn on the generator's device), so a seeded generator gives the same masks.
    p = 0 never drops (u < 0 is impossible), p = 1 always drops. The MOSPA release uses
    {"audio": 0.1}.
    """
    masks: dict[str, Tensor] = {}
    draw_device = generator.device if generator is not None else device
    for name, p in probs.items():
        p = float(p)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"condition_dropout_masks: probability of {name!r} must be in [0, 1], got {p}")
        u = torch.rand(batch_size, generator=generator, device=draw_device)
        mask = u < p
        masks[name] = mask.to(device) if device is not None else mask
    return masks


def trained_null_conditions(
    cond_drop: Mapping[str, float], together: bool = False, names: tuple[str, ...] = CONDITIONS,
) -> tuple[str, ...]:
    """The conditions of ``names`` that training replaced by their null with probability > 0
    (``diffusion.cond_drop``; with ``together`` all of them at cond_drop.audio's probability,
    as MOSPA's drop masks do: `mospa.models.conditions.dropout_groups`): the only ones a model
    has learned to do without."""
    dropped = {k for group, p in dropout_groups(cond_drop, together, names) if p > 0 for k in group}
    return tuple(k for k in names if k in dropped)


def group_dropout_masks(
    batch_size: int,
    groups: tuple[tuple[tuple[str, ...], float], ...],
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> dict[str, Tensor]:
    """{name: BoolTensor (B,)} for the (names, probability) groups of `dropout_groups`: one
    `condition_dropout_masks` draw per group (named by its first condition), shared by every
    name of the group."""
    drawn = condition_dropout_masks(batch_size, {names[0]: p for names, p in groups}, generator, device)
    return {k: drawn[names[0]] for names, _ in groups for k in names}


def guidance_conditions(
    scale: float, cond_drop: Mapping[str, float], together: bool = False,
    names: tuple[str, ...] = CONDITIONS, only: Sequence[str] | None = None,
) -> tuple[str, ...]:
    """The conditions classifier-free guidance drops in its unconditional pass: those trained
    to be dropped (`trained_null_conditions`), or ``only`` those named (``diffusion.guidance_drop``;
    each must be one training dropped). A scale other than 1 needs the unconditional pass, so
    it is refused for a model that never saw a null condition."""
    keys = trained_null_conditions(cond_drop, together, names)
    if only is not None:
        chosen = tuple(str(k) for k in only)
        untrained = [k for k in chosen if k not in keys]
        if untrained or not chosen:
            raise ValueError(
                f"diffusion.guidance_drop={list(chosen)}: the unconditional pass can drop only conditions "
                f"training dropped ({', '.join(keys) or 'none'}, from diffusion.cond_drop={dict(cond_drop)})"
                + (f"; {', '.join(untrained)} never was" if untrained else "; name at least one")
                + ". Leave diffusion.guidance_drop null to drop all of them"
            )
        keys = tuple(k for k in names if k in chosen)
    if float(scale) != 1.0 and not keys:
        raise ValueError(
            f"diffusion.guidance={float(scale)} needs a model trained with condition dropout, but this one "
            f"dropped none of {', '.join(names)} (diffusion.cond_drop={dict(cond_drop)}): its unconditional "
            f"prediction was never trained. Sample with guidance 1.0, or train with diffusion.cond_drop.audio "
            f"(and .ssl / .genre, or diffusion.cond_drop_together=true) above 0"
        )
    return keys


def full_drop_mask(keys: tuple[str, ...] | list[str], batch_size: int, device: torch.device | str) -> dict[str, Tensor]:
    """A drop mask that removes every named condition for every sample."""
    return {k: torch.ones(batch_size, dtype=torch.bool, device=device) for k in keys}


def guided(
    model_fn: ModelFn,
    scale: float,
    keys: tuple[str, ...] | list[str] | None = None,
    *,
    learned_range: bool = False,
    channel_dim: int = -1,
) -> ModelFn:
    """Classifier-free guidance: out = uncond + scale * (cond - uncond).

    Returns a function with the same protocol. The unconditional pass is the same model_fn
    called with drop_mask = {k: True for k in keys} (keys None: every key of the cond mapping
    of that call). scale == 1 returns `model_fn` itself (one conditional call per step, the
    unconditional pass never runs); scale == 0 makes only the unconditional call.
    With `learned_range` only the prediction half (along `channel_dim`) is guided and the
    variance channels come from the conditional pass (GLIDE's choice).
    """
    scale = float(scale)
    if scale == 1.0:
        return model_fn

    def fn(x: Tensor, t: Tensor, cond: Mapping[str, Any], drop_mask: Mapping[str, Tensor] | None = None) -> Tensor:
        names = tuple(cond.keys()) if keys is None else tuple(keys)
        if not names:
            raise ValueError("guided: no condition to drop for the unconditional pass")
        uncond_mask = dict(drop_mask or {})
        uncond_mask.update(full_drop_mask(names, x.shape[0], x.device))
        out_u = model_fn(x, t, cond, drop_mask=uncond_mask)
        if scale == 0.0:
            return out_u
        if drop_mask is None:
            out_c = model_fn(x, t, cond)
        else:
            out_c = model_fn(x, t, cond, drop_mask=drop_mask)
        if not learned_range:
            return out_u + scale * (out_c - out_u)
        size = out_c.shape[channel_dim] // 2
        pred_c, var_c = torch.split(out_c, size, dim=channel_dim)
        pred_u, _ = torch.split(out_u, size, dim=channel_dim)
        return torch.cat([pred_u + scale * (pred_c - pred_u), var_c], dim=channel_dim)

    return fn


class Inpaint:
    """A `step_callback` that pins masked entries of x to known values.

    Before each step at original timestep t >= t_min, x <- x + mask * (q_sample(values, t) - x)
    (fresh noise each step, from `generator`); at the final call (t = -1) the clean values are
    written when t_min <= -1. mask broadcasts against x: bool, or float in [0, 1] for a soft
    blend. EDGE / LODGE hard cues: t_min = -1 (every step and the result); LODGE soft cues
    "while t > 50": t_min = 51.

    `diffusion` is the one sampled from (or the one it was respaced from): the noise level of
    an original timestep is looked up through its timestep_map.
    """

    def __init__(
        self,
        diffusion: GaussianDiffusion,
        mask: Tensor,
        values: Tensor,
        *,
        t_min: int = -1,
        generator: torch.Generator | None = None,
    ) -> None:
        self.diffusion = diffusion
        self.mask = mask
        self.values = values
        self.t_min = int(t_min)
        self.generator = generator

    def __call__(self, x: Tensor, i: int, t: Tensor) -> Tensor | None:
        t0 = int(t.reshape(-1)[0])
        if t0 < self.t_min:
            return None
        values = self.values.to(device=x.device, dtype=x.dtype).expand_as(x)
        if t0 < 0:
            target = values
        else:
            idx = self.diffusion.index_of(t)
            target = self.diffusion.q_sample(values, idx, generator=self.generator)
        mask = self.mask.to(x.device)
        if mask.dtype == torch.bool:
            return torch.where(mask, target, x)
        return x + mask.to(x.dtype) * (target - x)


def sample(
    diffusion: GaussianDiffusion,
    model_fn: ModelFn,
    shape: tuple[int, ...],
    *,
    cond: Mapping[str, Any] | None = None,
    steps: int | None = None,
    sampler: Literal["ddpm", "ddim"] = "ddpm",
    eta: float = 0.0,
    guidance: float = 1.0,
    guidance_keys: tuple[str, ...] | None = None,
    generator: torch.Generator | None = None,
    noise: Tensor | None = None,
    clip: float | None = None,
    step_callback: StepCallback | None = None,
    x0_callback: Callable[[Tensor, int], None] | None = None,
    progress: bool = False,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """Draw samples of `shape` from the reverse process.

    - steps: respace to this many steps first (None: every step of `diffusion`).
    - sampler "ddpm": ancestral sampling with the diffusion's variance (fixed-small by default);
      no noise is added at the last step, so with fixed-small variance the result is exactly
      the last pred_x0. "ddim": x_{prev} = sqrt(abar_prev) x0 + sqrt(1 - abar_prev - s^2) eps
      + s z with s = eta sqrt((1 - abar_prev) / (1 - abar)) sqrt(1 - abar / abar_prev);
      eta = 0 is deterministic given the start noise, eta = 1 matches DDPM's fixed-small noise.
    - guidance: classifier-free guidance scale on the model output (1 = off; see `guided`),
      guidance_keys the conditions dropped for the unconditional pass (None: all of cond).
    - generator: every random draw (start noise and per-step noise) comes from it, so a seeded
      generator reproduces a sample. noise: the start x_T instead of drawing it.
    - clip: clamp pred_x0 to [-clip, clip] each step (EDGE 1.0; MOSPA None).
    - step_callback: see the module docstring.
    - x0_callback(pred_x0, i): called after every model call with that step's x0 estimate (in
      the sampling space); it may change the tensors in `cond` in place, which the next step
      reads (the closed-loop SSL of `mospa.generation.world` refreshes the source track this way).
    Runs under torch.no_grad(); returns a tensor of `dtype` on `device` (noise's device when
    given, else the generator's, else CPU).
    """
    if sampler not in ("ddpm", "ddim"):
        raise ValueError(f"sampler must be 'ddpm' or 'ddim', got {sampler!r}")
    diff = diffusion if steps is None or steps == diffusion.num_steps else diffusion.respaced(steps)
    if device is None:
        device = noise.device if noise is not None else (generator.device if generator is not None else torch.device("cpu"))
    device = torch.device(device)
    cond = {} if cond is None else cond
    fn = guided(
        model_fn,
        guidance,
        guidance_keys,
        learned_range=diff.variance == "learned_range",
        channel_dim=diff.channel_dim,
    )
    batch = shape[0]

    with torch.no_grad():
        if noise is not None:
            if tuple(noise.shape) != tuple(shape):
                raise ValueError(f"noise shape {tuple(noise.shape)} != requested shape {tuple(shape)}")
            x = noise.to(device=device, dtype=dtype)
        else:
            x = randn_like_with(tuple(shape), generator, device, dtype)

        indices = list(range(diff.num_steps - 1, -1, -1))
        if progress:
            indices = track(indices, description=f"sampling ({sampler}, {diff.num_steps} steps)", total=diff.num_steps)
        for i in indices:
            idx = torch.full((batch,), i, dtype=torch.long, device=device)
            t = diff.original_timesteps(idx)
            if step_callback is not None:
                edited = step_callback(x, i, t)
                if edited is not None:
                    x = edited
            out = fn(x, t, cond)
            pm = diff.p_mean_variance(out, x, idx, clip=clip)
            if x0_callback is not None:
                x0_callback(pm.pred_x0, i)
            if sampler == "ddpm":
                if i > 0:
                    z = randn_like_with(tuple(shape), generator, device, dtype)
                    x = (pm.mean + torch.exp(0.5 * pm.log_var) * z).to(dtype)
                else:
                    x = pm.mean.to(dtype)
            else:
                x = _ddim_step(diff, x, idx, pm.pred_x0, eta, generator, i > 0)
        if step_callback is not None:
            edited = step_callback(x, -1, torch.full((batch,), -1, dtype=torch.long, device=device))
            if edited is not None:
                x = edited
    return x


def _ddim_step(
    diff: GaussianDiffusion,
    x: Tensor,
    idx: Tensor,
    pred_x0: Tensor,
    eta: float,
    generator: torch.Generator | None,
    add_noise: bool,
) -> Tensor:
    """One DDIM update from index idx to idx - 1 (to x0 itself at idx = 0)."""
    eps = diff.predict_eps_from_x0(x, idx, pred_x0)
    cd = torch.float64 if x.dtype == torch.float64 else torch.float32
    abar = diff.coef("alphas_cumprod", idx, x)
    abar_prev = diff.coef("alphas_cumprod_prev", idx, x)
    sigma = eta * torch.sqrt((1.0 - abar_prev) / (1.0 - abar)) * torch.sqrt(1.0 - abar / abar_prev)
    dir_coef = torch.sqrt((1.0 - abar_prev - sigma**2).clamp(min=0.0))
    out = torch.sqrt(abar_prev) * pred_x0.to(cd) + dir_coef * eps.to(cd)
    if add_noise and eta > 0:
        z = randn_like_with(tuple(x.shape), generator, x.device, x.dtype)
        out = out + sigma * z.to(cd)
    return out.to(x.dtype)


def smooth_frames(x: Tensor, sigma: float | None, truncate: float = 4.0) -> Tensor:
    """``diffusion.smooth_frames`` applied to every sampled motion: the Gaussian low-pass over
    frames of :func:`mospa.models.lowpass.gaussian_frames` (ends held, scipy's mode="nearest");
    sigma 0 or None (a config from before the key): x itself. A recipe option against
    high-frequency jitter (issue 24; off by default); ``model.output_lowpass`` is the same filter
    trained through, inside the network."""
    return gaussian_frames(x, sigma, truncate, key="diffusion.smooth_frames")
