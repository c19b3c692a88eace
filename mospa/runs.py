"""Run machinery shared by both trainers (``mospa train`` and ``mospa train-evaluator``).

One public home, below the trainers and the LightningModules, for what every run needs:

- the run folder: :func:`resolve_run_dir` (decided once, by the launching process, and handed to
  every DDP process through ``MOSPA_RUN_DIR``) and :func:`claim_run_dir`, which refuses a folder
  that already holds a run unless ``train.resume`` continues it or ``run.overwrite=true`` clears
  it first;
- checkpoints: :func:`read_checkpoint` (a missing, empty, truncated, foreign or newer file is one
  clear error naming it), :class:`CheckpointStamp` (what mospa version wrote a checkpoint),
  :func:`find_resume_checkpoint`, and the random states that make a resume exact
  (:func:`save_rng_state`, :func:`restore_rng_state`);
- loggers (CSV that survives a resume, wandb offline) and :func:`finish_wandb`, called in a
  ``finally`` so one crashed run does not poison the next of a sweep;
- trainer arguments (``trainer.*`` as they are), the one-line-per-epoch progress callback,
  :func:`is_child_process` and :func:`git_commit`.

Nothing here imports the rest of mospa beyond :mod:`mospa.utils`.
"""

from __future__ import annotations

import datetime as _dt
import os
import random
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

RUN_DIR_ENV = "MOSPA_RUN_DIR"
# What a run writes into its folder: any of these means the folder holds a run.
RUN_MARKERS = ("config.yaml", "run.json", "metrics.csv", "wandb_id.txt", "checkpoints", "wandb", "evaluator.ckpt")
# Bumped when a checkpoint written by this mospa can no longer be read by an older one.
CHECKPOINT_FORMAT = 1


