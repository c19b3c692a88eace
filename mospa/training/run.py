"""``mospa train``: build the data module, the LightningModule, loggers and callbacks; fit.

The run folder is decided once, by the launching process, and handed to every DDP process
through the environment (``MOSPA_RUN_DIR``), so ``trainer.strategy=ddp`` makes one folder, not
one per process. The wandb run is always closed in a ``finally`` so a crash does not poison
the next run of a sweep.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import subprocess
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

RUN_DIR_ENV = "MOSPA_RUN_DIR"


class TrainingError(ValueError):
    """A problem with a training set-up, phrased for the user."""


def _is_child_process() -> bool:
    return int(os.environ.get("LOCAL_RANK", "0")) > 0 or int(os.environ.get("NODE_RANK", "0")) > 0


def resolve_run_dir(cfg: DictConfig, command: str = "train") -> Path:
    """``run.dir``, or the folder the launcher chose, or a new ``runs/<command>-<time>``."""
    if cfg.run.dir:
        path = Path(cfg.run.dir)
    elif os.environ.get(RUN_DIR_ENV):
        path = Path(os.environ[RUN_DIR_ENV])
    else:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        path = Path("runs") / f"{command}-{stamp}"
    path = path.resolve()
    os.environ[RUN_DIR_ENV] = str(path)  # inherited by DDP processes Lightning launches
    return path


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=5
        )
        sha = out.stdout.strip()
        if out.returncode == 0 and sha:
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=5,
            ).stdout.strip()
            return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return "unknown"


def _trainer_kwargs(cfg: DictConfig) -> dict[str, Any]:
    import sys

    kw = OmegaConf.to_container(cfg.trainer, resolve=True)
    assert isinstance(kw, dict)
    # Without a terminal the bar is replaced by EpochSummary (see build_callbacks).
    kw["enable_progress_bar"] = bool(kw.get("enable_progress_bar")) and sys.stdout.isatty()
    return {k: v for k, v in kw.items() if v is not None}


def find_resume_checkpoint(cfg: DictConfig, run_dir: Path) -> str | None:
    r = cfg.train.resume
    if not r:
        return None
    path = run_dir / "checkpoints" / "last.ckpt" if r == "last" else Path(r)
    if not path.is_file():
        if r == "last":
            return None  # nothing to resume yet: a fresh start (so re-running a sweep just works)
        raise TrainingError(f"train.resume={r}: checkpoint {path} does not exist")
    return str(path)


def check_checkpoint_compatible(ckpt_path: str, cfg: DictConfig, audio_dim: int) -> int:
    """Refuse a checkpoint of another model, or one trained on another audio width.

    Returns the checkpoint's global step."""
    import torch

    ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    hp = ck.get("hyper_parameters") or {}
    if "cfg" not in hp or "audio_dim" not in hp:
        raise TrainingError(f"{ckpt_path} is not a mospa training checkpoint (no saved config)")
    old = hp["cfg"]["model"]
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


def _resumable_csv_logger(run_dir: Path, keep_until_step: int | None):
    """A CSVLogger writing ``run_dir/metrics.csv`` that, on resume, keeps the rows logged up to
    the checkpoint (Lightning's own deletes the file) and appends after them."""
    import csv

    from lightning.pytorch.loggers import CSVLogger

    class ResumableCSVLogger(CSVLogger):
        @property
        def experiment(self):
            if self._experiment is not None:
                return self._experiment
            path = Path(self.log_dir) / "metrics.csv"
            rows, header = [], []
            if keep_until_step is not None and path.is_file():
                with open(path, newline="") as fh:
                    reader = csv.DictReader(fh)
                    header = list(reader.fieldnames or [])
                    rows = [r for r in reader if r.get("step") and int(float(r["step"])) <= keep_until_step]
            exp = super().experiment
            if header and exp is not None:
                with open(path, "w", newline="") as fh:
                    writer = csv.DictWriter(fh, fieldnames=header)
                    writer.writeheader()
                    writer.writerows(rows)
                exp.metrics_keys = header
            return exp

    return ResumableCSVLogger(save_dir=str(run_dir), name="", version="")


def build_loggers(cfg: DictConfig, run_dir: Path, run_name: str, resume_step: int | None = None):
    from lightning.pytorch.loggers import WandbLogger

    loggers = []
    if cfg.logger.csv.enabled:
        loggers.append(_resumable_csv_logger(run_dir, resume_step))
    w = cfg.logger.wandb
    if w.enabled and w.mode != "disabled":
        os.environ.setdefault("WANDB_DIR", str(run_dir))
        id_file = run_dir / "wandb_id.txt"
        if id_file.is_file():
            run_id = id_file.read_text().strip()
        else:
            import secrets

            run_id = secrets.token_hex(4)
            if not _is_child_process():
                id_file.write_text(run_id)
        loggers.append(
            WandbLogger(
                save_dir=str(run_dir), project=w.project, entity=w.entity, group=w.group,
                tags=list(w.tags), name=w.name or run_name, id=run_id, resume="allow", mode=w.mode,
                config=OmegaConf.to_container(cfg, resolve=True),
            )
        )
    return loggers


