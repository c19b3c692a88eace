"""``mospa train-evaluator``: train the audio/motion evaluator and write ``<run.dir>/evaluator.ckpt``.

Data (``evaluator.protocol``):

- ``mospa`` (default): the train and val windows of the data module (train: 240-frame windows
  with stride 120; val: each sequence's first window). The test split is never seen.
- ``release``: train + val + test, as the MOSPA release does. Kept only as an explicitly named
  compatibility option: the checkpoint records it, and training and loading warn.

Monitoring: since val is part of the training pool, a seeded ``evaluator.holdout`` fraction of
the pool's *sequences* (all their windows, so no overlapping window leaks) is held out and
reported as ``val/*``; those sequences are not trained on. ``evaluator.holdout=0`` trains on the
whole pool and monitors the training loss only. Either way the saved evaluator is the last
epoch's weights: nothing is selected on a validation score.

The run folder, loggers (CSV + wandb offline), trainer flags (``trainer.*``, with
``evaluator.max_epochs`` in place of ``trainer.max_epochs``), the saved resolved config and the
wandb ``finally`` are those of ``mospa train``; ``train.resume=last`` resumes from
``<run.dir>/checkpoints/last.ckpt``. Motion is always used un-normalised (metres), whatever
``data.normalize_motion`` says, so generated motion can be encoded as it is.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import ConcatDataset, DataLoader, Dataset, Subset

from mospa.config import save_config
from mospa.config.validate import check_config
from mospa.data.datamodule import SAMDataModule
from mospa.evaluation.evaluator.encoders import encoder_config
from mospa.evaluation.evaluator.model import PROTOCOLS, RELEASE_WARNING, EvaluatorModule, data_meta, save_evaluator
from mospa import runs
from mospa.runs import TrainingError
from mospa.utils.io import write_text_atomic

EVALUATOR_FILE = "evaluator.ckpt"
# evaluator.* settings of how it was trained, recorded in meta["training"].
TRAINING_KEYS = ("margin", "lr", "batch_size", "max_epochs", "recon_epochs", "recon_weight", "holdout")


def protocol_splits(protocol: str) -> tuple[str, ...]:
    """The data-module splits an evaluator of ``protocol`` trains on."""
    if protocol == "mospa":
        return ("train", "val")
    if protocol == "release":
        return ("train", "val", "test")
    raise TrainingError(f"evaluator.protocol={protocol!r} is not known; choose one of {', '.join(PROTOCOLS)}")


def pool_datasets(datasets: dict[str, Any], splits: tuple[str, ...], holdout: float, seed: int):
    """The splits' windows as one pool, minus a seeded ``holdout`` fraction of its sequences.

    Returns (train dataset, held-out dataset or None, info). Sequences are keyed by (split, id);
    the same seed gives the same hold-out on every process.
    """
    parts = [datasets[s] for s in splits]
    pool = ConcatDataset(parts)
    keys: list[tuple[str, str]] = []
    for split, ds in zip(splits, parts):
        keys.extend((split, ds.sequences[si].id) for si, _ in ds.windows)
    uniq = sorted(set(keys))
    n_hold = 0
    if holdout > 0 and len(uniq) >= 2:
        n_hold = min(len(uniq) - 1, max(1, int(round(holdout * len(uniq)))))
    rng = np.random.default_rng(seed)
    held = {uniq[i] for i in rng.permutation(len(uniq))[:n_hold]}
    train_idx = [i for i, k in enumerate(keys) if k not in held]
    hold_idx = [i for i, k in enumerate(keys) if k in held]
    info = {
        "splits": list(splits),
        "windows": {s: len(ds) for s, ds in zip(splits, parts)},
        "sequences": len(uniq),
        "train_windows": len(train_idx),
        "holdout_windows": len(hold_idx),
        "holdout_sequences": sorted(f"{s}/{i}" for s, i in held),
    }
    return Subset(pool, train_idx), (Subset(pool, hold_idx) if hold_idx else None), info


def audio_stats(datasets: dict[str, Any], splits: tuple[str, ...], exclude: set[str]) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension mean and std (float64 sums) of the audio features of the splits' sequences
    that have a window, leaving out the ``exclude``d ``"split/id"`` keys (the held-out ones)."""
    total, sq, n = None, None, 0
    for split in splits:
        ds = datasets[split]
        for si in sorted({si for si, _ in ds.windows}):
            seq = ds.sequences[si]
            if f"{split}/{seq.id}" in exclude:
                continue
            x = np.asarray(seq.audio, dtype=np.float64)
            total = x.sum(0) if total is None else total + x.sum(0)
            sq = (x * x).sum(0) if sq is None else sq + (x * x).sum(0)
            n += len(x)
    if total is None or n == 0:
        raise TrainingError("no audio frames to compute the evaluator's audio statistics from")
    mean = total / n
    std = np.sqrt(np.maximum(sq / n - mean * mean, 0.0))
    return mean.astype(np.float32), std.astype(np.float32)


