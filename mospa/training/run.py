"""``mospa train``: build the data module, the LightningModule, loggers and callbacks; fit.

The run folder is decided once, by the launching process, and handed to every DDP process
through the environment (``MOSPA_RUN_DIR``), so ``trainer.strategy=ddp`` makes one folder, not
one per process. The wandb run is always closed in a ``finally`` so a crash does not poison
the next run of a sweep.
"""

from __future__ import annotations

import json
from pathlib import Path

from omegaconf import DictConfig

from mospa.config import save_config
from mospa.config.validate import check_config
from mospa.data.audio import feature_dims
from mospa.data.datamodule import SAMDataModule, ensure_synthetic, train_motion_windows
from mospa.media.callback import MediaCallback
from mospa import runs
from mospa.runs import TrainingError
from mospa.training.registry import build_module
from mospa.utils.io import write_text_atomic

__all__ = ["TrainingError", "build_callbacks", "check_checkpoint_compatible", "train"]


def check_checkpoint_compatible(ckpt_path: str, cfg: DictConfig, audio_dim: int, ck: dict | None = None) -> int:
    """Refuse a checkpoint of another model, or one trained on another audio width (``ck``: the
    file already read).

    Returns the checkpoint's global step."""
    ck = runs.read_checkpoint(ckpt_path) if ck is None else ck
    hp = ck.get("hyper_parameters") or {}
    if "cfg" not in hp or "audio_dim" not in hp:
        raise TrainingError(f"{ckpt_path} is not a mospa training checkpoint (no saved config)")
    old = hp["cfg"].get("model") or {}
    if old.get("name") != cfg.model.name:
        raise TrainingError(f"{ckpt_path} holds model '{old.get('name')}', but model.name={cfg.model.name}")
    for key in ("latent_dim", "num_layers", "num_heads", "ff_dim", "use_genre", "use_ssl"):
        if key in old and old[key] != cfg.model[key]:
            raise TrainingError(
                f"{ckpt_path} was trained with model.{key}={old[key]}, but this config has "
                f"model.{key}={cfg.model[key]}; resume with the same model settings"
            )
    if int(hp["audio_dim"]) != int(audio_dim):
        raise TrainingError(
            f"{ckpt_path} expects {hp['audio_dim']}-d audio features, but data.feature_parts gives "
            f"{audio_dim}; use the feature parts it was trained with ({hp['cfg']['data']['feature_parts']})"
        )
    return int(ck.get("global_step", 0))


def build_callbacks(cfg: DictConfig, run_dir: Path) -> list:
    from lightning.pytorch.callbacks import (  # lazy: lightning (about 1 s to import) only when a trainer is built
        LearningRateMonitor,
        ModelCheckpoint,
    )

    cbs: list = [
        ModelCheckpoint(
            dirpath=str(run_dir / "checkpoints"),
            filename="best-{epoch:04d}",
            monitor=cfg.train.monitor,
            mode=cfg.train.monitor_mode,
            save_top_k=1,
            save_last=True,
            every_n_epochs=max(1, int(cfg.train.save_every_n_epochs)),
            auto_insert_metric_name=False,
        ),
        LearningRateMonitor(logging_interval="epoch"),
        runs.CheckpointStamp(),
        *runs.progress_callbacks(cfg),
    ]
    if int(cfg.train.get("media_every_n_epochs") or 0) > 0:
        # Videos of a few fixed validation clips, in run_dir/media/ and in wandb (off by default).

        cbs.append(MediaCallback.from_config(cfg, run_dir))
    return cbs


def train(cfg: DictConfig, datamodule=None, callbacks: list | None = None) -> Path:
    """Train as configured; returns the run folder. ``callbacks`` are added to the defaults.

    Everything that can refuse the run (a used run folder, bad data, a checkpoint that does not
    fit) is checked before the run folder is made or changed; the folder is locked for this
    process for the whole run (:func:`mospa.runs.lock_run_dir`)."""

    check_config(cfg)  # value ranges, before anything is read or written
    run_dir = runs.resolve_run_dir(cfg)
    with runs.lock_run_dir(run_dir, "train"):  # one process per run folder
        return _train(cfg, run_dir, datamodule, callbacks)