class TrainingError(ValueError):
    """A problem with a training set-up, phrased for the user."""


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used, phrased for the user (the file is named)."""


# ---------------------------------------------------------------- processes
def is_child_process() -> bool:
    """True in a DDP process other than the first (which decides the run folder and writes files)."""
    return int(os.environ.get("LOCAL_RANK", "0")) > 0 or int(os.environ.get("NODE_RANK", "0")) > 0


def git_commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        sha = out.stdout.strip()
        if out.returncode == 0 and sha:
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=here, capture_output=True, text=True, timeout=5,
            ).stdout.strip()
            return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return "unknown"


def mospa_version() -> str:
    try:
        from importlib.metadata import version

        return version("mospa")
    except Exception:  # pragma: no cover - not installed as a package
        return "unknown"


# ---------------------------------------------------------------- run folder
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


def used_run_dir(path: Path) -> list[str]:
    """The run files already in ``path`` (empty when it holds no run)."""
    if not path.is_dir():
        return []
    return [m for m in RUN_MARKERS if (path / m).exists()]


def claim_run_dir(cfg: DictConfig, run_dir: Path) -> bool:
    """Refuse a folder that already holds a run, unless this run continues or replaces it.

    ``train.resume`` continues it; ``run.overwrite=true`` replaces it: returns True, and
    :func:`open_run_dir` empties the folder once everything else was checked. Nothing in the
    folder changes here. Only the launching process decides (DDP processes it starts find the
    folder it claimed)."""
    if is_child_process():
        return False
    if run_dir.exists() and not run_dir.is_dir():
        raise TrainingError(f"run.dir={run_dir} is a file, not a folder; choose a folder for the run")
    found = used_run_dir(run_dir)
    if not found or cfg.train.resume:
        return False
    if bool(cfg.run.get("overwrite", False)):
        return True
    raise TrainingError(
        f"run.dir={run_dir} already holds a run ({', '.join(found)}); continue it with train.resume=last, "
        f"choose a new run.dir, or replace it with run.overwrite=true (deletes everything in that folder)"
    )


def open_run_dir(run_dir: Path, overwrite: bool = False) -> Path:
    """Make the run folder; with ``overwrite`` (what :func:`claim_run_dir` returned) empty it first."""
    if overwrite and run_dir.is_dir():
        for child in run_dir.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


# ---------------------------------------------------------------- checkpoints
def read_checkpoint(path: str | Path, *, weights_only: bool = False) -> dict:
    """``torch.load`` of a checkpoint file, on the CPU, with every failure one :class:`CheckpointError`
    naming the file: missing, a folder, empty, truncated, not a checkpoint, or from another mospa."""
    import pickle

    import torch

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a folder, not a checkpoint file")
    size = path.stat().st_size
    if size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes): it was never written completely; "
                              f"use another checkpoint or train again")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head.startswith(b"PK") and not zipfile.is_zipfile(path):
        raise CheckpointError(f"checkpoint {path} is truncated ({size} bytes, its archive is cut off); "
                              f"use another checkpoint (e.g. checkpoints/last.ckpt) or train again")
    if not head.startswith(b"PK") and not head.startswith(b"\x80"):
        raise CheckpointError(f"{path} is not a checkpoint (not a PyTorch file written by mospa train)")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=weights_only)
    except (ModuleNotFoundError, AttributeError) as e:
        raise CheckpointError(
            f"checkpoint {path} was written by another mospa version (it refers to {e}, which this one does "
            f"not have); use the mospa version that wrote it or train again"
        ) from None
    except (EOFError, zipfile.BadZipFile) as e:
        raise CheckpointError(f"checkpoint {path} is truncated or damaged ({e}); use another checkpoint") from None
    except (pickle.UnpicklingError, RuntimeError, ValueError, TypeError, OSError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise CheckpointError(
            f"checkpoint {path} cannot be read: truncated, damaged or not a checkpoint ({msg})"
        ) from None
    if not isinstance(ck, dict):
        raise CheckpointError(f"{path} is not a mospa checkpoint (it holds a {type(ck).__name__}, not a dict)")
    stamp = ck.get("mospa") if isinstance(ck.get("mospa"), dict) else {}
    if int(stamp.get("format", 0)) > CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {path} is from a newer mospa ({stamp.get('version', '?')}, checkpoint format "
            f"{stamp['format']}; this mospa {mospa_version()} reads up to {CHECKPOINT_FORMAT}); update mospa"
        )
    return ck


def checkpoint_origin(ck: dict) -> str:
    """'another mospa version (X; this is Y)', for a checkpoint whose config or weights do not fit."""
    stamp = ck.get("mospa") if isinstance(ck.get("mospa"), dict) else {}
    wrote = f"written by mospa {stamp['version']}" if stamp.get("version") else "unstamped, so older"
    return f"another mospa version ({wrote}; this is mospa {mospa_version()})"


def _checkpoint_stamp_class():
    import lightning as L

    class CheckpointStamp(L.Callback):
        """Records in every checkpoint which mospa wrote it (``checkpoint['mospa']``)."""

        def on_save_checkpoint(self, trainer, pl_module, checkpoint):
            checkpoint["mospa"] = {"format": CHECKPOINT_FORMAT, "version": mospa_version()}

    return CheckpointStamp


def CheckpointStamp():
    return _checkpoint_stamp_class()()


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


def save_rng_state(checkpoint: dict) -> None:
    """Random states into a Lightning checkpoint, so a resumed run draws the same shuffles, noise
    and dropout (plain types and tensors only, so the checkpoint loads with weights_only=True)."""
    import numpy as np
    import torch

    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    checkpoint["mospa_rng"] = {
        "torch": torch.get_rng_state(),
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss)],
        "python": random.getstate(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
    }


def restore_rng_state(checkpoint: dict) -> None:
    """The random states :func:`save_rng_state` put into ``checkpoint``, if any."""
    import numpy as np
    import torch

    rng = checkpoint.get("mospa_rng")
    if rng:
        torch.set_rng_state(rng["torch"])
        kind, keys, pos, has_gauss, gauss = rng["numpy"]
        np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
        random.setstate(rng["python"])
        if rng.get("cuda") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(rng["cuda"])


# ---------------------------------------------------------------- trainer, loggers, callbacks
def trainer_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """``trainer.*`` for ``lightning.Trainer`` as they are (nulls left out)."""
    kw = OmegaConf.to_container(cfg.trainer, resolve=True)
    assert isinstance(kw, dict)
    # Without a terminal the bar is replaced by EpochSummary (see progress_callbacks).
    kw["enable_progress_bar"] = bool(kw.get("enable_progress_bar")) and sys.stdout.isatty()
    return {k: v for k, v in kw.items() if v is not None}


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
    """CSV (``run_dir/metrics.csv``) and wandb (offline by default, one id per run folder)."""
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
            if not is_child_process():
                id_file.write_text(run_id)
        loggers.append(
            WandbLogger(
                save_dir=str(run_dir), project=w.project, entity=w.entity, group=w.group,
                tags=list(w.tags), name=w.name or run_name, id=run_id, resume="allow", mode=w.mode,
                config=OmegaConf.to_container(cfg, resolve=True),
            )
        )
    return loggers


def finish_wandb() -> None:
    """Close the wandb run, if one is open (in a ``finally``: never masks the real error)."""
    try:
        import wandb

        if wandb.run is not None:
            wandb.finish()
    except Exception:  # pragma: no cover - closing must never mask the real error
        pass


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


def progress_callbacks(cfg: DictConfig) -> list:
    """A live bar on a terminal; one line per epoch in logs and CI, where a bar is noise."""
    if not cfg.trainer.enable_progress_bar:
        return []
    from lightning.pytorch.callbacks import RichProgressBar

    return [RichProgressBar(leave=True) if sys.stdout.isatty() else EpochSummary()]


__all__ = [
    "CHECKPOINT_FORMAT", "CheckpointError", "CheckpointStamp", "EpochSummary", "RUN_DIR_ENV", "RUN_MARKERS",
    "TrainingError", "build_loggers", "checkpoint_origin", "claim_run_dir", "find_resume_checkpoint",
    "finish_wandb", "git_commit", "is_child_process", "mospa_version", "open_run_dir", "progress_callbacks",
    "read_checkpoint", "resolve_run_dir", "restore_rng_state", "save_rng_state", "trainer_kwargs", "used_run_dir",
]
