"""The LightningModule that trains a motion denoiser with the diffusion core.

What changes the objective lives here, as pure functions of ``current_epoch`` (the loss
weights), so a resumed run computes exactly what an uninterrupted one would. The EMA copy of
the network is a registered submodule: it is saved in every checkpoint and restored with it,
and it is what validation and sampling use when ``optim.use_ema`` is set.
"""

from __future__ import annotations

import copy
import math
import warnings
from typing import Any, Mapping

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor, nn

from mospa.body.skeleton import Skeleton
from mospa.data.mirror import mirror_audio_features, mirror_ssl
from mospa.data.motion import ROOT_POS, VEL, mirror_vector, positions_from_vector
from mospa.diffusion import GaussianDiffusion
from mospa.diffusion.samplers import group_dropout_masks, guidance_conditions, smooth_frames
from mospa.diffusion.schedule import draw_t_noise, space_timesteps
from mospa.evaluation.evaluator import load_evaluator
from mospa.evaluation.metrics import FrechetDistance, RPrecision
from mospa.evaluation.metrics.scoring import scored_motion, scoring_of
from mospa.models.conditions import CONDITIONS, dropout_groups
from mospa.models.mospa import MOSPADenoiser
from mospa.runs import restore_rng_state, save_rng_state
from mospa.training.losses import LOSS_TERMS, compute_losses, total_loss, weights_at_epoch
from mospa.training.optim import build_optimizer, warmup_cosine


def build_network(model_cfg, audio_dim: int, seq_len: int) -> nn.Module:
    """The denoiser named by ``model.name``, sized from config; audio width from the data."""
    name = model_cfg.name
    if name == "mospa":
        return MOSPADenoiser(
            audio_dim=audio_dim,
            seq_len=seq_len,
            latent_dim=model_cfg.latent_dim,
            num_layers=model_cfg.num_layers,
            num_heads=model_cfg.num_heads,
            ff_dim=model_cfg.ff_dim,
            dropout=model_cfg.dropout,
            activation=model_cfg.activation,
            norm_first=model_cfg.norm_first,
            audio_hidden=model_cfg.audio_hidden,
            use_genre=model_cfg.use_genre,
            use_ssl=model_cfg.use_ssl,
            ssl_norm=model_cfg.ssl_norm,
            attn_dropout=model_cfg.get("attn_dropout"),
            impl=model_cfg.get("impl", "fused"),
            pos_encoding=model_cfg.get("pos_encoding", "sequence"),
            add_to_motion=tuple(model_cfg.get("add_to_motion") or ()),
            ssl_embed=model_cfg.get("ssl_embed", "linear"),
            output_lowpass=float(model_cfg.get("output_lowpass") or 0.0),
            condition_tokens=bool(model_cfg.get("condition_tokens", True)),
            condition_stride=int(model_cfg.get("condition_stride", 1)),
        )
    raise ValueError(f"model.name={name!r} is not a known model; known: mospa")


def build_skeleton_for_losses(body_cfg):
    if body_cfg.smplx_model:
        return Skeleton.from_smplx(body_cfg.smplx_model)
    return Skeleton.default()


def root_from_velocity(motion: Tensor) -> Tensor:
    """(..., T, 300) in metres -> the same with the root position (0:3) of frames 1.. replaced by
    frame 0's plus the summed root velocity (225:228; VEL[t] = pos[t+1] - pos[t]).

    ``model.root_from=velocity``: the absolute root channel carries 0.3 m per normalised unit,
    so a sample's per-frame noise there is a jump of metres; the velocity channel's unit is
    millimetres a frame, so its noise integrates to a smooth path."""
    out = motion.clone()
    vel = motion[..., VEL.start:VEL.start + 3]  # the root's (joint 0's) velocity
    out[..., 1:, ROOT_POS] = motion[..., :1, ROOT_POS] + torch.cumsum(vel[..., :-1, :], dim=-2)
    return out


