"""The training machinery every baseline shares: stages, optimisers, loss weights, EMA.

A baseline subclasses `BaselineModule` and fills in five methods:

    STAGES = ("main",)                       # stage names, trained in this order
    TERMS = (...)                            # every loss term it can return
    build()                                  # make its networks in self.nets (a ModuleDict)
    stage_parameters(stage) -> [params]      # what that stage's optimiser trains
    stage_losses(stage, batch, train) -> {term: scalar}   # raw (unweighted) terms
    generate(cond_batch, generator=None, steps=None, guidance=None, sampler=None,
             step_callback=None, noise=None) -> (B, T, 300) motion in metres
    prepare_from_data(motion (N, T, 300) metres)           # optional: fit normalisers

Stages (``model.stages``: name, fraction, lr). Stage s owns the epochs
[round(E * c_{s-1}), round(E * c_s)) of E = trainer.max_epochs, c_s the normalised cumulative
fraction (every stage gets at least one epoch), so the active stage is a pure function of
``current_epoch``: a run killed in any stage resumes in that stage, with its optimiser and
schedule state, from one ``mospa train model=...``. Each stage has its own optimiser
(``optim.name``; lr = the stage's lr or optim.lr) and a per-step cosine from lr to
lr * optim.lr_min / optim.lr over the stage's steps. Optimisation is manual (Lightning's
automatic mode has one optimiser); ``trainer.gradient_clip_val`` is applied here, and
``trainer.accumulate_grad_batches`` must be 1.

Loss: total = sum of loss.weights[term] * term over the terms of ``loss.terms`` that the stage
returned, with loss.schedule applied by epoch (the same mechanism as MOSPA's). Validation
computes the same terms with ``train=False`` (timesteps and noise fixed per clip id).
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import torch
from torch import Tensor, nn

from mospa.diffusion.schedule import draw_t_noise
from mospa.models.conditions import CONDITIONS
from mospa.training.losses import total_loss
from mospa.training.module import EMA, MotionDiffusionModule
from mospa.training.optim import build_optimizer, cosine_factor


class BaselineModule(MotionDiffusionModule):
    STAGES: tuple[str, ...] = ("main",)
    TERMS: tuple[str, ...] = ()
    # Whether mospa.generation.sample.generate_long may continue a clip by inpainting in this model's
    # sampling space (to_model_space + self.diffusion); one-window models say False.
    SUPPORTS_LONG: bool = False

    def __init__(self, cfg, audio_dim: int, stats: Mapping[str, Any] | None = None):
        super().__init__(cfg, audio_dim, stats)
        self.automatic_optimization = False
        self._stage_ends = self._stage_epochs()

    # ------------------------------------------------------------ to be filled in
    def build(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def stage_parameters(self, stage: str) -> list[nn.Parameter]:
        return [p for p in self.net.parameters() if p.requires_grad]

    def stage_losses(self, stage: str, batch: Mapping[str, Any], train: bool) -> dict[str, Tensor]:  # pragma: no cover
        raise NotImplementedError

    def prepare_from_data(self, motion: Tensor) -> None:
        """Fit data-dependent buffers (normalisers) on train windows (N, T, 300) in metres."""

    # ------------------------------------------------------------ construction
    def _build(self) -> None:
        self.net = nn.ModuleDict()
        self.build()
        self.ema = EMA(self.net, self.cfg.optim.ema_decay) if self.cfg.optim.use_ema else None

    @property
    def nets(self) -> nn.ModuleDict:
        return self.net  # type: ignore[return-value]

    def sampling_nets(self) -> nn.ModuleDict:
        return self.ema.net if self.ema is not None else self.net  # type: ignore[return-value]

    def sampling_net(self) -> nn.Module:
        return self.sampling_nets()

    def nets_for(self, train: bool) -> nn.ModuleDict:
        """The live networks in training, the sampling (EMA) copy in validation."""
        return self.net if train else self.sampling_nets()  # type: ignore[return-value]

    # ------------------------------------------------------------ data helpers
    def raw_motion(self, batch: Mapping[str, Any]) -> Tensor:
        """The batch's motion (B, T, 300) in metres (undoes data.normalize_motion)."""
        return self.denormalize(batch["motion"].float())

    def draw_t_noise(self, batch: Mapping[str, Any], shape: tuple[int, ...], num_steps: int, train: bool,
                     device=None) -> tuple[Tensor, Tensor]:
        """Timesteps (B,) and noise of ``shape``: random in training, fixed per clip id (and
        start frame) in validation, so val/loss does not depend on batching."""
        return draw_t_noise(tuple(shape), int(num_steps), device or batch["audio"].device,
                            fixed_for=None if train else batch)

    def sample_kwargs(self, steps=None, guidance=None, sampler=None) -> dict[str, Any]:
        """Keyword arguments for mospa.diffusion.samplers.sample from cfg.diffusion."""
        d = self.cfg.diffusion
        guidance = float(d.guidance if guidance is None else guidance)
        return {
            "steps": int(steps or d.sample_steps),
            "sampler": sampler or d.sampler,
            "eta": float(d.ddim_eta),
            "guidance": guidance,
            # the unconditional pass drops only what training dropped (refused if nothing)
            "guidance_keys": self.guidance_keys(guidance),
            "clip": d.clip,
        }

    @staticmethod
    def cond_model_fn(net: nn.Module, **extra: Any):
        """Adapt a (x_t, t, audio, ssl, genre, drop=...) network to the sampler's model_fn."""

        def fn(x_t: Tensor, t: Tensor, cond: Mapping[str, Tensor], drop_mask=None) -> Tensor:
            return net(x_t, t, cond["audio"], cond["ssl"], cond["genre"], drop=drop_mask, **extra)

        return fn

    # ------------------------------------------------------------ stages
    def _stage_epochs(self) -> list[int]:
        """End epoch (exclusive) of each stage, from model.stages and trainer.max_epochs."""
        spec = list(self.cfg.model.stages or [])
        if not spec:
            if len(self.STAGES) > 1:
                raise ValueError(
                    f"model.name={self.cfg.model.name} trains in stages {list(self.STAGES)}; list them in "
                    f"model.stages (name, fraction, lr), e.g. in configs/model/{self.cfg.model.name}.yaml"
                )
            spec = [{"name": self.STAGES[0], "fraction": 1.0, "lr": None}]
        names = [str(s["name"]) for s in spec]
        if names != list(self.STAGES):
            raise ValueError(
                f"model.stages names {names} do not match model.name={self.cfg.model.name}'s stages "
                f"{list(self.STAGES)} (same names, same order)"
            )
        fr = [float(s["fraction"]) for s in spec]
        if any(f <= 0 for f in fr):
            raise ValueError(f"model.stages: every fraction must be > 0, got {fr}")
        self._stage_lrs = [None if s.get("lr") is None else float(s["lr"]) for s in spec]
        epochs = self.cfg.trainer.max_epochs
        if epochs is None or int(epochs) < 0:
            # Step-limited runs (trainer.max_steps): stages split a nominal 1000 epochs; set
            # trainer.max_epochs to place them exactly.
            epochs = 1000
        epochs = int(epochs)
        n = len(fr)
        if epochs < n:
            raise ValueError(
                f"trainer.max_epochs={epochs} is fewer than the {n} training stages {names}; "
                f"give every stage at least one epoch"
            )
        total = sum(fr)
        ends, acc = [], 0.0
        for i, f in enumerate(fr):
            acc += f
            end = int(round(epochs * acc / total))
            lo = (ends[-1] if ends else 0) + 1
            hi = epochs - (n - 1 - i)
            ends.append(min(max(end, lo), hi))
        ends[-1] = epochs
        return ends

    def stage_at(self, epoch: int) -> str:
        for name, end in zip(self.STAGES, self._stage_ends):
            if epoch < end:
                return name
        return self.STAGES[-1]

    def current_stage(self) -> str:
        return self.stage_at(int(self.current_epoch))

    def stage_epoch_range(self, stage: str) -> tuple[int, int]:
        i = self.STAGES.index(stage)
        return (self._stage_ends[i - 1] if i else 0), self._stage_ends[i]

    # ------------------------------------------------------------ losses
    def _losses(self, net, batch, train: bool = True):
        stage = self.current_stage()
        losses = self.stage_losses(stage, batch, train)
        unknown = [k for k in losses if k not in self.TERMS]
        if unknown:
            raise ValueError(f"{type(self).__name__}.stage_losses returned unknown term(s) {unknown}")
        weights = self.loss_weights()
        used = {k: v for k, v in losses.items() if weights.get(k, 0.0) > 0}
        if not used:
            raise ValueError(
                f"stage '{stage}' of model.name={self.cfg.model.name} returned terms {sorted(losses)}, none of "
                f"them weighted in loss.terms={list(self.cfg.loss.terms)}: nothing to train"
            )
        total = total_loss(used, {k: weights[k] for k in used}, self.TERMS)
        return total, losses, weights

    # ------------------------------------------------------------ optimisation
    def configure_optimizers(self):

        o = self.cfg.optim
        floor = float(o.lr_min) / float(o.lr) if float(o.lr) > 0 else 1.0
        total_steps = self.trainer.estimated_stepping_batches if self.trainer is not None else 1
        total_steps = int(total_steps) if total_steps and math.isfinite(total_steps) else 1
        max_epochs = max(1, self._stage_ends[-1])
        opts, scheds = [], []
        for i, stage in enumerate(self.STAGES):
            params = _unique(self.stage_parameters(stage))
            if not params:
                raise ValueError(f"stage '{stage}' of model.name={self.cfg.model.name} has no parameters to train")
            lr = self._stage_lrs[i] if self._stage_lrs[i] is not None else float(o.lr)
            opt = build_optimizer(params, o, lr=lr)
            lo, hi = self.stage_epoch_range(stage)
            steps = max(1, int(round(total_steps * (hi - lo) / max_epochs)))
            sched = torch.optim.lr_scheduler.LambdaLR(opt, _CosineLambda(steps, floor))
            opts.append(opt)
            scheds.append(sched)
        return opts, scheds

    def training_step(self, batch, batch_idx):
        stage = self.current_stage()
        i = self.STAGES.index(stage)
        opts = self.optimizers()
        opts = opts if isinstance(opts, list) else [opts]
        scheds = self.lr_schedulers()
        scheds = scheds if isinstance(scheds, list) else [scheds]
        opt = opts[i]
        total, losses, weights = self._losses(self.net, batch, train=True)
        self.check_finite(total, losses, batch, batch_idx, where=f" in stage '{stage}'",
                          lr_hint="optim.lr or the stage's lr (model.stages)")
        self.zero_grad(set_to_none=True)
        if total.requires_grad:
            self.manual_backward(total)
            clip = self.cfg.trainer.gradient_clip_val
            if clip:
                self.clip_gradients(opt, gradient_clip_val=float(clip), gradient_clip_algorithm="norm")
            opt.step()
        scheds[i].step()
        b = batch["motion"].shape[0]
        self.log("train/loss", total, on_step=True, on_epoch=True, prog_bar=True, batch_size=b, sync_dist=True)
        self.log("train/stage", float(i), on_step=False, on_epoch=True, batch_size=b, sync_dist=True)
        self.log("train/lr", float(opt.param_groups[0]["lr"]), on_step=True, on_epoch=False, batch_size=b)
        for k, v in losses.items():
            self.log(f"train/{k}", v, on_step=False, on_epoch=True, batch_size=b, sync_dist=True)
        for k in self.TERMS:
            self.log(f"loss_weight/{k}", float(weights[k]), on_step=False, on_epoch=True, batch_size=b, sync_dist=True)
        return total

    def on_train_batch_end(self, outputs, batch, batch_idx):
        if self.ema is not None:
            self.ema.update(self.net)


class _CosineLambda:
    """Picklable lr lambda (checkpoints keep schedulers' state)."""

    def __init__(self, steps: int, floor: float) -> None:
        self.steps, self.floor = int(steps), float(floor)

    def __call__(self, step: int) -> float:
        return cosine_factor(step, self.steps, self.floor)


def _unique(params: Iterable[nn.Parameter]) -> list[nn.Parameter]:
    seen, out = set(), []
    for p in params:
        if id(p) not in seen and p.requires_grad:
            seen.add(id(p))
            out.append(p)
    return out


__all__ = ["BaselineModule", "CONDITIONS"]
