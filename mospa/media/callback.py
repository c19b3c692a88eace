"""Videos of validation clips during training, in the run folder and in wandb.

Every ``train.media_every_n_epochs`` epochs (and after the last one; 0 = never, the default)
:class:`MediaCallback` takes the first ``train.media_clips`` clips of the validation set (always
the same ones), generates motion for them with a generator seeded by ``run.seed`` and renders
each next to its ground truth with the sound source (:func:`mospa.media.render.render_clip`,
with the clip's binaural audio when the dataset's wav files can be read). The videos go to
``run.dir/media/epoch_NNNN/val_clip_<i>.mp4`` (NNNN = the 0-based epoch, as in metrics.csv), with
a ``captions.json`` beside them that :mod:`mospa.media.report` shows, and to the run's wandb logger
as ``wandb.Video`` under ``media/val_clip_<i>``.

Only global rank 0 renders. Generation runs inside :func:`torch.random.fork_rng`, so training
draws the same random numbers with the callback on or off (and a resumed run stays exact). A
failed render is reported as a warning and training goes on: a broken video must not cost a
long run.

The sound source is drawn where it is in the world: ``s_world = R_root s_local + p_root`` with
the **ground-truth** root (the local SSL the model hears was measured from the ground-truth
body), the same convention as the evaluation's spatial metrics.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import lightning as L
import numpy as np
import torch

from mospa.config.schema import GENRES
from mospa.data.audio import SAMPLE_RATE, load_ears
from mospa.data.layout import index_dataset
from mospa.data.motion import positions_from_vector
from mospa.evaluation.metrics.spatial import ssl_to_world
from mospa.media.render import render_clip
from mospa.utils.io import write_text_atomic

MEDIA_KEY = "media/val_clip"
CAPTIONS_FILE = "captions.json"


def epoch_dir(run_dir: str | Path, epoch: int) -> Path:
    return Path(run_dir) / "media" / f"epoch_{int(epoch):04d}"


def _collate(items: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in items[0]:
        vals = [it[key] for it in items]
        out[key] = torch.stack([torch.as_tensor(v) for v in vals]) if torch.is_tensor(vals[0]) else list(vals)
    return out


def _take(batch: Mapping[str, Any], k: int) -> dict[str, Any]:
    return {key: v[:k] for key, v in batch.items()}


def first_val_clips(trainer, k: int) -> dict[str, Any] | None:
    """The first ``k`` clips of the (first) validation dataloader, as one CPU batch; the
    dataset is indexed directly, so the choice does not depend on samplers or DDP."""
    loaders = trainer.val_dataloaders
    if isinstance(loaders, Mapping):
        loaders = list(loaders.values())
    if isinstance(loaders, (list, tuple)):
        loaders = loaders[0] if loaders else None
    if loaders is None or k <= 0:
        return None
    ds = getattr(loaders, "dataset", None)
    try:
        n = min(k, len(ds))  # type: ignore[arg-type]
        items = [ds[i] for i in range(n)]  # type: ignore[index]
        return _collate(items) if items else None
    except (TypeError, NotImplementedError):  # an iterable dataset: read batches instead
        got: list[dict[str, Any]] = []
        count = 0
        for batch in loaders:
            b = len(batch["audio"])
            got.append(_take(batch, k - count))
            count += min(b, k - count)
            if count >= k:
                break
        if not got:
            return None
        return {key: (torch.cat([g[key] for g in got]) if torch.is_tensor(got[0][key])
                      else [x for g in got for x in g[key]]) for key in got[0]}


def clip_arrays(pred: torch.Tensor, gt: torch.Tensor, ssl: torch.Tensor) -> list[dict[str, np.ndarray]]:
    """Generated (B, T, 300) and ground-truth (B, T, 300) motion in metres plus local SSL
    (B, T, 3) -> per clip ``joints`` (T, 25, 3), ``gt_joints`` (T, 25, 3) and ``source_world``
    (T, 3) placed by the ground-truth root."""
    pred = pred.detach().float().cpu()
    gt = gt.detach().float().cpu()
    src = ssl_to_world(ssl.detach().double().cpu(), gt.double())
    out = []
    for i in range(pred.shape[0]):
        out.append({
            "joints": positions_from_vector(pred[i]).numpy().astype(np.float32),
            "gt_joints": positions_from_vector(gt[i]).numpy().astype(np.float32),
            "source_world": src[i].numpy().astype(np.float32),
        })
    return out


def window_audio(dm, clip_id: str | None, start: int, frames: int) -> tuple[np.ndarray, int] | None:
    """(audio (2, N) float32, sample rate) of ``frames`` frames from ``start`` (at the data's
    fps) of sequence ``clip_id``, read from the datamodule's wav files (a ``SAMDataModule``);
    None when there is no such datamodule or sequence (a warning says why when reading fails)."""
    data_cfg = getattr(dm, "data_cfg", None)
    if dm is None or data_cfg is None or clip_id is None:
        return None
    try:
        index = index_dataset(dm.root, data_cfg.genre_map, data_cfg.ignore_list)
        seq = next((s for split in index.values() for s in split if s.id == clip_id), None)
        if seq is None:
            return None
        ears = load_ears(seq.left, seq.right, SAMPLE_RATE)
        fps = float(data_cfg.fps)
        a = int(round(start / fps * SAMPLE_RATE))
        b = int(round((start + frames) / fps * SAMPLE_RATE))
        cut = ears[:, a:b]
        if cut.shape[1] < b - a:
            cut = np.pad(cut, ((0, 0), (0, b - a - cut.shape[1])))
        return np.ascontiguousarray(cut, dtype=np.float32), int(SAMPLE_RATE)
    except Exception as e:  # the video is drawn without sound
        warnings.warn(f"no audio for clip {clip_id}: {e}", RuntimeWarning, stacklevel=2)
        return None


class MediaCallback(L.Callback):
    """Render and log a few fixed validation clips every ``every_n_epochs`` epochs."""

    def __init__(self, run_dir: str | Path, every_n_epochs: int, clips: int = 2, seed: int = 0, fps: int = 30,
                 size: Sequence[int] = (480, 360), key: str = MEDIA_KEY, audio: bool = True, verbose: bool = True):
        super().__init__()
        self.run_dir = Path(run_dir)
        self.every = int(every_n_epochs)
        self.clips = int(clips)
        self.seed = int(seed)
        self.fps = int(fps)
        self.size = (int(size[0]), int(size[1]))
        self.key = key
        self.audio = bool(audio)
        self.verbose = verbose
        self._batch: dict[str, Any] | None = None
        self._sound: dict[int, tuple[np.ndarray, int] | None] = {}
        self.written: list[Path] = []  # every video written
        self.timings: list[dict[str, float]] = []  # per rendered epoch
        self.errors: list[str] = []

    @classmethod
    def from_config(cls, cfg, run_dir: str | Path) -> "MediaCallback":
        t = cfg.train
        return cls(run_dir, every_n_epochs=int(t.media_every_n_epochs), clips=int(t.media_clips),
                   seed=int(cfg.run.seed), fps=int(t.get("media_fps", 30)), size=tuple(t.get("media_size", (480, 360))))

    # ------------------------------------------------------------ when
    def should_render(self, trainer) -> bool:
        if self.every <= 0 or self.clips <= 0 or not trainer.is_global_zero:
            return False
        if getattr(trainer, "sanity_checking", False) or getattr(trainer, "fast_dev_run", False):
            return False
        epoch = int(trainer.current_epoch)
        max_epochs = trainer.max_epochs
        last = max_epochs is not None and max_epochs > 0 and epoch + 1 >= max_epochs
        return (epoch + 1) % self.every == 0 or last

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if not self.should_render(trainer):
            return
        try:
            self.render_epoch(trainer, pl_module)
        except Exception as e:  # a video must not end a long run
            msg = f"media callback: epoch {trainer.current_epoch}: {type(e).__name__}: {e}"
            self.errors.append(msg)
            warnings.warn(msg, RuntimeWarning, stacklevel=2)

    # ------------------------------------------------------------ what
    def _clips(self, trainer) -> dict[str, Any] | None:
        if self._batch is None:
            self._batch = first_val_clips(trainer, self.clips)
        return self._batch

    def _clip_sound(self, trainer, batch: Mapping[str, Any], i: int, frames: int) -> tuple[np.ndarray, int] | None:
        """The binaural audio under clip ``i``'s window (cached: the clips are fixed)."""
        if not self.audio:
            return None
        if i not in self._sound:
            start = int(batch["start"][i]) if "start" in batch else 0
            cid = str(batch["id"][i]) if "id" in batch else None
            self._sound[i] = window_audio(getattr(trainer, "datamodule", None), cid, start, frames)
        return self._sound[i]

    def _caption(self, batch: Mapping[str, Any], i: int, epoch: int) -> str:
        cid = str(batch["id"][i]) if "id" in batch else str(i)
        g = int(batch["genre"][i]) if "genre" in batch else -1
        genre = GENRES[g] if 0 <= g < len(GENRES) else "?"
        return f"epoch {epoch} · val clip {cid} ({genre})"

    def generate(self, pl_module, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """(generated, ground truth) motion in metres for the batch, without touching the
        global random state."""
        device = pl_module.device
        on_device = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}
        devices = [device.index if device.index is not None else torch.cuda.current_device()] \
            if device.type == "cuda" else []
        was_training = pl_module.training
        with torch.random.fork_rng(devices=devices):
            pl_module.eval()
            try:
                gen = torch.Generator(device=device).manual_seed(self.seed)
                pred = pl_module.generate(on_device, generator=gen)
            finally:
                pl_module.train(was_training)
        gt = on_device["motion"]
        denorm = getattr(pl_module, "denormalize", None)
        gt = denorm(gt) if callable(denorm) else gt
        return pred, gt

    def render_epoch(self, trainer, pl_module) -> list[Path]:
        batch = self._clips(trainer)
        if batch is None:
            return []
        epoch = int(trainer.current_epoch)
        t0 = time.perf_counter()
        pred, gt = self.generate(pl_module, batch)
        t_gen = time.perf_counter() - t0
        arrays = clip_arrays(pred, gt, batch["ssl"])
        out_dir = epoch_dir(self.run_dir, epoch)
        out_dir.mkdir(parents=True, exist_ok=True)
        paths, captions = [], {}
        t1 = time.perf_counter()
        for i, arr in enumerate(arrays):
            sound = self._clip_sound(trainer, batch, i, arr["joints"].shape[0])
            caption = self._caption(batch, i, epoch)
            path = Path(render_clip(
                arr["joints"], out_dir / f"val_clip_{i}.mp4", gt_joints=arr["gt_joints"],
                source_world=arr["source_world"], audio=None if sound is None else sound[0],
                sample_rate=None if sound is None else sound[1], caption=caption, fps=self.fps, size=self.size,
            ))
            paths.append(path)
            captions[path.name] = caption
        t_render = time.perf_counter() - t1
        write_text_atomic(out_dir / CAPTIONS_FILE, json.dumps(captions, indent=2))
        self.written += paths
        self.timings.append({"epoch": epoch, "generate_s": t_gen, "render_s": t_render,
                             "per_clip_s": (t_gen + t_render) / max(1, len(paths))})
        self.log_wandb(trainer, paths, [captions[p.name] for p in paths])
        if self.verbose:
            print(f"  media: {len(paths)} clip(s) of epoch {epoch} in {t_gen + t_render:.1f} s -> {out_dir}", flush=True)
        return paths

    def log_wandb(self, trainer, paths: Sequence[Path], captions: Sequence[str]) -> bool:
        """Log the videos through the trainer's WandbLogger, if it has one; True when logged."""
        try:
            from lightning.pytorch.loggers import WandbLogger  # lazy: guarded, a lightning without it still renders
        except ImportError:  # pragma: no cover
            return False
        loggers = [lg for lg in (getattr(trainer, "loggers", None) or []) if isinstance(lg, WandbLogger)]
        if not loggers or not paths:
            return False
        import wandb  # lazy: wandb is slow to import and only needed when a WandbLogger is in use

        exp = loggers[0].experiment
        row: dict[str, Any] = {f"{self.key}_{i}": wandb.Video(str(p), caption=c)
                               for i, (p, c) in enumerate(zip(paths, captions))}
        row["trainer/global_step"] = int(trainer.global_step)
        exp.log(row)
        return True


__all__ = ["MediaCallback", "MEDIA_KEY", "clip_arrays", "epoch_dir", "first_val_clips", "window_audio"]