def build_callbacks(cfg: DictConfig, run_dir: Path) -> list:
    from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint, RichProgressBar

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
    ]
    if cfg.trainer.enable_progress_bar:
        import sys

        # A live bar on a terminal; one line per epoch in logs and CI, where a bar is noise.
        cbs.append(RichProgressBar(leave=True) if sys.stdout.isatty() else EpochSummary())
    if int(cfg.train.get("media_every_n_epochs") or 0) > 0:
        # Videos of a few fixed validation clips, in run_dir/media/ and in wandb (off by default).
        from mospa.media.callback import MediaCallback

        cbs.append(MediaCallback.from_config(cfg, run_dir))
    return cbs


def _epoch_summary_class():
    import lightning as L

    class EpochSummary(L.Callback):
        """Prints one line per epoch (train and val loss) when no terminal shows a bar."""

        def on_train_epoch_end(self, trainer, pl_module):
            if not trainer.is_global_zero:
                return
            m = trainer.callback_metrics
            parts = [f"epoch {trainer.current_epoch + 1}/{trainer.max_epochs}"]
            for key in ("train/loss_epoch", "val/loss", "val/recon_mpjpe_mm"):
                if key in m:
                    parts.append(f"{key}={float(m[key]):.4g}")
            print("  " + "  ".join(parts), flush=True)

    return EpochSummary


def EpochSummary():
    return _epoch_summary_class()()


def train(cfg: DictConfig, datamodule=None, callbacks: list | None = None) -> Path:
    """Train as configured; returns the run folder. ``callbacks`` are added to the defaults."""
    import lightning as L
    import torch

    from mospa.config import save_config
    from mospa.data.datamodule import SAMDataModule
    from mospa.training.module import build_module

    run_dir = resolve_run_dir(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    L.seed_everything(int(cfg.run.seed), workers=True, verbose=False)
    if str(cfg.trainer.precision).startswith(("16", "bf16")) or cfg.trainer.accelerator == "gpu":
        torch.set_float32_matmul_precision("high")

    dm = datamodule or SAMDataModule(cfg.data, cfg.body)
    # The built-in synthetic data is made on first use, before anything reads the folder.
    from mospa.data.datamodule import ensure_synthetic

    if not _is_child_process():
        ensure_synthetic(cfg.data)
    ckpt = find_resume_checkpoint(cfg, run_dir)
    resume_step = check_checkpoint_compatible(ckpt, cfg, dm.audio_dim) if ckpt else None

    stats = None
    if cfg.data.normalize_motion:
        # Statistics come from the training split and travel in the checkpoint.
        if not _is_child_process():
            dm.prepare_data()
        dm.setup("fit")
        stats = {"mean": dm.stats.mean, "std": dm.stats.std_floored}

    model = build_module(cfg, audio_dim=dm.audio_dim, stats=stats)
    if hasattr(model, "prepare_from_data") and ckpt is None:
        # Baselines fit their normalisers on the training split (restored from the checkpoint
        # when resuming). Deterministic, so every DDP process computes the same.
        from mospa.baselines.base import train_motion_windows

        if not dm.datasets:
            if not _is_child_process():
                dm.prepare_data()
            dm.setup("fit")
        model.prepare_from_data(train_motion_windows(dm))
    trainer_kw = _trainer_kwargs(cfg)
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
    run_name = cfg.run.name or run_dir.name
    if not _is_child_process():
        save_config(cfg, run_dir)
    loggers = build_loggers(cfg, run_dir, run_name, resume_step)
    trainer = L.Trainer(
        default_root_dir=str(run_dir),
        logger=loggers or False,
        callbacks=build_callbacks(cfg, run_dir) + list(callbacks or []),
        **trainer_kw,
    )
    try:
        if trainer.is_global_zero:
            info = {
                "git_commit": git_commit(),
                "dataset_root": str(dm.root),
                "dataset_fingerprint": dm.fingerprint,
                "audio_dim": dm.audio_dim,
                "model": cfg.model.name,
                "parameters": sum(p.numel() for p in model.net.parameters()),
                "resumed_from": ckpt,
                "world_size": trainer.world_size,
            }
            from mospa.utils.io import write_text_atomic

            write_text_atomic(run_dir / "run.json", json.dumps(info, indent=2))
        trainer.fit(model, datamodule=dm, ckpt_path=ckpt)
    finally:
        _finish_wandb()
    return run_dir


def _finish_wandb() -> None:
    try:
        import wandb

        if wandb.run is not None:
            wandb.finish()
    except Exception:  # pragma: no cover - closing must never mask the real error
        pass