class EMA(nn.Module):
    """Exponential moving average of a network's parameters (buffers copied as they are)."""

    def __init__(self, net: nn.Module, decay: float):
        super().__init__()
        self.decay = float(decay)
        self.net = copy.deepcopy(net)
        self.net.requires_grad_(False)
        self.net.eval()

    @torch.no_grad()
    def update(self, net: nn.Module) -> None:
        for e, p in zip(self.net.parameters(), net.parameters()):
            e.lerp_(p.detach().to(e.dtype), 1.0 - self.decay)
        for e, b in zip(self.net.buffers(), net.buffers()):
            e.copy_(b)

    def train(self, mode: bool = True):  # the EMA copy never runs dropout
        super().train(False)
        return self


class MotionDiffusionModule(L.LightningModule):
    # Loss term names this model computes (loss.terms must be among them).
    TERMS: tuple[str, ...] = LOSS_TERMS

    def __init__(self, cfg: Mapping[str, Any] | DictConfig, audio_dim: int, stats: Mapping[str, Any] | None = None):
        super().__init__()
        if isinstance(cfg, DictConfig):
            cfg = OmegaConf.to_container(cfg, resolve=True)
        # The whole resolved config travels in the checkpoint: sampling rebuilds from it.
        self.save_hyperparameters({"cfg": cfg, "audio_dim": int(audio_dim)})
        self.cfg = OmegaConf.create(cfg)
        self.audio_dim = int(audio_dim)
        self.seq_len = int(self.cfg.data.window)
        self.skeleton = build_skeleton_for_losses(self.cfg.body)
        if self.cfg.model.get("mask_genre") and self.cfg.model.name != "mospa":
            raise ValueError(f"model.mask_genre is MOSPA's (the release's genre ablation); model.name={self.cfg.model.name} "
                             f"does not read it: use model.use_genre=false, or leave mask_genre false")
        unknown = [t for t in self.cfg.loss.terms if t not in self.TERMS]
        if unknown:
            raise ValueError(
                f"loss.terms has unknown term(s) {unknown} for model.name={self.cfg.model.name}; "
                f"valid: {', '.join(self.TERMS)}"
            )
        if self.cfg.model.get("root_from", "position") not in ("position", "velocity"):
            raise ValueError(f"model.root_from={self.cfg.model.root_from!r}: expected position or velocity")
        # Motion statistics (when data.normalize_motion): saved with the weights.
        self.register_buffer("motion_mean", torch.zeros(300), persistent=True)
        self.register_buffer("motion_std", torch.ones(300), persistent=True)
        self.normalized = bool(self.cfg.data.normalize_motion)
        if stats is not None:
            self.motion_mean.copy_(torch.as_tensor(stats["mean"], dtype=torch.float32))
            self.motion_std.copy_(torch.as_tensor(stats["std"], dtype=torch.float32))
        self._build()
        # Optional evaluator for val/FID and val/R@1 (kept out of the state dict: a plain list).
        self._evaluator: list = []
        if self.cfg.train.get("evaluator"):
            ev = load_evaluator(self.cfg.train.evaluator)
            self._evaluator.append(ev)
            self.val_fid = FrechetDistance(ev.embedding_dim)
            self.val_rprec = RPrecision(top_k=1, pool_size=min(32, max(2, int(self.cfg.train.sample_clips))), repeats=4)

    def _build(self) -> None:
        """The MOSPA denoiser, its EMA copy and the diffusion (baselines build their own)."""
        self.net = build_network(self.cfg.model, self.audio_dim, self.seq_len)
        self.ema = EMA(self.net, self.cfg.optim.ema_decay)
        self.diffusion = self.make_diffusion(variance="fixed_small")

    # ------------------------------------------------------------ helpers
    def make_diffusion(self, variance: str | None = None) -> GaussianDiffusion:
        d = self.cfg.diffusion
        return GaussianDiffusion.from_schedule(
            d.schedule, d.steps, predict=d.predict, variance=variance or d.variance
        )

    def drop_masks(self, batch_size: int, device) -> dict[str, Tensor] | None:
        """Training-time condition dropout (diffusion.cond_drop / cond_drop_together)."""
        d = self.cfg.diffusion
        probs = {k: float(v) for k, v in d.cond_drop.items() if float(v) > 0}
        if not probs:
            return None
        # together: one draw for all of CONDITIONS; else one per condition dropped with p > 0
        together = bool(d.cond_drop_together)
        return group_dropout_masks(batch_size, dropout_groups(d.cond_drop if together else probs, together),
                                   device=device)

    def guidance_keys(self, scale: float) -> tuple[str, ...]:
        """Conditions the unconditional pass of guidance drops: those training dropped with
        p > 0 (diffusion.cond_drop), or diffusion.guidance_drop's subset of them; a scale != 1
        is refused when there are none."""
        d = self.cfg.diffusion
        only = d.get("guidance_drop")
        return guidance_conditions(scale, d.cond_drop, bool(d.cond_drop_together), CONDITIONS,
                                   only=None if only is None else list(only))

    def to_model_space(self, motion: Tensor) -> Tensor:
        """300-d motion in metres -> the space the diffusion samples in (for inpainting)."""
        return self.normalize(motion)

    def denormalize(self, x: Tensor) -> Tensor:
        return x * self.motion_std.to(x.dtype) + self.motion_mean.to(x.dtype) if self.normalized else x

    def normalize(self, x: Tensor) -> Tensor:
        return (x - self.motion_mean.to(x.dtype)) / self.motion_std.to(x.dtype) if self.normalized else x

    def sampling_net(self) -> nn.Module:
        return self.ema.net if self.cfg.optim.use_ema else self.net

    def cond_of(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        cond = {k: batch[k] for k in CONDITIONS}
        if self.cfg.model.get("mask_genre"):  # the release's mask_genre: the token stays, genre 0 for all
            cond["genre"] = torch.zeros_like(cond["genre"])
        return cond

    def model_fn(self, net: nn.Module):
        """Adapt a denoiser to the diffusion core's ``model_fn(x_t, t, cond, drop_mask)``."""

        def fn(x_t: Tensor, t: Tensor, cond: Mapping[str, Tensor], drop_mask=None) -> Tensor:
            return self.denoise(net, x_t, t, cond, drop_mask)

        return fn

    def mirror_x(self, x: Tensor) -> Tensor:
        """A motion in the space the diffusion runs in (normalised or not), mirrored left/right."""
        return self.normalize(mirror_vector(self.denormalize(x)))

    def denoise(self, net: nn.Module, x_t: Tensor, t: Tensor, cond: Mapping[str, Tensor], drop=None) -> Tensor:
        """The denoiser's prediction, in training and in sampling alike. With
        ``model.mirror_symmetric`` it is the mean of the prediction and the mirrored prediction
        for the mirrored input (motion mirrored, ears swapped, SSL x negated; one forward of
        both as a batch of 2B), so the model is exactly left/right equivariant: a turn learnt
        toward one side is learnt toward the other, by construction."""
        if not self.cfg.model.get("mirror_symmetric"):
            return net(x_t, t, cond["audio"], cond["ssl"], cond["genre"], drop=drop)
        b = x_t.shape[0]
        both = net(torch.cat((x_t, self.mirror_x(x_t))), torch.cat((t, t)),
                   torch.cat((cond["audio"], mirror_audio_features(cond["audio"]))),
                   torch.cat((cond["ssl"], mirror_ssl(cond["ssl"]))), torch.cat((cond["genre"], cond["genre"])),
                   drop=None if drop is None else {k: torch.cat((v, v)) for k, v in drop.items()})
        return 0.5 * (both[:b] + self.mirror_x(both[b:]))

    def _loss_schedule(self) -> list:
        entries = OmegaConf.to_container(self.cfg.loss.schedule, resolve=True) if self.cfg.loss.schedule else []
        if not any(e.get("fraction") is not None for e in entries):
            return entries
        return self.resolved_schedule(entries, self.run_epochs())

    @staticmethod
    def resolved_schedule(entries: list, run_epochs: int) -> list:
        """``loss.schedule`` with every ``fraction`` entry given its epoch for a run of
        ``run_epochs`` epochs: floor(fraction * run_epochs) + 1, so that fraction of the run's
        epochs has passed when it switches (2/3 of 33: epoch 23; of 99: epoch 67). A small
        tolerance keeps a fraction written as 0.667 for 2/3 on the epoch it means."""
        out = []
        for e in entries:
            e = dict(e)
            if e.get("fraction") is not None:
                e["epoch"] = int(math.floor(float(e["fraction"]) * int(run_epochs) + 1e-6)) + 1
            e.pop("fraction", None)
            out.append(e)
        return out

    def run_epochs(self) -> int:
        """The run's epochs: its optimiser steps (Lightning's ``estimated_stepping_batches``, which
        ``trainer.max_steps`` caps) over the steps of an epoch. Needs the trainer: a
        ``loss.schedule`` entry given as a ``fraction`` is resolved only inside a fit."""
        trainer = getattr(self, "_trainer", None)
        if trainer is None:
            raise RuntimeError("loss.schedule has an entry given as a fraction of the run: its epoch is known only "
                               "inside a fit (the run's steps and the steps of an epoch); give that entry an epoch "
                               "instead to use it outside one")
        total = float(trainer.estimated_stepping_batches)
        per_epoch = float(trainer.num_training_batches) / max(1, int(trainer.accumulate_grad_batches or 1))
        if not (math.isfinite(total) and math.isfinite(per_epoch) and per_epoch > 0):
            raise RuntimeError(f"loss.schedule: a fraction entry needs a run of known length; the trainer reports "
                               f"{total} steps and {per_epoch} steps an epoch (set trainer.max_steps or max_epochs)")
        return max(1, int(math.ceil(total / per_epoch - 1e-9)))

    def loss_weights(self, epoch: int | None = None) -> dict[str, float]:
        """Weights in force at ``epoch`` (default: the current one); a pure function of it.

        ``epoch`` is Lightning's 0-based ``current_epoch``; ``loss.schedule`` entries count
        epochs from 1, as the release does (``if self.epoch >= 5000`` with epoch = index + 1),
        so the paper's entry at 5000 is in force from index 4999 on."""
        epoch = self.current_epoch if epoch is None else epoch
        w = weights_at_epoch(dict(self.cfg.loss.weights), self._loss_schedule(), int(epoch) + 1, self.TERMS)
        out = {k: (float(w.get(k, 0.0)) if k in self.cfg.loss.terms else 0.0) for k in self.TERMS}
        if self._root_weight() > 0:  # loss.root_weight: the "root" term on top of loss.terms, every epoch
            out["root"] = self._root_weight()
        return out

    def _root_weight(self) -> float:
        """loss.root_weight where this module has the "root" term (MOSPA), else 0."""
        return float(self.cfg.loss.get("root_weight", 0.0) or 0.0) if "root" in self.TERMS else 0.0

    def selection_terms(self) -> tuple[str, ...]:
        """The terms of ``val/loss_unweighted``: every term of loss.terms weighted above 0 at
        some epoch of the schedule. The set and their weights (all 1) never change during a
        run, so checkpoints before and after a schedule switch compare on the same scale."""
        base = dict(self.cfg.loss.weights)
        schedule = self._loss_schedule()
        starts = {1} | {int(e["epoch"]) for e in schedule}
        live = set()
        for at in starts:
            w = weights_at_epoch(base, schedule, at, self.TERMS)
            live |= {k for k, v in w.items() if float(v) > 0}
        terms = set(self.cfg.loss.terms)
        if self._root_weight() > 0:
            terms.add("root")
            live.add("root")
        return tuple(k for k in self.TERMS if k in terms and k in live)

    def _noise_for(self, batch, x0: Tensor, generator: torch.Generator | None, per_sample_seed: bool):
        """Timesteps and noise: random in training; fixed per clip id in validation. In training a
        ``diffusion.train_grid_share`` of the timesteps is redrawn from the sampler's grid."""
        t, noise = draw_t_noise(tuple(x0.shape), self.diffusion.num_steps, x0.device, x0.dtype, generator,
                                fixed_for=batch if per_sample_seed else None)
        share = float(self.cfg.diffusion.get("train_grid_share", 0.0) or 0.0)
        if share > 0 and not per_sample_seed:
            grid = torch.as_tensor(space_timesteps(self.diffusion.num_steps, int(self.cfg.diffusion.sample_steps)),
                                   device=t.device)
            on = torch.rand(t.shape, generator=generator, device=t.device) < share
            pick = torch.randint(0, len(grid), t.shape, generator=generator, device=t.device)
            t = torch.where(on, grid[pick], t)
        return t, noise

    def _losses(self, net: nn.Module, batch, train: bool = True):
        x0 = batch["motion"]
        b = x0.shape[0]
        # Validation draws timesteps and noise from each clip's id, so its loss does not depend
        # on batching or on how clips are spread over DDP processes.
        t, noise = self._noise_for(batch, x0, None, per_sample_seed=not train)
        xt = self.diffusion.q_sample(x0, t, noise)
        mask = self.drop_masks(b, x0.device) if train else None
        c = self.cond_of(batch)
        pred = self.denoise(net, xt, t, c, mask)
        weights = self.loss_weights()
        # Validation also computes the terms of val/loss_unweighted that are off at this epoch.
        keep = () if train else self.selection_terms()
        terms = [k for k in self.TERMS if weights[k] > 0 or k in keep]
        losses = compute_losses(
            pred.float(), x0.float(), self.skeleton, terms, self.cfg.loss.foot_threshold,
            denormalize=self.denormalize if self.normalized else None,
        )
        total = total_loss(losses, {k: weights[k] for k in losses}, self.TERMS)
        return total, losses, weights

    # ------------------------------------------------------------ exact resume
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        save_rng_state(checkpoint)  # so a resumed run draws the same shuffles, noise and dropout

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        restore_rng_state(checkpoint)

    # ------------------------------------------------------------ Lightning hooks
    def check_finite(self, total: Tensor, losses: Mapping[str, Tensor], batch, batch_idx: int,
                     where: str = "", lr_hint: str = "optim.lr") -> None:
        """Stop with the clip ids and every term when the training loss is not finite."""
        if torch.isfinite(total):
            return
        ids = list(batch.get("id", []))
        raise FloatingPointError(
            f"non-finite training loss ({total.item()}){where} at epoch {self.current_epoch}, global step "
            f"{self.global_step}, batch {batch_idx}; clip ids {ids}. Terms: "
            + ", ".join(f"{k}={v.item():.4g}" for k, v in losses.items())
            + f". Lower {lr_hint}, set trainer.gradient_clip_val, or check these clips' data."
        )

    def training_step(self, batch, batch_idx):
        total, losses, weights = self._losses(self.net, batch)
        self.check_finite(total, losses, batch, batch_idx)
        b = batch["motion"].shape[0]
        self.log("train/loss", total, on_step=True, on_epoch=True, prog_bar=True, batch_size=b, sync_dist=True)
        for k in self.TERMS:
            if k in losses:
                self.log(f"train/{k}", losses[k], on_step=False, on_epoch=True, batch_size=b, sync_dist=True)
            self.log(f"loss_weight/{k}", float(weights[k]), on_step=False, on_epoch=True, batch_size=b, sync_dist=True)
        return total

    def on_train_batch_end(self, outputs, batch, batch_idx):
        self.ema.update(self.net)

    def validation_step(self, batch, batch_idx):
        total, losses, _ = self._losses(self.sampling_net(), batch, train=False)
        b = batch["motion"].shape[0]
        self.log("val/loss", total, on_epoch=True, prog_bar=True, batch_size=b, sync_dist=True)
        # What checkpoints are selected on (train.monitor): weights that no schedule changes.
        sel = [losses[k] for k in self.selection_terms() if k in losses]
        if sel:
            self.log("val/loss_unweighted", torch.stack([v.detach().float() for v in sel]).sum(),
                     on_epoch=True, batch_size=b, sync_dist=True)
        for k, v in losses.items():
            self.log(f"val/{k}", v, on_epoch=True, batch_size=b, sync_dist=True)
        every = max(1, int(self.cfg.train.sample_every_n_epochs))
        last = self.trainer is not None and self.trainer.max_epochs is not None and self.current_epoch + 1 >= self.trainer.max_epochs
        if batch_idx == 0 and self.cfg.train.sample_clips > 0 and ((self.current_epoch + 1) % every == 0 or last):
            k = min(int(self.cfg.train.sample_clips), b)
            sub = {key: (v[:k] if torch.is_tensor(v) else v[:k]) for key, v in batch.items()}
            gen = torch.Generator(device=batch["motion"].device).manual_seed(int(self.cfg.run.seed))
            # scored as mospa eval scores (eval.scoring; fk: FK of the rotations), sample and truth alike
            pred = scored_motion(self.generate(sub, generator=gen), self.skeleton, scoring_of(self.cfg))
            truth = scored_motion(self.denormalize(sub["motion"]), self.skeleton, scoring_of(self.cfg))
            err = (positions_from_vector(pred) - positions_from_vector(truth)).norm(dim=-1)
            self.log("val/recon_mpjpe_mm", err.mean() * 1000.0, on_epoch=True, batch_size=k, sync_dist=True)
            if self._evaluator:
                ev = self._evaluator[0].to(pred.device)
                real = ev.encode_motion(truth).double()
                self.val_fid.update(real, real=True)
                self.val_fid.update(ev.encode_motion(pred).double(), real=False)
                self.val_rprec.update(ev.encode_audio(sub["audio"], sub["ssl"], sub["genre"]).double(),
                                      ev.encode_motion(pred).double())
                self._val_embedded = True

    def on_validation_epoch_end(self) -> None:
        if self._evaluator and getattr(self, "_val_embedded", False):
            self.log("val/FID", float(next(iter(self.val_fid.compute().values()))), sync_dist=False)
            if int(self.val_rprec.pool_size) <= int(self.cfg.train.sample_clips):
                self.log("val/R@1", float(self.val_rprec.compute()["R@1"]), sync_dist=False)
            self.val_fid.reset()
            self.val_rprec.reset()
            self._val_embedded = False

    @torch.no_grad()
    def generate(self, cond_batch: Mapping[str, Any], generator: torch.Generator | None = None,
                 steps: int | None = None, guidance: float | None = None, sampler: str | None = None,
                 step_callback=None, noise: Tensor | None = None, x0_callback=None) -> Tensor:
        """Sample motion (B, T, 300) in metres for the batch's conditions."""
        d = self.cfg.diffusion
        self._check_grid(int(steps or d.sample_steps))
        audio = cond_batch["audio"]
        shape = (audio.shape[0], audio.shape[1], 300)
        guidance = float(d.guidance if guidance is None else guidance)
        x = self.diffusion.sample(
            self.model_fn(self.sampling_net()),
            shape,
            cond=self.cond_of(cond_batch),
            steps=int(steps or d.sample_steps),
            sampler=sampler or d.sampler,
            eta=float(d.ddim_eta),
            guidance=guidance,
            guidance_keys=self.guidance_keys(guidance),
            generator=generator,
            noise=noise,
            clip=d.clip,
            step_callback=step_callback,
            x0_callback=x0_callback,
            device=audio.device,
        )
        return smooth_frames(self.from_model_space(x), d.get("smooth_frames"))

    def _check_grid(self, steps: int) -> None:
        """Warn (once) when a model trained only on the sampler's grid (diffusion.train_grid_share=1)
        is sampled in a step count whose timesteps it never trained on."""
        d = self.cfg.diffusion
        if float(d.get("train_grid_share", 0.0) or 0.0) < 1.0 or getattr(self, "_grid_warned", False):
            return
        n, trained = self.diffusion.num_steps, int(d.sample_steps)
        if not set(space_timesteps(n, steps).tolist()) <= set(space_timesteps(n, trained).tolist()):
            warnings.warn(f"diffusion.train_grid_share=1: this model was trained only at the timesteps of "
                          f"{trained}-step sampling; {steps} steps visit timesteps it never saw, so expect "
                          f"worse motion (sample in {trained} steps)", stacklevel=3)
            self._grid_warned = True

    def from_model_space(self, x: Tensor) -> Tensor:
        """The sampling space -> 300-d motion in metres (the inverse of :meth:`to_model_space`)."""
        return root_from_velocity(self.denormalize(x)) if self.cfg.model.get("root_from") == "velocity" \
            else self.denormalize(x)

    def configure_optimizers(self):
        o = self.cfg.optim
        opt = build_optimizer(self.net.parameters(), o, lr=o.lr)
        total = self.trainer.estimated_stepping_batches if self.trainer is not None else 1
        total = int(total) if total and math.isfinite(total) else 1
        warmup = int(o.get("warmup_steps", 0) or 0)
        if warmup > 0:
            sched = warmup_cosine(opt, total=max(1, total), warmup=warmup, lr=o.lr, lr_min=o.lr_min)
        else:
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, total), eta_min=o.lr_min)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

