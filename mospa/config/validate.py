"""Range checks of a composed configuration, run before a command does any work.

:func:`mospa.config.compose.compose` already refuses unknown keys and values of the wrong type;
this module refuses values of the right type that no run can use (``optim.lr=nan``,
``data.batch_size=0``, ``model.num_heads=3`` for a width of 128, ``eval.ssl=bogus`` ...), each as
one :class:`~mospa.config.compose.ConfigError` line naming the key, its value and the accepted
range. ``mospa train``, ``train-evaluator``, ``run`` and ``eval`` call :func:`check_config` before
they read data, features or checkpoints, so a refused run leaves nothing behind.

Only keys the schema (:mod:`mospa.config.schema`) declares are checked; a key missing from
``cfg`` (an older checkpoint's config) is skipped.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

from omegaconf import DictConfig, ListConfig, OmegaConf

from mospa.config import schema
from mospa.config.compose import ConfigError

_MISSING = object()

#: Values of ``train.monitor_mode`` (Lightning's ModelCheckpoint).
MONITOR_MODES = ("min", "max")


def _get(cfg: DictConfig, key: str) -> Any:
    return OmegaConf.select(cfg, key, default=_MISSING, throw_on_missing=False)


def _show(value: Any) -> str:
    if isinstance(value, (DictConfig, ListConfig)):
        value = OmegaConf.to_container(value)
    if isinstance(value, str):
        return value if value and value.strip() == value else repr(value)
    if isinstance(value, list):
        return "[" + ",".join(_show(v) for v in value) + "]"
    return str(value)


def _refuse(key: str, value: Any, what: str) -> None:
    raise ConfigError(f"{key}={_show(value)}: {what}")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _whole(cfg, key: str, low: int, what: str | None = None, optional: bool = False) -> None:
    """A whole number >= ``low`` (None allowed where ``optional``)."""
    v = _get(cfg, key)
    if v is _MISSING or (v is None and optional):
        return
    if not (isinstance(v, int) and not isinstance(v, bool) and v >= low):
        _refuse(key, v, what or f"must be a whole number >= {low}" + (" (or null)" if optional else ""))


def _number(cfg, key: str, low: float | None = None, *, above: bool = False, high: float | None = None,
            below: bool = False, optional: bool = False, what: str | None = None) -> None:
    """A finite number with ``low <=`` (``<`` where ``above``) and ``<= high`` (``<`` where ``below``)."""
    v = _get(cfg, key)
    if v is _MISSING or (v is None and optional):
        return
    ok = _is_number(v) and math.isfinite(v)
    if ok and low is not None:
        ok = v > low if above else v >= low
    if ok and high is not None:
        ok = v < high if below else v <= high
    if not ok:
        if what is None:
            if low is not None and high is not None:
                what = f"must be a finite number in {'(' if above else '['}{low:g}, {high:g}{')' if below else ']'}"
            elif low is not None:
                what = f"must be a finite number {'>' if above else '>='} {low:g}"
            else:
                what = "must be a finite number"
            if optional:
                what += " (or null)"
        _refuse(key, v, what)


def _prob(cfg, key: str, *, below_one: bool = False, optional: bool = False, note: str = "") -> None:
    """A probability in [0, 1] ([0, 1) where ``below_one``)."""
    what = f"must be a probability in [0, {'1)' if below_one else '1]'}" + (" (or null)" if optional else "") + note
    _number(cfg, key, 0.0, high=1.0, below=below_one, optional=optional, what=what)


def _choice(cfg, key: str, accepted: Iterable[str], note: str = "") -> None:
    v = _get(cfg, key)
    accepted = tuple(accepted)
    if v is _MISSING:
        return
    if v not in accepted:
        _refuse(key, v, f"must be one of {', '.join(accepted)}{note}")


def _divides(cfg, heads_key: str, width_key: str) -> None:
    """``width_key`` divisible by ``heads_key`` (attention heads split the width evenly)."""
    heads, width = _get(cfg, heads_key), _get(cfg, width_key)
    if heads is _MISSING or width is _MISSING or not isinstance(heads, int) or not isinstance(width, int):
        return
    if heads >= 1 and width % heads:
        near = [d for d in range(1, width + 1) if width % d == 0 and d <= max(heads * 2, 16)][-4:]
        _refuse(heads_key, heads, f"must divide {width_key}={width} (each head gets an equal share); "
                                  f"choose e.g. one of {', '.join(map(str, near))}")


def _values(cfg, key: str, check) -> None:
    """Apply ``check(sub_key, value)`` to every value of a mapping key."""
    node = _get(cfg, key)
    if isinstance(node, DictConfig):
        for k in node:
            check(f"{key}.{k}", node[k])


def _ears_hold_frames(cfg) -> None:
    """data.ears_hold_frames: with data.ears_hold > 0, a non-empty list of whole frames in
    [0, data.window) (each a frame of the window from which the ears are held)."""
    hold, frames, window = _get(cfg, "data.ears_hold"), _get(cfg, "data.ears_hold_frames"), _get(cfg, "data.window")
    if frames is _MISSING or not (_is_number(hold) and hold > 0):
        return
    if not isinstance(window, int) or isinstance(window, bool):
        return
    values = list(frames) if isinstance(frames, (ListConfig, list, tuple)) else None
    ok = bool(values) and all(isinstance(k, int) and not isinstance(k, bool) and 0 <= k < window for k in values)
    if not ok:
        _refuse("data.ears_hold_frames", frames,
                f"must be a non-empty list of whole frames in [0, {window}) (data.window={window}) "
                f"while data.ears_hold > 0")


def _eval_ssl_modes() -> tuple[str, ...]:

    return tuple(schema.SSL_MODES)


def check_config(cfg: DictConfig | dict) -> None:
    """Refuse (one :class:`ConfigError`) the first value of ``cfg`` outside its accepted range."""
    if not isinstance(cfg, DictConfig):
        cfg = OmegaConf.create(cfg)

    # ---- data
    for key in ("data.src_fps", "data.fps", "data.window", "data.stride", "data.batch_size",
                "data.extract_workers", "data.synth.sequences", "data.synth.workers"):
        _whole(cfg, key, 1)
    _whole(cfg, "data.num_workers", 0)
    _prob(cfg, "data.mirror_augment", note=" (the share of training windows served mirrored)")
    _prob(cfg, "data.ssl_hold", note=" (the share of training windows whose SSL is held)")
    _prob(cfg, "data.ssl_hold_start", note=" (the share of held windows held from frame 0)")
    _prob(cfg, "data.ears_hold", note=" (the share of training windows served with held ears)")
    _ears_hold_frames(cfg)

    # ---- model
    for key in ("model.latent_dim", "model.num_layers", "model.num_heads", "model.ff_dim", "model.audio_hidden"):
        _whole(cfg, key, 1)
    _divides(cfg, "model.num_heads", "model.latent_dim")
    _prob(cfg, "model.dropout", below_one=True)
    _prob(cfg, "model.attn_dropout", below_one=True, optional=True)
    stages = _get(cfg, "model.stages")
    if isinstance(stages, ListConfig):
        for i in range(len(stages)):
            _number(cfg, f"model.stages.{i}.fraction", 0.0, above=True)
            _number(cfg, f"model.stages.{i}.lr", 0.0, above=True, optional=True)
    name = _get(cfg, "model.name")
    if name in ("edge", "lodge"):  # LODGE's stages use EDGE's denoiser
        _whole(cfg, "model.edge.cond_layers", 0)
        _number(cfg, "model.edge.rotary_theta", 0.0, above=True)
    for section in ("edge", "popdg", "lodge"):
        if name == section:
            _number(cfg, f"model.{section}.contact_speed", 0.0, above=True)
            _prob(cfg, f"model.{section}.contact_threshold")
    if name == "popdg":
        for key in ("music_layers", "channel_heads", "space_heads", "joint_dim"):
            _whole(cfg, f"model.popdg.{key}", 1)
        _divides(cfg, "model.popdg.space_heads", "model.popdg.joint_dim")
        _divides(cfg, "model.popdg.channel_heads", "data.window")
    if name == "lodge":
        for key in ("primitive_frames", "num_primitives", "style_noise_dim", "disc_layers"):
            _whole(cfg, f"model.lodge.{key}", 1)
        for key in ("beat_jitter", "beat_margin", "hard_frames", "soft_until", "cond_layers"):
            _whole(cfg, f"model.lodge.{key}", 0)
        _number(cfg, "model.lodge.beat_sigma", 0.0, above=True)
        _number(cfg, "model.lodge.soft", 0.0, high=1.0)
    if name == "bailando":
        for key in ("codebook_size", "code_dim", "vq_width", "vq_depth", "downsample", "root_width",
                    "base_layers", "head_layers"):
            _whole(cfg, f"model.bailando.{key}", 1)
        _whole(cfg, "model.bailando.ik_iters", 0)
        _number(cfg, "model.bailando.codebook_decay", 0.0, high=1.0, below=True)
        _number(cfg, "model.bailando.dead_code_threshold", 0.0)
        _number(cfg, "model.bailando.beat_sigma", 0.0, above=True)
        _number(cfg, "model.bailando.reward_beat")
        _number(cfg, "model.bailando.reward_face")

    # ---- diffusion
    _whole(cfg, "diffusion.steps", 1)
    _whole(cfg, "diffusion.sample_steps", 1)
    steps, sample_steps = _get(cfg, "diffusion.steps"), _get(cfg, "diffusion.sample_steps")
    if isinstance(steps, int) and isinstance(sample_steps, int) and sample_steps > steps:
        _refuse("diffusion.sample_steps", sample_steps,
                f"must be 1..diffusion.steps={steps} (sampling respaces the trained steps)")
    _number(cfg, "diffusion.ddim_eta", 0.0)
    _prob(cfg, "diffusion.train_grid_share", note=" (the share of training timesteps on the sampler's grid; 0 = uniform)")
    _number(cfg, "diffusion.guidance", 0.0, what="must be a finite number >= 0 (1.0 = no guidance)")
    _number(cfg, "model.output_lowpass", 0.0,
            what="must be a finite number >= 0 (a Gaussian sigma in frames on the denoiser's output; 0 = off)")
    if float(cfg.model.get("output_lowpass") or 0.0) > 0 and cfg.diffusion.predict != "x0":
        raise ConfigError(f"model.output_lowpass={cfg.model.output_lowpass} filters a predicted x0 over frames; "
                          f"diffusion.predict={cfg.diffusion.predict!r} predicts noise, which is white: "
                          "set diffusion.predict=x0 or model.output_lowpass=0")
    if cfg.model.get("mirror_symmetric") and (cfg.diffusion.predict != "x0" or cfg.model.name != "mospa"):
        raise ConfigError(f"model.mirror_symmetric=true mirrors the MOSPA denoiser's predicted x0; "
                          f"model.name={cfg.model.name!r}, diffusion.predict={cfg.diffusion.predict!r}: "
                          "use model=mospa with diffusion.predict=x0, or model.mirror_symmetric=false")
    _number(cfg, "diffusion.smooth_frames", 0.0,
            what="must be a finite number >= 0 (a Gaussian sigma in frames; 0 = off)")
    _number(cfg, "diffusion.clip", 0.0, above=True, optional=True)
    _values(cfg, "diffusion.cond_drop", lambda k, v: _prob(cfg, k))
    guidance_drop = _get(cfg, "diffusion.guidance_drop")
    if guidance_drop not in (None, _MISSING) and not (
            isinstance(guidance_drop, ListConfig) and all(isinstance(k, str) for k in guidance_drop)):
        _refuse("diffusion.guidance_drop", guidance_drop,
                "must be null (drop every condition training dropped) or a list of condition names, e.g. [ssl]")

    # ---- loss
    _values(cfg, "loss.weights", lambda k, v: _number(cfg, k, 0.0))
    schedule = _get(cfg, "loss.schedule")
    if isinstance(schedule, ListConfig):
        for i in range(len(schedule)):
            _whole(cfg, f"loss.schedule.{i}.epoch", 0)
            _number(cfg, f"loss.schedule.{i}.fraction", 0.0, high=1.0, optional=True,
                    what="must be a fraction of the run in [0, 1] (or null: the entry's epoch decides)")
            _values(cfg, f"loss.schedule.{i}.weights", lambda k, v: _number(cfg, k, 0.0))
        fractions = [i for i in range(len(schedule)) if _get(cfg, f"loss.schedule.{i}.fraction") not in (None, _MISSING)]
        if fractions and _get(cfg, "trainer.max_time") not in (None, _MISSING):
            raise ConfigError(f"loss.schedule.{fractions[0]}.fraction is a fraction of the run's steps, but "
                              f"trainer.max_time={_show(_get(cfg, 'trainer.max_time'))} stops the run at a time no "
                              "step count knows in advance: give that entry an epoch, or bound the run by "
                              "trainer.max_steps / trainer.max_epochs")
    _number(cfg, "loss.foot_threshold", 0.0, above=True)
    _number(cfg, "loss.root_weight", 0.0)

    # ---- optim
    _number(cfg, "optim.lr", 0.0, above=True)
    _number(cfg, "optim.lr_min", 0.0)
    _number(cfg, "optim.weight_decay", 0.0)
    _whole(cfg, "optim.warmup_steps", 0)
    _prob(cfg, "optim.ema_decay", note=" (the EMA's decay rate)")
    betas = _get(cfg, "optim.betas")
    if isinstance(betas, ListConfig):
        for i in range(len(betas)):
            _number(cfg, f"optim.betas.{i}", 0.0, high=1.0, below=True, what="must be a decay rate in [0, 1)")
        want = {"adam": 2, "adamw": 2, "adan": 3}.get(str(_get(cfg, "optim.name")))
        if want is not None and len(betas) != want:
            _refuse("optim.betas", betas, f"optim.name={_get(cfg, 'optim.name')} takes {want} betas, got {len(betas)}")

    # ---- train
    for key in ("train.sample_every_n_epochs", "train.sample_clips", "train.save_every_n_epochs",
                "train.media_every_n_epochs"):
        _whole(cfg, key, 0)
    _whole(cfg, "train.media_clips", 1)
    _whole(cfg, "train.media_fps", 1)
    size = _get(cfg, "train.media_size")
    if size is not _MISSING and not (isinstance(size, ListConfig) and len(size) == 2
                                     and all(isinstance(s, int) and s >= 1 for s in size)):
        _refuse("train.media_size", size, "must be [width, height] in whole pixels >= 1")
    _choice(cfg, "train.monitor_mode", MONITOR_MODES)

    # ---- trainer (Lightning's ranges: -1 = no limit for max_epochs / max_steps, all for sanity steps)
    _whole(cfg, "trainer.num_nodes", 1)
    _whole(cfg, "trainer.max_epochs", -1, optional=True,
           what="must be -1 (no limit), a whole number >= 0, or null")
    _whole(cfg, "trainer.max_steps", -1, what="must be -1 (no limit) or a whole number >= 0")
    _whole(cfg, "trainer.num_sanity_val_steps", -1, what="must be -1 (every validation batch) or a whole number >= 0")
    _whole(cfg, "trainer.accumulate_grad_batches", 1)
    _whole(cfg, "trainer.log_every_n_steps", 1)
    _whole(cfg, "trainer.check_val_every_n_epoch", 1, optional=True)
    _number(cfg, "trainer.gradient_clip_val", 0.0, optional=True)

    # ---- eval
    for key in ("eval.repeats", "eval.batch_size", "eval.top_k", "eval.diversity_pairs"):
        _whole(cfg, key, 1)
    _whole(cfg, "eval.pool_size", 2)
    for key in ("eval.steps", "eval.reference_repeats", "eval.max_clips"):
        _whole(cfg, key, 1, optional=True)
    _number(cfg, "eval.guidance", 0.0, optional=True)
    _number(cfg, "eval.floor", optional=True)
    _number(cfg, "eval.floor_percentile", 0.0, high=100.0)
    _number(cfg, "eval.static_tolerance", 0.0)
    if _get(cfg, "eval.ssl") is not _MISSING:
        _choice(cfg, "eval.ssl", _eval_ssl_modes(), " (the SSL the model is given while scored)")

    # ---- sample (the closed loop's hop; its bound by the window is checked with the model)
    _whole(cfg, "sample.hop", 1)
    _whole(cfg, "sample.context", 0, optional=True)

    # ---- evaluator
    _prob(cfg, "evaluator.holdout", below_one=True, note=" (the share of sequences held out; 0 = none)")
    _number(cfg, "evaluator.margin", 0.0, above=True)
    _number(cfg, "evaluator.lr", 0.0, above=True)
    _whole(cfg, "evaluator.batch_size", 2, what="must be a whole number >= 2 (the contrastive loss needs 2 pairs)")
    _whole(cfg, "evaluator.max_epochs", 1)
    _whole(cfg, "evaluator.recon_epochs", 0)
    _number(cfg, "evaluator.recon_weight", 0.0)
    _whole(cfg, "evaluator.audio_hidden", 5, what="must be a whole number >= 5 (4 of it are the SSL and genre)")
    for key in ("gru_hidden", "gru_layers", "motion_latent", "motion_layers", "motion_heads", "motion_ff"):
        _whole(cfg, f"evaluator.{key}", 1)
    _divides(cfg, "evaluator.motion_heads", "evaluator.motion_latent")
    _prob(cfg, "evaluator.dropout", below_one=True)


__all__ = ["MONITOR_MODES", "check_config"]