def evaluator_meta(cfg: DictConfig, dm, info: dict[str, Any]) -> dict[str, Any]:
    """What the saved evaluator records (plain values only)."""

    ev = OmegaConf.to_container(cfg.evaluator, resolve=True)
    assert isinstance(ev, dict)
    enc = encoder_config(ev)
    meta = data_meta(dm)
    meta.update({
        "protocol": str(cfg.evaluator.protocol),
        "encoder": enc,
        "embedding_dim": 2 * enc["gru_hidden"],
        "window": int(cfg.data.window),
        "genre_map": dict(cfg.data.genre_map),
        "training": {
            **{k: ev[k] for k in TRAINING_KEYS},
            "seed": int(cfg.run.seed),
            **info,
        },
        "git_commit": runs.git_commit(),
    })
    return meta


def _check_settings(cfg: DictConfig) -> None:
    ev = cfg.evaluator
    protocol_splits(ev.protocol)
    if not 0.0 <= float(ev.holdout) < 1.0:
        raise TrainingError(f"evaluator.holdout={ev.holdout} must be in [0, 1)")
    if int(ev.batch_size) < 2:
        raise TrainingError(
            f"evaluator.batch_size={ev.batch_size}: the contrastive loss needs at least 2 pairs a batch"
        )
    if int(ev.recon_epochs) < 0 or int(ev.max_epochs) < 1:
        raise TrainingError("evaluator.max_epochs must be >= 1 and evaluator.recon_epochs >= 0")


def _check_resume_kind(ckpt_path: str, ck: dict) -> dict:
    """Refuse a checkpoint that is not an evaluator's training checkpoint (a diffusion model's,
    say); returns its saved meta."""
    old = (ck.get("hyper_parameters") or {}).get("meta")
    if not isinstance(old, dict) or "encoder" not in old:
        what = "a mospa train (motion model) checkpoint" if "cfg" in (ck.get("hyper_parameters") or {}) else "not"
        raise TrainingError(f"{ckpt_path} is {what} a mospa evaluator training checkpoint"
                            if what == "not" else
                            f"{ckpt_path} is {what}, not an evaluator's: train.resume of train-evaluator takes "
                            f"the evaluator run's checkpoints/last.ckpt")
    return old


def _check_resume(ckpt_path: str, meta: dict[str, Any]) -> int:
    """Refuse to resume from a checkpoint of another evaluator set-up; returns its global step."""
    ck = runs.read_checkpoint(ckpt_path)
    old = _check_resume_kind(ckpt_path, ck)
    for key in ("encoder", "audio_dim", "feature_parts", "fingerprint", "protocol"):
        if old.get(key) != meta.get(key):
            raise TrainingError(
                f"{ckpt_path} was trained with {key}={old.get(key)!r}, but this run has {key}={meta.get(key)!r}; "
                f"resume with the same settings, or start a new run.dir"
            )
    return int(ck.get("global_step", 0))


def _loader(ds: Dataset, batch: int, shuffle: bool, workers: int) -> DataLoader:
    return DataLoader(
        ds, batch_size=min(batch, len(ds)) if not shuffle else batch, shuffle=shuffle, num_workers=workers,
        drop_last=shuffle and len(ds) >= batch, persistent_workers=workers > 0,
    )


def _callbacks(cfg: DictConfig, run_dir: Path) -> list:
    from lightning.pytorch.callbacks import (  # lazy: lightning (about 1 s to import) only when a trainer is built
        ModelCheckpoint,
    )

    return [ModelCheckpoint(
        dirpath=str(run_dir / "checkpoints"), filename="epoch-{epoch:04d}", save_top_k=0, save_last=True,
        every_n_epochs=max(1, int(cfg.train.save_every_n_epochs)), auto_insert_metric_name=False,
    ), runs.CheckpointStamp(), *runs.progress_callbacks(cfg)]


def train_evaluator(cfg: DictConfig, datamodule=None, callbacks: list | None = None) -> Path:
    """Train the evaluator as configured; returns (and prints) the path of ``evaluator.ckpt``."""

    check_config(cfg)  # value ranges, before anything is read or written
    _check_settings(cfg)
    if cfg.evaluator.protocol == "release":
        warnings.warn(RELEASE_WARNING, UserWarning, stacklevel=2)

    run_dir = runs.resolve_run_dir(cfg, "evaluator")
    with runs.lock_run_dir(run_dir, "train-evaluator"):  # one process per run folder
        return _train_evaluator(cfg, run_dir, datamodule, callbacks)


