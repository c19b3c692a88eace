"""The diffusion wing (tier 2): the Gaussian diffusion core, independent of the network:
schedules and the validation noise (``schedule``), forward and reverse maths and respacing
(``gaussian``), DDPM / DDIM sampling, classifier-free guidance, inpainting and condition dropout
(``samplers``).

The denoiser protocol is `model_fn(x_t, t, cond, drop_mask=None) -> model_out` (see
`mospa.diffusion.samplers`). May import :mod:`mospa.models.conditions` (the condition names),
data, body and utils; the models do not import it.
"""

from mospa.diffusion.gaussian import (
    GaussianDiffusion,
    MeanVariance,
    TrainingTargets,
    gaussian_nll,
    normal_kl,
)
from mospa.diffusion.samplers import (
    Inpaint,
    condition_dropout_masks,
    full_drop_mask,
    group_dropout_masks,
    guidance_conditions,
    guided,
    sample,
    trained_null_conditions,
)
from mospa.diffusion.schedule import (
    clip_generators,
    cosine_alpha_bar,
    cosine_betas,
    draw_t_noise,
    linear_betas,
    make_betas,
    sample_timesteps,
    space_timesteps,
)

__all__ = [
    "GaussianDiffusion",
    "Inpaint",
    "MeanVariance",
    "TrainingTargets",
    "clip_generators",
    "condition_dropout_masks",
    "cosine_alpha_bar",
    "cosine_betas",
    "draw_t_noise",
    "full_drop_mask",
    "gaussian_nll",
    "group_dropout_masks",
    "guidance_conditions",
    "guided",
    "linear_betas",
    "make_betas",
    "normal_kl",
    "sample",
    "sample_timesteps",
    "space_timesteps",
    "trained_null_conditions",
]