def _train(cfg: DictConfig, run_dir: Path, datamodule, callbacks) -> Path:

    import lightning as L  # lazy: lightning (about 1 s to import) only when a trainer is built
    import torch  # lazy: torch stays out of the light paths


    overwrite = runs.claim_run_dir(cfg, run_dir)
    # The checkpoint to resume is read (as data) and checked before the data is touched.
    ckpt, ck = runs.resume_checkpoint(cfg, run_dir)
    resume_step = (check_checkpoint_compatible(ckpt, cfg, feature_dims(list(cfg.data.feature_parts)), ck=ck)
                   if ckpt else None)
    del ck
    L.seed_everything(int(cfg.run.seed), workers=True, verbose=False)
    if str(cfg.trainer.precision).startswith(("16", "bf16")) or cfg.trainer.accelerator == "gpu":
        torch.set_float32_matmul_precision("high")

    dm = datamodule or SAMDataModule(cfg.data, cfg.body)
    if not runs.is_child_process():
        # The built-in synthetic data is made on first use, then the data is checked and its
        # features cached, all before the run folder exists (bad data leaves no folder behind).
        ensure_synthetic(cfg.data)
        dm.prepare_data()
    dm.setup("fit")
    if ckpt and int(dm.audio_dim) != feature_dims(list(cfg.data.feature_parts)):  # pragma: no cover - a custom dm
        check_checkpoint_compatible(ckpt, cfg, dm.audio_dim)

    # Motion statistics (data.normalize_motion) come from the training split and travel in the checkpoint.
    stats = {"mean": dm.stats.mean, "std": dm.stats.std_floored} if cfg.data.normalize_motion else None
    model = build_module(cfg, audio_dim=dm.audio_dim, stats=stats)
    if hasattr(model, "prepare_from_data") and ckpt is None:
        # Baselines fit their normalisers on the training split (restored from the checkpoint
        # when resuming). Deterministic, so every DDP process computes the same.
        model.prepare_from_data(train_motion_windows(dm))
    trainer_kw = runs.trainer_kwargs(cfg)
    if not model.automatic_optimization:
        # Manual optimisation (multi-stage baselines): the module clips gradients itself.
        trainer_kw.pop("gradient_clip_val", None)
        if int(trainer_kw.get("accumulate_grad_batches", 1)) != 1:
            raise TrainingError(
                f"model.name={cfg.model.name} optimises manually (one optimiser per stage); "
                f"trainer.accumulate_grad_batches must be 1, got {trainer_kw['accumulate_grad_batches']}"
            )
        trainer_kw.pop("accumulate_grad_batches", None)
        # A stage trains some networks and leaves the others without gradients: DDP must be
        # told to expect unused parameters.
        strategy = trainer_kw.get("strategy")
        if strategy in ("ddp", "ddp_spawn", "ddp_fork", "ddp_notebook"):
            trainer_kw["strategy"] = f"{strategy}_find_unused_parameters_true"
    runs.open_run_dir(run_dir, overwrite)
    run_name = cfg.run.name or run_dir.name
    if not runs.is_child_process():
        save_config(cfg, run_dir)
    loggers = runs.build_loggers(cfg, run_dir, run_name, resume_step)
    trainer = L.Trainer(
        default_root_dir=str(run_dir),
        logger=loggers or False,
        callbacks=build_callbacks(cfg, run_dir) + list(callbacks or []),
        **trainer_kw,
    )
    if int(cfg.data.batch_size) % int(trainer.world_size):
        # (the data module checks this in setup, which ran above, before the trainer existed)
        raise TrainingError(
            f"data.batch_size={cfg.data.batch_size} (the global batch) is not divisible by the world size "
            f"{trainer.world_size}; choose a multiple of {trainer.world_size}"
        )
    try:
        if trainer.is_global_zero:
            info = {
                "git_commit": runs.git_commit(),
                "dataset_root": str(dm.root),
                "dataset_fingerprint": dm.fingerprint,
                "audio_dim": dm.audio_dim,
                "model": cfg.model.name,
                "parameters": sum(p.numel() for p in model.net.parameters()),
                "resumed_from": ckpt,
                "world_size": trainer.world_size,
            }

            write_text_atomic(run_dir / "run.json", json.dumps(info, indent=2))
        # weights_only: Lightning's own load of the resumed file is a safe one too.
        trainer.fit(model, datamodule=dm, ckpt_path=ckpt, weights_only=True)
    finally:
        runs.finish_wandb()
    return run_dir