def _train_evaluator(cfg: DictConfig, run_dir: Path, datamodule, callbacks) -> Path:
    import lightning as L  # lazy: lightning (about 1 s to import) only when a trainer is built


    ev = cfg.evaluator
    splits = protocol_splits(ev.protocol)
    overwrite = runs.claim_run_dir(cfg, run_dir)
    # The checkpoint to resume is read (as data) and must be an evaluator's before any feature is built.
    ckpt, ck = runs.resume_checkpoint(cfg, run_dir)
    if ckpt:
        _check_resume_kind(ckpt, ck)
    del ck
    L.seed_everything(int(cfg.run.seed), workers=True, verbose=False)
    if str(cfg.trainer.precision).startswith(("16", "bf16")) or cfg.trainer.accelerator == "gpu":
        torch.set_float32_matmul_precision("high")

    if datamodule is None:
        data_cfg = cfg.data
        if cfg.data.normalize_motion:
            # The evaluator judges motion in metres (as sampled); normalised windows would not fit.
            data_cfg = OmegaConf.merge(cfg.data, {"normalize_motion": False})
        datamodule = SAMDataModule(data_cfg, cfg.body)
    dm = datamodule
    if not runs.is_child_process():
        dm.prepare_data()
    dm.setup("fit")
    if dm.stats is not None:
        raise TrainingError(
            "the evaluator needs un-normalised motion: build the data module with data.normalize_motion=false"
        )

    train_ds, hold_ds, info = pool_datasets(dm.datasets, splits, float(ev.holdout), int(cfg.run.seed))
    if len(train_ds) == 0:
        raise TrainingError(f"{dm.root}: no {cfg.data.window}-frame window to train the evaluator on (splits {splits})")
    meta = evaluator_meta(cfg, dm, info)
    resume_step = _check_resume(ckpt, meta) if ckpt else None

    model = EvaluatorModule(cfg.evaluator, audio_dim=dm.audio_dim, meta=meta)
    if ev.normalize_audio:
        mean, std = audio_stats(dm.datasets, splits, set(info["holdout_sequences"]))
        model.audio.set_normalization(torch.from_numpy(mean), torch.from_numpy(std))
    runs.open_run_dir(run_dir, overwrite)
    if not runs.is_child_process():
        save_config(cfg, run_dir)
    loggers = runs.build_loggers(cfg, run_dir, cfg.run.name or run_dir.name, resume_step)
    kw = runs.trainer_kwargs(cfg)
    kw["max_epochs"] = int(ev.max_epochs)
    if hold_ds is None:
        kw["limit_val_batches"] = 0
        kw["num_sanity_val_steps"] = 0
    trainer = L.Trainer(
        default_root_dir=str(run_dir), logger=loggers or False,
        callbacks=_callbacks(cfg, run_dir) + list(callbacks or []), **kw,
    )
    ws = int(trainer.world_size)
    if int(ev.batch_size) % ws:
        raise TrainingError(
            f"evaluator.batch_size={ev.batch_size} (the global batch) is not divisible by the world size {ws}; "
            f"choose a multiple of {ws}"
        )
    per_device = int(ev.batch_size) // ws
    workers = int(cfg.data.num_workers)
    train_loader = _loader(train_ds, per_device, True, workers)
    val_loader = _loader(hold_ds, per_device, False, workers) if hold_ds is not None else None

    out = run_dir / EVALUATOR_FILE
    try:
        if trainer.is_global_zero:

            run_info = {
                "command": "train-evaluator", "git_commit": meta["git_commit"], "protocol": meta["protocol"],
                "dataset_root": str(dm.root), "dataset_fingerprint": dm.fingerprint, "audio_dim": dm.audio_dim,
                "parameters": sum(p.numel() for p in model.parameters()), "resumed_from": ckpt,
                "world_size": ws, **info,
            }
            write_text_atomic(run_dir / "run.json", json.dumps(run_info, indent=2))
        trainer.fit(model, train_dataloaders=train_loader, val_dataloaders=val_loader, ckpt_path=ckpt,
                    weights_only=True)  # Lightning's own load of the resumed file: a safe one too
        if trainer.interrupted:
            raise TrainingError(f"evaluator training was interrupted; resume with train.resume=last run.dir={run_dir}")
        if trainer.is_global_zero:
            meta["training"]["epochs_trained"] = int(trainer.current_epoch)
            meta["training"]["global_step"] = int(trainer.global_step)
            save_evaluator(out, model.audio, model.motion, meta)
            print(f"evaluator ({meta['protocol']} protocol, splits {'+'.join(splits)}): {out}", flush=True)
    finally:
        runs.finish_wandb()
    return out


__all__ = ["EVALUATOR_FILE", "TRAINING_KEYS", "audio_stats", "evaluator_meta", "pool_datasets", "protocol_splits", "train_evaluator"]
