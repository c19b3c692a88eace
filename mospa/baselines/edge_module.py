"""EDGE and POPDG as mospa models: their layouts, losses and samplers around their networks.

Both denoise their own min-max normalised layout (mospa.baselines.representation: EDGE 157-d
with 4 contacts first, POPDG 162-d with 9 contacts last) with x0 prediction on a 1000-step
cosine schedule; sampling is DDIM 50 steps, eta 1, x0 clamped to [-1, 1] and guidance 2 over
learned null conditions (configs/diffusion/edge.yaml, popdg.yaml), and the result goes back to
the 300-d vector through FK. POPDG's network also emits the iDDPM variance channels (learned
range), trained by the 0.01-weighted VLB term.

Conditions: the spatial audio features are the "music"; the SSL (unit direction) and the
genre enter as extra condition tokens (see mospa.models.edge / mospa.models.popdg).
Long clips: EDGE's half-overlap inpainting works unchanged through mospa.generation.sample.generate_long
(to_model_space maps the known 300-d frames into the normalised layout).
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import Tensor

from mospa.baselines.base import BaselineModule
from mospa.baselines.representation import EDGE_TERMS, MinMaxNormalizer, Representation, edge_losses
from mospa.diffusion.samplers import sample, smooth_frames
from mospa.models.edge import EDGEDenoiser
from mospa.models.popdg import POPDGDenoiser


class NormalizedLayoutMixin:
    """For modules with ``self.rep`` (a Representation) and ``self.normalizer``: fitting the
    normaliser on train windows and the maps between 300-d motion and the sampling space."""

    def prepare_from_data(self, motion: Tensor) -> None:
        self.normalizer.fit(self.rep.encode(motion.float()))

    def to_model_space(self, motion: Tensor) -> Tensor:
        return self.normalizer.normalize(self.rep.encode(motion.float()))

    def from_model_space(self, x: Tensor) -> Tensor:
        return self.rep.decode(self.normalizer.denormalize(x), self.skeleton)


class EDGEModule(NormalizedLayoutMixin, BaselineModule):
    TERMS = EDGE_TERMS
    LAYOUT = "edge"
    SUPPORTS_LONG = True

    def settings(self):
        return self.cfg.model.edge

    def build(self) -> None:
        s = self.settings()
        self.rep = Representation(self.LAYOUT, float(s.contact_speed))
        self.normalizer = MinMaxNormalizer(self.rep.dim)
        self.diffusion = self.make_diffusion()
        self.net["denoiser"] = self.build_denoiser()

    def build_denoiser(self):
        m = self.cfg.model
        return EDGEDenoiser(
            motion_dim=self.rep.dim, audio_dim=self.audio_dim, seq_len=self.seq_len,
            latent_dim=m.latent_dim, ff_dim=m.ff_dim, num_layers=m.num_layers, num_heads=m.num_heads,
            dropout=m.dropout, cond_layers=m.edge.cond_layers, use_ssl=m.use_ssl, use_genre=m.use_genre,
            rotary_theta=m.edge.rotary_theta,
        )

    # ------------------------------------------------------------ training
    def stage_losses(self, stage: str, batch: Mapping[str, Any], train: bool) -> dict[str, Tensor]:
        x0 = self.to_model_space(self.raw_motion(batch))
        b = x0.shape[0]
        t, noise = self.draw_t_noise(batch, tuple(x0.shape), self.diffusion.num_steps, train, device=x0.device)
        xt = self.diffusion.q_sample(x0, t, noise)
        drop = self.drop_masks(b, x0.device) if train else None
        net = self.nets_for(train)["denoiser"]
        out = net(xt, t, batch["audio"], batch["ssl"], batch["genre"], drop=drop)
        pred, _ = self.diffusion.split_output(out)
        terms = [k for k in self.cfg.loss.terms if k in EDGE_TERMS]
        losses = edge_losses(
            pred.float(), x0.float(), self.rep, self.normalizer, self.skeleton, names=terms,
            contact_threshold=float(self.settings().contact_threshold),
        )
        if "vlb" in self.TERMS and "vlb" in self.cfg.loss.terms:
            losses["vlb"] = self.diffusion.vlb_terms(out.float(), x0.float(), xt.float(), t).mean()
        return losses

    # ------------------------------------------------------------ sampling
    @torch.no_grad()
    def generate(self, cond_batch, generator=None, steps=None, guidance=None, sampler=None,
                 step_callback=None, noise=None, x0_callback=None) -> Tensor:
        audio = cond_batch["audio"]
        shape = (audio.shape[0], audio.shape[1], self.rep.dim)
        net = self.sampling_nets()["denoiser"]
        x = sample(
            self.diffusion, self.cond_model_fn(net), shape, cond=self.cond_of(cond_batch),
            generator=generator, noise=noise, step_callback=step_callback, x0_callback=x0_callback,
            device=audio.device, **self.sample_kwargs(steps, guidance, sampler),
        )
        return smooth_frames(self.from_model_space(x), self.cfg.diffusion.get("smooth_frames"))


class POPDGModule(EDGEModule):
    TERMS = EDGE_TERMS + ("vlb",)
    LAYOUT = "popdg"

    def settings(self):
        return self.cfg.model.popdg

    def build(self) -> None:
        super().build()
        learned = bool(self.cfg.model.popdg.learned_variance)
        if learned != (self.diffusion.variance == "learned_range"):
            raise ValueError(
                f"model.popdg.learned_variance={learned} needs diffusion.variance="
                f"{'learned_range' if learned else 'fixed_small'} (got {self.diffusion.variance}); "
                f"configs/diffusion/popdg.yaml sets it"
            )

    def build_denoiser(self):
        m, p = self.cfg.model, self.cfg.model.popdg
        return POPDGDenoiser(
            motion_dim=self.rep.dim, audio_dim=self.audio_dim, seq_len=self.seq_len,
            latent_dim=m.latent_dim, ff_dim=m.ff_dim, num_layers=m.num_layers, num_heads=m.num_heads,
            dropout=m.dropout, music_layers=p.music_layers, channel_heads=p.channel_heads,
            space_heads=p.space_heads, joint_dim=p.joint_dim, use_ssl=m.use_ssl, use_genre=m.use_genre,
            learned_variance=p.learned_variance,
        )


__all__ = ["EDGEModule", "NormalizedLayoutMixin", "POPDGModule"]
